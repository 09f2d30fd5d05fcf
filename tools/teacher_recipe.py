"""Try a teacher recipe on a pipeline run's data set, scored as the ``teacher`` stage scores its own.

Trains with the ``teacher`` section of ``params.yaml`` (preset and conf) plus any ``--set
KEY=VALUE`` overrides, through the stage's own call (``lightsout.segmentation.stage
.train_and_evaluate``): validation mIoU on the aggregated tiles, and mIoU on the held-out day-pair
RGB frames of every site against the twin's true labels, pooled and per class (the pairs are
taken from 30 to 175 m above ground, the mapping frames the teacher trains on from about 120 m).
Prints the stage's own figures (``data/seg/teacher/metrics.json``) beside the new recipe's.

``--student`` does the same for the ``student`` stage: its section of ``params.yaml``, trained on
the run's aligned day pairs (``data/seg/aligned``, the pipeline teacher's pseudo-labels) and scored
as the stage scores it (``night`` and ``day`` against the twin's true labels). Examples
(docs/segmentation.md)::

    python tools/teacher_recipe.py --data data --out /tmp/teacher_zoom --set zoom_range=[0.7,2.5]
    python tools/teacher_recipe.py --student --data data --out /tmp/student_seed1 --set seed=1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

from lightsout import setup_logging
from lightsout.segmentation import stage
from lightsout.segmentation.cli_common import overrides_from_args


def _deep_update(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _deep_update(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("data"), help="a pipeline run's data/")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--out", type=Path, required=True, help="scratch folder for the new model")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--student", action="store_true", help="the student stage's recipe instead")
    args = ap.parse_args()
    setup_logging()
    params = yaml.safe_load(args.params.read_text())
    sites = list(params["sites"])
    name = "student" if args.student else "teacher"
    conf = _deep_update(params[name].get("conf", {}), overrides_from_args(args))
    flight, data, camera = (
        ("night", "aligned", "thermal") if args.student else ("day_pairs", "dataset", "rgb")
    )
    result = stage.train_and_evaluate(
        conf,
        args.data / "seg" / data,
        args.out,
        preset=params[name].get("preset"),
        student=args.student,
        eval_flights=[args.data / "sites" / s / "flights" / flight for s in sites],
        eval_conf={"camera": camera},
    )
    print("conf", conf, "->", result["checkpoint"])
    runs = {"new": json.loads((args.out / "metrics.json").read_text())}
    own = args.data / "seg" / name / "metrics.json"
    if own.exists():
        runs["pipeline"] = json.loads(own.read_text())
    for label, m in runs.items():
        for split in ("val", "heldout", "night", "day"):
            if split in m:
                per = {  # IoU is None for a class neither truth nor prediction has
                    c: None if v["iou"] is None else round(100 * v["iou"], 1)
                    for c, v in m[split]["per_class"].items()
                }
                print(f"{label:9s} {split:8s} mIoU {100 * m[split]['mean']['iou']:.1f}%  {per}")


if __name__ == "__main__":
    main()
