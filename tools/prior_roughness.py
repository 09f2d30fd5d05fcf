"""How rough the twin's VIO prior is from one step to the next, over many seeds, on real flight paths.

For each night flight given (its ``truth/poses.csv`` path), draws ``--seeds`` priors with
``lightsout.twin.flights.vio_prior`` at the twin's ``vio_drift_fraction`` and prints the per-axis
RMS of each prior increment's error per metre of the step (what the tracking filter's
``drift_per_m`` models), its 90th percentile, and the largest error along the flight as a fraction
of the distance flown. Example (docs/twin.md)::

    python tools/prior_roughness.py data/sites/*/flights/night/truth/poses.csv
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from lightsout.twin.flights import ONBOARD_DEFAULTS, vio_prior


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("poses", nargs="+", type=Path, help="night flights' truth/poses.csv")
    ap.add_argument("--seeds", type=int, default=200)
    args = ap.parse_args()
    conf = {"vio_drift_fraction": ONBOARD_DEFAULTS["vio_drift_fraction"]}
    pooled = []
    for path in args.poses:
        xy = pd.read_csv(path)[["x_m", "y_m"]].to_numpy()
        step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
        per_axis, worst = [], []
        for seed in range(args.seeds):
            prior, _ = vio_prior(xy, conf, np.random.default_rng(seed))
            err = prior - xy
            per_axis.append(np.square(np.diff(err, axis=0)).sum(1) / 2 / step**2)
            worst.append(np.hypot(*err.T).max() / step.sum())
        per_axis = np.concatenate(per_axis)
        pooled.append(per_axis)
        print(
            f"{path}: {len(xy)} frames over {step.sum():.0f} m; per-axis RMS per metre"
            f" {np.sqrt(per_axis.mean()):.3f} (p90 {np.sqrt(np.quantile(per_axis, 0.9)):.3f});"
            f" largest error / distance flown, median {np.median(worst):.3f}"
        )
    print(f"all: per-axis RMS per metre {np.sqrt(np.concatenate(pooled).mean()):.3f}")


if __name__ == "__main__":
    main()
