"""How to prune: the kept fraction, the map's labels against the truth and the night fixes' error.

For each site of a pipeline run this re-prunes the labelled cloud (``data/map/<site>/map/labelled``,
the fused labels before pruning) with each variant asked for (overrides of ``prune`` in the
``fuse`` section's conf), and prints per variant:

* ``kept``: the kept fraction;
* ``agree``: the share of the pruned map's points whose class is the true one (nearest true
  surface sample within 0.5 m, as ``lightsout.mapping.evaluate`` does);
* ``recall``: the share of the twin's true class-boundary points (surface samples at 0.25 m with
  another class within 0.4 m) that have a kept point within 1 m;
* unless ``--no-localize``, RMSE_2D, median and frames over 5 m of the night fixes against that
  map, with the run's own student class maps (``data/loc/<site>/segmentation/labels``) and
  confusion matrix, exactly as the ``localize`` stage does (same ``params.yaml`` section).

The variant ``{}`` is the run's own pruning when ``params.yaml`` has no prune overrides, so its
row reproduces the run's ``data/loc/<site>/metrics.json``. Examples (docs/mapping.md)::

    python tools/prune_sweep.py --data data --min-support 2 3 4 --out /tmp/prune_sweep
    python tools/prune_sweep.py --data data --out /tmp/prune_sweep \\
        --variant '{}' '{"mode_filter_passes": 1}' '{"mode_filter_passes": 2}'
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import yaml

from lightsout.localization.localize import main as localize
from lightsout.mapping.evaluate import label_agreement
from lightsout.mapping.prune import prune_to_class_edges
from lightsout.semantic_map import SemanticMap, read_map, write_map
from lightsout.twin import sample_surface_points


def true_boundary(site_dir: Path, spacing_m: float = 0.25, radius_m: float = 0.4):
    """The twin's true surface samples, their classes and which of them lie on a class boundary."""
    from scipy.spatial import cKDTree

    txyz, tcls = sample_surface_points(site_dir, spacing_m=spacing_m)
    _, j = cKDTree(txyz).query(txyz, k=9, distance_upper_bound=radius_m)
    found = j < len(txyz)
    other = found & (tcls[np.minimum(j, len(txyz) - 1)] != tcls[:, None])
    return txyz, tcls, other.any(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument("--variant", nargs="+", default=[], help="prune overrides, as JSON objects")
    ap.add_argument("--min-support", type=int, nargs="+", default=[],
                    help="shorthand for variants {\"min_support\": N}")  # fmt: skip
    ap.add_argument("--out", type=Path, required=True, help="scratch folder for maps and fixes")
    ap.add_argument("--no-localize", action="store_true", help="map figures only")
    args = ap.parse_args()
    from scipy.spatial import cKDTree

    params = yaml.safe_load(args.params.read_text())
    loc_conf = (params.get("localize") or {}).get("conf") or {}
    base = ((params.get("fuse") or {}).get("conf") or {}).get("prune") or {}
    variants = [json.loads(v) for v in args.variant]
    variants += [{"min_support": m} for m in args.min_support]
    if not variants:
        ap.error("give --variant and/or --min-support")
    print(f"prune overrides from {args.params}: {base}")
    print("site  kept_%  agree_%  recall_%  rmse_2d_m  median_m  over_5m  variant")
    for site in args.sites:
        labelled = read_map(args.data / "map" / site / "map" / "labelled")
        txyz, tcls, on_boundary = true_boundary(args.data / "sites" / site)
        for n, variant in enumerate(variants):
            r = prune_to_class_edges(labelled.xyz, labelled.cls, labelled.rgb, {**base, **variant})
            agree = label_agreement(r.xyz, r.cls, txyz, tcls, 0.5)["agreement"]
            d, _ = cKDTree(r.xyz).query(txyz[on_boundary], k=1, distance_upper_bound=1.0)
            row = (f"{site:5s} {100 * r.stats['kept_fraction']:6.2f} {100 * agree:8.2f} "
                   f"{100 * np.isfinite(d).mean():9.2f}")  # fmt: skip
            if not args.no_localize:
                pruned = SemanticMap(
                    r.xyz, r.cls, labelled.frame, r.rgb, r.stats["voxel_size_m"], labelled.meta
                )
                map_dir = write_map(pruned, args.out / "maps" / f"{site}_{n}", overwrite=True)
                out = args.out / "loc" / f"{site}_{n}"
                localize(
                    {**loc_conf, "record": False},
                    args.data / "sites" / site / "flights" / "night",
                    map_dir,
                    out,
                    labels_dir=args.data / "loc" / site / "segmentation" / "labels",
                    confusion_path=args.data / "seg" / "student" / "confusion" / "confusion.json",
                    overwrite=True,
                )
                m = json.loads((out / "metrics.json").read_text())
                row += f" {m['rmse_2d_m']:10.2f} {m['error_median_m']:9.2f} {m['large_errors']:8d}"
            else:
                row += f" {'':10s} {'':9s} {'':8s}"
            print(f"{row}  {json.dumps(variant)}", flush=True)


if __name__ == "__main__":
    main()
