"""Night adaptation and a second localisation pass on a pipeline run's own outputs.

Runs ``lightsout.adapt.stage.adapt_students`` on a finished ``dvc repro`` (the night flights, the
fused maps, the first pass's closed-loop tracks and the day student), then for each site the
``localize`` and ``track`` stages' code again with that site's held-out adapted student and its
confusion matrix, with the ``localize.conf`` and ``track.conf`` sections of ``params.yaml``
(ablations, yaw study and recordings off). It prints the report's night adaptation table
(first pass against second, ``lightsout.adapt.summary.adaptation_section``) and writes it
with its metrics to ``OUT/adaptation.md`` and ``OUT/metrics.json``. docs/segmentation.md, "Night
adaptation", has the figures and why this is not a pipeline stage. Example::

    python tools/adapt_pass.py --data data --out /tmp/adapt_pass
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pandas as pd
import yaml

from lightsout import setup_logging
from lightsout.adapt import stage
from lightsout.adapt.summary import AdaptationResult, adaptation_section
from lightsout.config import jsonable, merge_conf
from lightsout.localization import localize
from lightsout.localization.stage import localize_flight
from lightsout.tracking import fuse_track


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--folds", default='[["pier", "city"], ["vic", "west"]]', help="JSON")
    ap.add_argument("--conf", default="{}", help="JSON overrides of adapt.stage.default_conf")
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    args = ap.parse_args()
    setup_logging()
    params = yaml.safe_load(args.params.read_text()) or {}
    folds = json.loads(args.folds)
    sites = [s for f in folds for s in f]
    d = args.data
    inputs = {
        s: {
            "flight": d / "sites" / s / "flights" / "night",
            "labelled_map": d / "map" / s / "map" / "labelled",
            "track": d / "track" / s / "closed_loop.csv",
        }
        for s in sites
    }
    night = stage.adapt_students(
        json.loads(args.conf),
        inputs,
        folds,
        d / "seg" / "student" / "train" / "best.pt",
        args.out / "night",
    )
    loc_conf = merge_conf(
        localize.default_conf,
        (params.get("localize") or {}).get("conf") or {},
        "localize",
    )
    loc_conf = merge_conf(loc_conf, {"record": False}, "localize")
    track_conf = merge_conf(
        fuse_track.default_conf, (params.get("track") or {}).get("conf") or {}, "track"
    )
    track_conf = merge_conf(
        track_conf, {"write_rrd": False, "yaw_study": {"max_frames": 0}}, "track"
    )
    results = {}
    for s in sites:
        student = args.out / "night" / "students" / s
        loc = args.out / "loc" / s
        localize_flight(
            loc_conf,
            inputs[s]["flight"],
            d / "map" / s / "map" / "map",
            student / "best.pt",
            student / "confusion.json",
            loc,
        )
        tr = fuse_track.main(
            track_conf,
            loc / "estimates.csv",
            inputs[s]["flight"],
            args.out / "track" / s,
            overwrite=True,
            map_dir=d / "map" / s / "map" / "map",
            labels_dir=loc / "segmentation" / "labels",
            confusion_path=student / "confusion.json",
        )
        results[s] = AdaptationResult(
            segmentation=night["sites"][s],
            first=pd.read_csv(d / "track" / s / "comparison.csv"),
            adapted=pd.read_csv(tr / "comparison.csv"),
        )
    lines, metrics = adaptation_section(results)
    (args.out / "adaptation.md").write_text("\n".join(lines) + "\n")
    (args.out / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=1) + "\n")
    print("\n".join(lines), flush=True)


if __name__ == "__main__":
    main()
