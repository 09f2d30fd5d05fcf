"""Try a student recipe on a pipeline run's aligned day pairs and score it on the night flights.

Copies ``data/seg/aligned`` with every image and label downscaled by ``--scale`` (area for the
thermal images, nearest for labels; 1 = as is), trains the student there with the ``student``
stage's recipe (``--preset cpu``, 12 epochs of 600 samples at 128 px, from scratch) plus any
``--set KEY=VALUE`` overrides, then segments the centred 512x512 crop of every night frame of
``data/sites/<site>/flights/night``, downscaled the same way, and prints the night mIoU per site and
pooled, with the per-class IoU, against the twin's true night labels. ``--scale 0.25`` gives each
128 px training crop the context of a whole 512 px pair; ``--set invert_prob=0.5`` trains with
random thermal polarity. Example (docs/segmentation.md)::

    python tools/student_recipe.py --data data --out /tmp/student_s25 --scale 0.25
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import cv2
import numpy as np
import torch

from lightsout.config import merge_conf
from lightsout.flight import read_flight
from lightsout.segmentation import models, train
from lightsout.segmentation.align import predict
from lightsout.segmentation.cli_common import overrides_from_args
from lightsout.segmentation.metrics import confusion_matrix, scores

RECIPE = {"epochs": 12, "samples_per_epoch": 600, "model": {"input_size": 128, "in_channels": 1}}


def _resize(img: np.ndarray, f: float, nearest: bool) -> np.ndarray:
    if f == 1.0:
        return img
    size = (round(img.shape[1] * f), round(img.shape[0] * f))
    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def _train(data: Path, out: Path, scale: float, conf: dict) -> Path:
    aligned = out / "aligned"
    if aligned.exists():
        shutil.rmtree(aligned)
    shutil.copytree(data / "seg" / "aligned", aligned)
    for p in aligned.rglob("*.png"):
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(p), _resize(img, scale, p.parent.name != "images"))
    return train.main(conf, aligned, out / "student", overwrite=True, preset="cpu")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
        help="override a training key (dotted for nested, value parsed as YAML); repeatable",
    )  # fmt: skip
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument(
        "--checkpoint", type=Path, help="score this student instead of training one (--scale 1)"
    )
    args = ap.parse_args()
    conf = merge_conf(train.resolve_conf("cpu", RECIPE), overrides_from_args(args), "train")
    best = args.checkpoint or _train(args.data, args.out, args.scale, conf)
    model, _ = models.load_checkpoint(best)
    pooled = np.zeros((8, 8), np.int64)
    for site in args.sites:
        flight = read_flight(args.data / "sites" / site / "flights" / "night")
        cm = np.zeros((8, 8), np.int64)
        for fid in flight.frames.frame_id:
            img = cv2.imread(str(flight.image_path("thermal", fid)), cv2.IMREAD_UNCHANGED)
            lab_path = flight.root / "truth" / "labels" / "thermal" / f"{fid}.png"
            lab = cv2.imread(str(lab_path), cv2.IMREAD_UNCHANGED)
            h, w = lab.shape
            y0, x0 = (h - 512) // 2, (w - 512) // 2
            img = _resize(img[y0 : y0 + 512, x0 : x0 + 512], args.scale, False)
            lab = _resize(lab[y0 : y0 + 512, x0 : x0 + 512], args.scale, True)
            with torch.no_grad():
                cls, _ = predict(model, img, 1, torch.device("cpu"))
            cm += confusion_matrix(lab, cls, 8)
        print(f"{site} night mIoU {scores(cm)['mean']['iou']:.3f}", flush=True)
        pooled += cm
    sc = scores(pooled)
    per_class = {
        k: None if v["iou"] is None else round(v["iou"], 3) for k, v in sc["per_class"].items()
    }
    print(f"pooled night mIoU {sc['mean']['iou']:.3f} {per_class}")


if __name__ == "__main__":
    main()
