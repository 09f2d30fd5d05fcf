"""How hard to prune: the kept fraction and the night fixes' error against ``prune.min_support``.

For each site of a pipeline run this re-prunes the labelled cloud
(``data/map/<site>/map/labelled``, the fused labels before pruning) with each ``min_support`` asked
for, prints the kept fraction, and, unless ``--no-localize``, localises the night flight against
that map with the run's own student class maps (``data/loc/<site>/segmentation/labels``) and
confusion matrix, exactly as the ``localize`` stage does (same ``params.yaml`` section), and prints
RMSE_2D, median and frames over 5 m. ``min_support`` 2 is the pipeline's default, so its row
reproduces the run's own ``data/loc/<site>/metrics.json``. Example (docs/mapping.md)::

    python tools/prune_sweep.py --data data --min-support 2 3 4 --out /tmp/prune_sweep
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import yaml

from lightsout.localization.localize import main as localize
from lightsout.mapping.prune import prune_to_class_edges
from lightsout.semantic_map import read_map, write_map


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument("--min-support", type=int, nargs="+", default=[2, 3, 4])
    ap.add_argument("--out", type=Path, required=True, help="scratch folder for maps and fixes")
    ap.add_argument("--no-localize", action="store_true", help="kept fractions only")
    args = ap.parse_args()
    loc_conf = (yaml.safe_load(args.params.read_text()).get("localize") or {}).get("conf") or {}
    print("site  min_support  kept_fraction  rmse_2d_m  median_m  over_5m")
    for site in args.sites:
        labelled = read_map(args.data / "map" / site / "map" / "labelled")
        for ms in args.min_support:
            r = prune_to_class_edges(labelled.xyz, labelled.cls, labelled.rgb, {"min_support": ms})
            row = f"{site:5s} {ms:11d} {r.stats['kept_fraction']:14.3f}"
            if not args.no_localize:
                map_dir = write_map(
                    dataclasses.replace(labelled, xyz=r.xyz, cls=r.cls, rgb=r.rgb),
                    args.out / "maps" / f"{site}_ms{ms}",
                    overwrite=True,
                )
                out = args.out / "loc" / f"{site}_ms{ms}"
                localize(
                    {**loc_conf, "record": False},
                    args.data / "twin" / site / "flights" / "night",
                    map_dir,
                    out,
                    labels_dir=args.data / "loc" / site / "segmentation" / "labels",
                    confusion_path=args.data / "seg" / "student" / "confusion" / "confusion.json",
                    overwrite=True,
                )
                m = json.loads((out / "metrics.json").read_text())
                row += f" {m['rmse_2d_m']:10.2f} {m['error_median_m']:9.2f} {m['large_errors']:8d}"
            print(row, flush=True)


if __name__ == "__main__":
    main()
