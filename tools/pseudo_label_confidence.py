"""Pseudo-labels kept by the teacher's confidence: how many pixels survive, and how right they are.

Reruns the ``align`` stage's own call (``lightsout.segmentation.stage.align_flights``) on a
pipeline run's day pairs and teacher, once per ``--min-confidence`` value (``align.min_confidence``:
pixels whose softmax maximum is below it become IGNORE), and prints for each the share of the
RGB-thermal overlap left unlabelled and the kept pseudo-labels' mIoU and pixel accuracy against the
twin's true thermal labels, per site and pooled. Each variant is written as a data folder
(``OUT/conf<value>/seg/aligned``, with ``sites`` linked to the run's), so the student stage's recipe
can be trained and scored on it as the stage does::

    python tools/pseudo_label_confidence.py --data data --out W --min-confidence 0 0.5 0.7 0.9
    python tools/teacher_recipe.py --student --data W/conf0.7 --out W/conf0.7/student
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from lightsout import setup_logging
from lightsout.segmentation import stage


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("data"), help="a pipeline run's data/")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--out", type=Path, required=True, help="scratch folder for the variants")
    ap.add_argument("--min-confidence", type=float, nargs="+", required=True)
    args = ap.parse_args()
    setup_logging()
    params = yaml.safe_load(args.params.read_text())
    sites = list(params["sites"])
    flights = [str(args.data / "sites" / s / "flights" / "day_pairs") for s in sites]
    teacher = args.data / "seg" / "teacher" / "train" / "best.pt"
    rows = []
    for t in args.min_confidence:
        root = args.out / f"conf{t:g}"
        (root / "seg").mkdir(parents=True, exist_ok=True)
        if not (root / "sites").exists():
            (root / "sites").symlink_to((args.data / "sites").resolve())
        conf = {**params["align"].get("conf", {}), "min_confidence": t}
        out = root / "seg" / "aligned"
        stage.align_flights(conf, flights, teacher, out, params["align"].get("correspondences"))
        for label in sorted(p.name for p in out.iterdir() if (p / "summary.json").exists()):
            s = json.loads((out / label / "summary.json").read_text())
            rows.append((t, label, s["low_confidence_fraction"], s["pseudo_label_vs_truth"]))
        merged = json.loads((out / "summary.json").read_text())  # pooled by align_flights
        unsure = [f["low_confidence_fraction"] for f in merged["pseudo_labels"].values()]
        rows.append((t, "pooled", float(np.mean(unsure)), merged["pseudo_label_vs_truth"]))
    print("min_confidence  flight        unlabelled  mIoU vs truth  pixel acc.  per class IoU")
    print("(unlabelled: the share of the overlap below min_confidence; pooled: the flights' mean)")
    for t, label, unsure, pl in rows:
        if pl is None:  # a real flight: no true labels to score against
            print(f"{t:<15g} {label:<13s} {100 * unsure:9.1f}%  (no true labels)")
            continue
        per = {
            c: None if v["iou"] is None else round(100 * v["iou"], 1)
            for c, v in pl["per_class"].items()
        }
        print(
            f"{t:<15g} {label:<13s} {100 * unsure:9.1f}%  {100 * pl['mean']['iou']:12.1f}%"
            f"  {100 * pl['pixel_accuracy']:9.1f}%  {per}"
        )


if __name__ == "__main__":
    main()
