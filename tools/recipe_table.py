"""Tabulate training runs: the folders ``tools/teacher_recipe.py --out`` writes, or a pipeline
run's ``data/seg/teacher`` and ``data/seg/student``.

Each argument is a run folder holding the stage's ``metrics.json``. Runs whose
folder names differ only in a trailing ``_seed<N>`` form one group, and each group gets the mean
and the sample standard deviation of its runs, so that a recipe's gain can be set against the
spread that the seed alone gives. Example (docs/segmentation.md, "Seeds")::

    python tools/teacher_recipe.py --data data --out W/scale0.5_seed1 --set seed=1
    python tools/teacher_recipe.py --data data --out W/scale1.0_seed1 --set seed=1 \\
        --set model.input_scale=1.0
    python tools/recipe_table.py W/*
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
from pathlib import Path

SPLITS = ("val", "heldout", "night", "day")


def read_run(folder: Path, per_class: str | None = None) -> dict[str, float]:
    """mIoU (%) per split in ``folder/metrics.json``, or one split's IoU (%) per class.

    A missing file is an error; so is a ``per_class`` split the file lacks. Classes whose IoU is
    undefined (absent from both truth and prediction) are left out.
    """
    path = folder / "metrics.json"
    if not path.is_file():
        raise SystemExit(f"{path}: no metrics.json (did the recipe run finish?)")
    metrics = json.loads(path.read_text())
    if per_class is None:
        return {s: 100 * metrics[s]["mean"]["iou"] for s in SPLITS if s in metrics}
    if per_class not in metrics:
        raise SystemExit(f"{path}: no split {per_class!r} (it has {sorted(metrics)})")
    return {
        c: 100 * v["iou"]
        for c, v in metrics[per_class]["per_class"].items()
        if v["iou"] is not None
    }


def group_name(folder: Path) -> str:
    """The folder name without a trailing ``_seed<N>``."""
    return re.sub(r"_seed\d+$", "", folder.name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("runs", type=Path, nargs="+", help="run folders with a metrics.json each")
    ap.add_argument("--per-class", metavar="SPLIT", help="IoU per class on SPLIT (e.g. heldout)")
    args = ap.parse_args()
    runs = {folder: read_run(folder, args.per_class) for folder in sorted(args.runs)}
    keys = SPLITS if args.per_class is None else list(next(iter(runs.values())))
    splits = [s for s in keys if any(s in r for r in runs.values())]
    print("| run | " + " | ".join(splits) + " |")
    print("|---" * (len(splits) + 1) + "|")
    for folder, r in runs.items():
        print(
            f"| {folder.name} | "
            + " | ".join(f"{r.get(s, float('nan')):.1f}" for s in splits)
            + " |"
        )
    groups: dict[str, list[dict[str, float]]] = {}
    for folder, r in runs.items():
        groups.setdefault(group_name(folder), []).append(r)
    print()
    print("| recipe | runs | " + " | ".join(f"{s} mean +- sd" for s in splits) + " |")
    print("|---" * (len(splits) + 2) + "|")
    for name, rs in groups.items():
        cells = []
        for s in splits:
            vals = [r[s] for r in rs if s in r]
            sd = statistics.stdev(vals) if len(vals) > 1 else float("nan")
            cells.append(f"{statistics.fmean(vals):.1f} +- {sd:.1f}")
        print(f"| {name} | {len(rs)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
