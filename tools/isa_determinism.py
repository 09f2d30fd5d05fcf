"""Does a short training give the same weights twice, and under another oneDNN instruction set?

Trains the teacher recipe for a few steps (``--samples`` crops, one epoch, ``precision`` as
asked) on an aggregated folder, once per ``--isa`` entry, each in a fresh process with
``ONEDNN_MAX_CPU_ISA`` set to it (``default`` = unset: the best the CPU has, e.g. AMX on a recent
Xeon), and prints the SHA-256 of the checkpoint's weights, the epoch's loss and val mIoU. Two
``default`` entries check that one machine repeats itself; the others show whether the CPU's
instruction set changes the arithmetic (docs/segmentation.md, "Same numbers on another CPU").
Example::

    python tools/isa_determinism.py data/seg/dataset --out /tmp/isa \\
        --isa default default AVX512_CORE_BF16 AVX2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

CHILD = """
import hashlib, json, sys, torch
from lightsout.segmentation import train
out = train.main({"epochs": 1, "samples_per_epoch": int(sys.argv[3]), "precision": sys.argv[4],
                  "model": {"input_size": 128}}, sys.argv[1], sys.argv[2], overwrite=True,
                 preset="cpu")
sd = torch.load(out, map_location="cpu", weights_only=True)
sd = sd.get("model", sd)
h = hashlib.sha256()
for k in sorted(sd):
    if torch.is_tensor(sd[k]):
        h.update(k.encode()); h.update(sd[k].float().numpy().tobytes())
print(json.dumps({"sha256": h.hexdigest()[:16]}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, help="an aggregated folder (e.g. data/seg/dataset)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--isa", nargs="+", default=["default", "default", "AVX2"])
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--precision", default="auto", help="auto (bf16 on CPU) or fp32")
    args = ap.parse_args()
    print(f"precision {args.precision}, {args.samples} samples")
    for n, isa in enumerate(args.isa):
        env = dict(os.environ)
        env.pop("ONEDNN_MAX_CPU_ISA", None)
        if isa != "default":
            env["ONEDNN_MAX_CPU_ISA"] = isa
        out = args.out / f"run{n}"
        cmd = [sys.executable, "-c", CHILD, str(args.data), str(out), str(args.samples),
               args.precision]  # fmt: skip
        res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        digest = json.loads(res.stdout.strip().splitlines()[-1])["sha256"]
        last = json.loads((out / "history.json").read_text())[-1]
        print(
            f"{isa:18s} weights {digest}  loss {last['loss']:.6f}  "
            f"val mIoU {last['val_miou']:.4f}  {last['images_per_s']:.1f} images/s",
            flush=True,
        )


if __name__ == "__main__":
    main()
