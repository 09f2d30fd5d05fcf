"""Rerun the ``track`` stage's fused and closed-loop tracks on a pipeline run's own inputs.

For each site this calls ``lightsout.tracking.fuse_track.main`` exactly as the ``track`` stage does
(its fixes, night flight, map, student class maps and confusion matrix, the ``track`` section of
``params.yaml``), with optional JSON overrides merged on top, and prints RMSE_2D / median of the
fused and the closed-loop tracks from ``comparison.csv``, and the closed loop's NEES against the
truth (``lightsout.tracking.fuse.consistency``: mean, and the fraction of frames beyond the
chi-square(2) 99% bound; 2 and about 0.01 for a consistent filter). The yaw study and the recording are
switched off (they do not change the tracks). Use it to A/B the tracking code or its settings
without rerunning the pipeline; the run's own ``data/track/<site>/comparison.csv`` is the
baseline. Example (docs/tracking.md)::

    python tools/ab_track.py --data data --out /tmp/ab_track '{}' '{"filter": {"gate_prob": 0.99}}'
    python tools/ab_track.py --data data --out /tmp/ab_true --true-labels \\
        --localize '{"min_edge_density": 0}' --sites pier vic city

(``--true-labels`` keeps the batch fusion on the run's own fixes; only the closed loop's searches
see the true class maps. True class maps have fewer edge pixels than the student's, so most
frames fall below the paper's evidence gate unless ``min_edge_density`` is lowered.)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
import yaml

from lightsout.config import merge_conf
from lightsout.flight import read_flight
from lightsout.tracking import fuse_track
from lightsout.tracking.fuse import consistency


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="*", default=["{}"], help="JSON overrides of track.conf")
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument("--out", type=Path, required=True, help="scratch folder for the tracks")
    ap.add_argument("--true-labels", action="store_true",
                    help="the closed loop on the night frames' true class maps (identity confusion)"
                    " instead of the student's: what the map and the filter do with perfect"
                    " segmentation")  # fmt: skip
    ap.add_argument("--localize", default="{}",
                    help="JSON overrides of the closed loop's localiser (keys of "
                    "lightsout.localization.search.default_conf), e.g. '{\"min_edge_density\": 0}'")  # fmt: skip
    args = ap.parse_args()
    stage = (yaml.safe_load(args.params.read_text()).get("track") or {}).get("conf") or {}
    base = merge_conf(fuse_track.default_conf, stage, "track")
    base = merge_conf(base, {"write_rrd": False, "yaw_study": {"max_frames": 0}}, "track")
    # the stage's localize section lists only the keys it sets: add to it here (the localiser
    # refuses an unknown key when it is built)
    base["closed_loop"]["localize"].update(json.loads(args.localize))
    d = args.data
    for i, text in enumerate(args.variants or ["{}"]):
        conf = merge_conf(base, json.loads(text), "track")  # unknown keys fail here, not later
        cells = []
        for site in args.sites:
            out = fuse_track.main(
                conf,
                d / "loc" / site / "estimates.csv",
                d / "sites" / site / "flights" / "night",
                args.out / f"v{i}" / site,
                overwrite=True,
                map_dir=d / "map" / site / "map" / "map",
                labels_dir=None
                if args.true_labels
                else d / "loc" / site / "segmentation" / "labels",
                confusion_path=None
                if args.true_labels
                else d / "seg" / "student" / "confusion" / "confusion.json",
            )
            cmp = pd.read_csv(out / "comparison.csv").set_index("track")
            cell = [f"{site}"]
            for track in ("fused", "closed_loop", "closed_loop_smoothed"):
                if track in cmp.index:
                    r = cmp.loc[track]
                    cell.append(f"{track} {r.rmse_2d_m:.2f}/{r.median_2d_m:.2f}")
            loop = out / "closed_loop.csv"
            if loop.exists():
                truth = read_flight(d / "sites" / site / "flights" / "night").truth
                track = pd.read_csv(loop, dtype={"frame_id": str})
                c = consistency(track, truth)  # its NEES needs no gate
                cell.append(
                    f"NEES {c['nees_mean']:.2f}, {100 * c['nees_frac_above_99']:.0f}% > 99%"
                )
            cells.append(" ".join(cell))
        print(f"{text}: " + " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
