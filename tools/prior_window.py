"""How far the night prior is off, and what that does to the paper's fixed search, per site.

For each site of a pipeline's data folder it prints the night prior's drift fraction as recorded
(``flight.yaml``), its largest error, its error at the last frame and its RMSE_2D against the
truth, how many frames it leaves more than ``--radius`` (30 m, the ``localize`` stage's and the
paper's search half-width) from the true position, and how many of those have the truth outside
the search itself, a square of that half-width about the prior. Where ``<data>/loc/<site>/
estimates.csv`` exists it also splits the single-frame fixes' RMSE_2D into the frames whose prior
is within ``--radius`` of the truth and those further off, with the fixes' statuses there. Example
(docs/twin.md, README)::

    python tools/prior_window.py --data data
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from lightsout.flight import read_flight


def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument("--radius", type=float, default=30.0, help="fixed search half-width (m)")
    args = ap.parse_args()
    for site in args.sites:
        night = read_flight(args.data / "sites" / site / "flights" / "night")
        truth = night.truth.set_index("frame_id")[["x_m", "y_m"]]
        prior = night.frames.set_index("frame_id")[["x_m", "y_m"]].loc[truth.index]
        err = np.hypot(*(prior.to_numpy() - truth.to_numpy()).T)
        far = err > args.radius
        # the fixed search is a square of half-width r about the prior
        outside = np.abs(prior.to_numpy() - truth.to_numpy()).max(axis=1) > args.radius
        line = (
            f"{site}: drift {night.meta['vio_drift_fraction']:.4f}, largest {err.max():.1f} m,"
            f" end {err[-1]:.1f} m, RMSE_2D {_rmse(err):.2f} m;"
            f" {int(far.sum())} of {len(err)} frames more than {args.radius:.0f} m off,"
            f" {int(outside.sum())} outside the {args.radius:.0f} m square search"
        )
        est_path = args.data / "loc" / site / "estimates.csv"
        if est_path.exists():
            est = pd.read_csv(est_path, dtype={"frame_id": str}).set_index("frame_id")
            est = est.loc[truth.index]
            fix_err = np.hypot(*(est[["x_m", "y_m"]].to_numpy() - truth.to_numpy()).T)
            ok = np.isfinite(fix_err)
            line += (
                f"; fixes RMSE_2D where the prior is within {args.radius:.0f} m"
                f" {_rmse(fix_err[ok & ~far]):.2f} m, further {_rmse(fix_err[ok & far]):.2f} m,"
                f" statuses there {est.status[far].value_counts().to_dict()}"
            )
        print(line)


if __name__ == "__main__":
    main()
