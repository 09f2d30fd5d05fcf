"""What the ASPP's dilated taps do to a model trained on small crops, measured at inference.

A DeepLabV3+ trained on 128 px crops at output stride 16 sees 8x8 feature maps, where the ASPP's
separable 3x3 convolutions at dilations 12/24/36 reach only zero padding except at their centre
tap: the other eight taps of each are never trained. At inference on a whole frame (a 640x512
thermal frame gives 40x32 features) those untrained taps land on real features. This tool scores
one checkpoint twice on the same frames, as the stages score it (``lightsout.segmentation.
evaluate``): as trained, and with every dilated ASPP kernel cut to its centre tap (what training
saw). Example, after ``dvc repro student`` (docs/segmentation.md, "The ASPP's dilated taps")::

    python tools/aspp_context.py data/seg/student/train/best.pt \\
        --data data/seg/aligned --reference truth --data data/sites/{pier,vic,city,west}/flights/night
    python tools/aspp_context.py data/seg/teacher/train/best.pt --split val \\
        --data data/seg/dataset --data data/sites/{pier,vic,city,west}/flights/day_pairs

Each ``--data`` group is scored as the stages score it: an aligned or aggregated folder against
its ``--reference`` column (``--split`` of its manifest), a flight on its full frames.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from lightsout import taxonomy as tx
from lightsout.segmentation import metrics, models
from lightsout.segmentation.align import predict
from lightsout.segmentation.evaluate import default_conf, iter_labelled
from lightsout.segmentation.nets import ASPP


def centre_taps_only(model: torch.nn.Module) -> int:
    """Zero every dilated ASPP depthwise kernel but its centre tap; returns the kernels cut."""
    n = 0
    for mod in model.modules():
        if not isinstance(mod, ASPP):
            continue
        for conv in mod.modules():
            if isinstance(conv, torch.nn.Conv2d) and conv.dilation[0] > 1:
                with torch.no_grad():
                    centre = conv.weight[:, :, 1, 1].clone()
                    conv.weight.zero_()
                    conv.weight[:, :, 1, 1] = centre
                n += 1
    return n


def score(model, cin: int, data: list[Path], conf: dict) -> tuple[float, list[float]]:
    K = tx.NUM_CLASSES
    cm = np.zeros((K, K), np.int64)
    for d in data:
        for _, img, lab in iter_labelled(d, conf, cin):
            pred, _ = predict(model, img, cin, torch.device("cpu"))
            cm += metrics.confusion_matrix(lab, pred, K)
    sc = metrics.scores(cm)
    return sc["mean"]["iou"], [sc["per_class"][c]["iou"] for c in sc["per_class"]]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--data", type=Path, nargs="+", action="append", required=True,
                   help="folders scored together (repeat --data for another pooled set)")  # fmt: skip
    p.add_argument("--reference", default="label", help="manifest column (label or truth)")
    p.add_argument("--split", default="all", help="manifest split: all, train or val")
    p.add_argument("--crop-size", type=int, default=0, help="flights: the centred crop (0 = full)")
    a = p.parse_args()
    for group in a.data:
        conf = {
            **default_conf,
            "reference": a.reference,
            "split": a.split,
            "crop_size": a.crop_size,
        }
        row = {"data": [str(d) for d in group]}
        for variant in ("as_trained", "centre_taps_only"):
            model, tconf = models.load_checkpoint(a.checkpoint)
            if variant == "centre_taps_only":
                row["kernels_cut"] = centre_taps_only(model)
            miou, per_class = score(model, tconf["model"]["in_channels"], group, conf)
            row[variant] = {"miou": round(miou, 4), "iou": [round(v, 3) for v in per_class]}
        print(json.dumps(row))


if __name__ == "__main__":
    main()
