"""Why the thermal student learns slowly: 150 Adam steps on an aligned folder's true labels with
different inputs, printing the mean class-weighted loss of every 25 steps.

Modes: ``thermal`` (the aligned thermal frames, one channel), ``rgb`` (the warped RGB, three
channels), ``rgbgrey`` (that RGB turned grey, one channel), ``grey3`` (the grey repeated into a
three-channel model), ``thermal_pin`` (thermal, each image standardised), ``thermal_init``
(thermal, the model started from ``--teacher``). Batch 8, 128 px crops, lr 1e-3, bf16 autocast,
the ``cpu`` preset's model; one torch thread. Example (docs/segmentation.md)::

    python tools/grey_diagnostic.py data/seg/aligned rgb
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import torch.nn.functional as F

from lightsout.segmentation import models, train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("aligned", help="an aligned folder (lightsout align) with a truth column")
    ap.add_argument(
        "mode", choices=("thermal", "rgb", "rgbgrey", "grey3", "thermal_pin", "thermal_init")
    )
    ap.add_argument("--teacher", help="checkpoint for thermal_init")
    ap.add_argument("--steps", type=int, default=150)
    a = ap.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    ch = 3 if a.mode in ("rgb", "grey3") else 1
    ds = train.TileDataset(a.aligned, "train", ch, 128, True, 0, label_column="truth")
    if a.mode in ("rgb", "rgbgrey", "grey3"):  # the warped RGB beside each thermal crop
        ds.table["image"] = ds.table["image"].str.replace("/images/", "/rgb/")
    cw = train.class_weights(ds, "inverse_sqrt", 10.0)
    conf = train.resolve_conf("cpu", {"model": {"in_channels": ch, "input_size": 128}})
    m = models.build_model(conf["model"], quiet=True)
    if a.mode == "thermal_init":
        models.init_from_checkpoint(m, a.teacher, 1)
    opt = torch.optim.Adam(m.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    losses = []
    for step in range(a.steps):
        idx = rng.integers(0, len(ds), 8)
        xs, ys = zip(*[ds[(step * 8 + j, int(i))] for j, i in enumerate(idx)], strict=True)
        x, y = torch.stack(xs), torch.stack(ys)
        if a.mode == "grey3":
            w = torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)
            g = (x.float() * w).sum(1, keepdim=True).round().clamp(0, 255).to(torch.uint8)
            x = g.expand(-1, 3, -1, -1).contiguous()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            xn = models.normalize(x)
            if a.mode == "thermal_pin":
                xn = (xn - xn.mean((2, 3), keepdim=True)) / (xn.std((2, 3), keepdim=True) + 1e-3)
            logits = m(xn)
        loss = F.cross_entropy(logits.float(), y, weight=cw, ignore_index=255)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if step % 25 == 24:
            print(a.mode, step + 1, round(float(np.mean(losses[-25:])), 3), flush=True)  # noqa: T201


if __name__ == "__main__":
    main()
