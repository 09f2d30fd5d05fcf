"""Single-frame fixes split by whether the onboard prior left the truth inside the search square.

The localiser searches +-``search_radius_m`` (30 m) about the frame's prior. Where the drifting
prior is further off than that, the true position is outside the search and no fix can be right.
This prints, per site of a finished run, the fixes' RMSE_2D and median over all frames and over
the frames whose prior is within the radius (frames without a fix are counted, not scored; from ``data/loc/<site>/estimates.csv``: ``error_m``,
``prior_error_m``). Example (docs/segmentation.md, session 15)::

    python tools/fixes_in_range.py --data data --sites pier vic city west
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd


def summary(errors: np.ndarray) -> str:
    """RMSE_2D and median over the frames with a fix; frames without one (NaN) are counted."""
    fixed = errors[np.isfinite(errors)]
    none = f", {errors.size - fixed.size} without a fix" if fixed.size < errors.size else ""
    if fixed.size == 0:
        return f"no fixes ({errors.size} frames)"
    rmse = float(np.sqrt(np.mean(fixed**2)))
    return (
        f"RMSE_2D {rmse:.2f} m, median {float(np.median(fixed)):.2f} m ({fixed.size} fixes{none})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="a pipeline run's data/")
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument("--radius", type=float, default=30.0, help="the search half-width (m)")
    args = ap.parse_args()
    for site in args.sites:
        path = args.data / "loc" / site / "estimates.csv"
        table = pd.read_csv(path)
        missing = {"error_m", "prior_error_m"} - set(table.columns)
        if missing:
            raise SystemExit(f"{path}: no column(s) {sorted(missing)} (no truth for this site?)")
        err = table["error_m"].to_numpy(float)
        # the search is a square of half-width radius about the prior: inside it on both axes
        dx = (table["prior_x_m"] - table["truth_x_m"]).abs().to_numpy(float)
        dy = (table["prior_y_m"] - table["truth_y_m"]).abs().to_numpy(float)
        inside = (dx <= args.radius) & (dy <= args.radius)
        print(
            f"{site}: all {summary(err)}; prior within +-{args.radius:g} m: {summary(err[inside])};"
            f" prior outside: {int((~inside).sum())} frames"
        )


if __name__ == "__main__":
    main()
