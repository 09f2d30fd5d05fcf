"""The tiny training test's validation accuracy over seeds (tests/segmentation/test_train.py).

Builds the test's synthetic colour-mapping flight, trains its ``TINY`` config once per seed and
prints the best checkpoint's validation pixel accuracy, per epoch and at the end. Example
(docs/segmentation.md)::

    python tools/train_seed_spread.py --seeds 0 1 2 3 --samples-per-epoch 48
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from segmentation.test_train import TINY, _synthetic_flight  # noqa: E402

from lightsout.segmentation import aggregate, train  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--samples-per-epoch", type=int, default=TINY["samples_per_epoch"])
    args = ap.parse_args()
    logging.disable(logging.INFO)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        flight = _synthetic_flight(root / "flight")
        agg_conf = {"tile_size": 64, "expected_sources": ["twin"], "val_fraction": 0.3}
        agg = aggregate.main(agg_conf, {"twin": flight}, root / "agg")
        for seed in args.seeds:
            conf = dict(TINY, seed=seed, samples_per_epoch=args.samples_per_epoch)
            best = train.main(conf, agg, root / f"run{seed}")
            final = json.loads((best.parent / "val_metrics.json").read_text())
            hist = json.loads((best.parent / "history.json").read_text())
            per_epoch = ", ".join(f"{h['val_pixel_accuracy']:.3f}" for h in hist)
            print(
                f"seed {seed}: val pixel accuracy {final['pixel_accuracy']:.3f} (per epoch {per_epoch})"
            )


if __name__ == "__main__":
    main()
