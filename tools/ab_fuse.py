"""Compare filter configurations on a pipeline run's own fixes, without re-running anything else.

Each variant (a JSON object of ``lightsout.tracking.filter`` overrides) is run through
``lightsout.tracking.fuse.fuse`` over every site's ``data/loc/<site>/estimates.csv`` and night
flight prior; prints the fused track's RMSE_2D / median 2D error per site against the truth the
fixes table carries, beside the fixes' own RMSE. First it prints how rough each site's onboard
prior is step to step: the error of each prior increment against the true one, as a fraction of
the step, and its per-axis RMS per metre flown (what the filter's ``drift_per_m`` models), per site
and pooled. Example (docs/tracking.md)::

    python tools/ab_fuse.py --data data '{}' '{"vio_bias_states": true}'
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from lightsout.flight import read_flight
from lightsout.tracking.fuse import fuse
from lightsout.tracking.fuse_track import read_fixes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="+", help="JSON objects of filter overrides")
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    pooled = []
    for site in args.sites:
        fixes = read_fixes(args.data / "loc" / site / "estimates.csv")
        d_prior = np.diff(fixes[["prior_x_m", "prior_y_m"]].to_numpy(), axis=0)
        d_true = np.diff(fixes[["truth_x_m", "truth_y_m"]].to_numpy(), axis=0)
        step = np.linalg.norm(d_true, axis=1)
        ratio = np.linalg.norm(d_prior - d_true, axis=1) / step
        # the filter's odometry noise is drift_per_m * step per axis (1 sigma): its estimate is the
        # RMS over steps of the per-axis increment error over the step
        per_axis = np.square(d_prior - d_true).sum(1) / 2 / step**2
        pooled.append(per_axis[np.isfinite(per_axis)])
        print(
            f"{site}: prior increment error / step, median {np.nanmedian(ratio):.1%}"
            f" (steps of {np.nanmedian(step):.1f} m); per-axis RMS per metre"
            f" {np.sqrt(np.nanmean(per_axis)):.3f}"
        )
    print(f"all sites: per-axis RMS per metre {np.sqrt(np.mean(np.concatenate(pooled))):.3f}")
    for text in args.variants:
        variant = json.loads(text)
        cells = []
        for site in args.sites:
            fixes = read_fixes(args.data / "loc" / site / "estimates.csv")
            frames = read_flight(args.data / "sites" / site / "flights" / "night").frames
            fused = fuse(fixes, frames, variant)
            truth = fixes.set_index("frame_id").loc[fused.frame_id, ["truth_x_m", "truth_y_m"]]
            err = np.hypot(*(fused[["x_m", "y_m"]].to_numpy() - truth.to_numpy()).T)
            fix_rmse = float(np.sqrt(np.nanmean(fixes.error_m.to_numpy() ** 2)))
            cells.append(
                f"{site} {np.sqrt(np.mean(err**2)):.2f}/{np.median(err):.2f} (fixes {fix_rmse:.2f})"
            )
        print(f"{json.dumps(variant)}: " + " | ".join(cells))


if __name__ == "__main__":
    main()
