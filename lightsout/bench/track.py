"""``lightsout bench track``: closed loop vs open loop on a night flight whose prior drifts far.

Reads a night flight, its map and class maps (default: truth), adds a systematic drift of
``--extra-drift-per-m`` metres per metre flown (fixed direction ``--drift-dir``) to its onboard
prior, and localises every frame (1) open loop, as the paper does: about the drifting prior with
the fixed r = ``--radius-m`` (the fixes are then fused by the filter like the ``track`` stage does),
and (2) closed loop (``lightsout.tracking.closed_loop``): each search centred on the filter's
prediction with its radius. Prints drift-only / fixes-only / fused / closed-loop
(RMSE_2D, median, % > 5 m, longest excursion above 5 m), the closed loop's radii and statuses,
the time per frame, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import replace

import numpy as np

from ..localization.localize import frame_inputs
from ..tracking.closed_loop import fixes_table, open_loop, run_closed_loop
from ..tracking.fuse import fuse
from ..tracking.metrics import track_rows
from .flight_inputs import add_flight_arguments, load_flight_and_localizer

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_flight_arguments(parser)
    parser.add_argument("--extra-drift-per-m", type=float, default=0.2, help="added prior drift")
    parser.add_argument("--drift-dir", type=float, nargs=2, default=[0.8, 0.6])
    parser.add_argument("--radius-m", type=float, default=30.0, help="open-loop radius")
    parser.add_argument(
        "--filter-drift-per-m", type=float, default=None, help="filter's drift (default: matched)"
    )
    parser.add_argument("--yaw", action="store_true", help="closed loop with the yaw search")


def run(args: argparse.Namespace) -> int:
    flight, loc = load_flight_and_localizer(args, "this benchmark")
    truth = flight.truth.astype({"frame_id": str})
    prior = flight.frames.astype({"frame_id": str}).copy()
    pxy = prior[["x_m", "y_m"]].to_numpy(float)
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pxy, axis=0), axis=1))]
    u = np.asarray(args.drift_dir, float)
    u = u / np.linalg.norm(u)
    pxy = pxy + args.extra_drift_per_m * along[:, None] * u
    prior["x_m"], prior["y_m"] = pxy[:, 0], pxy[:, 1]
    frames = [
        replace(f, prior_xy=pxy[k].copy())
        for k, f in enumerate(frame_inputs(flight, "thermal", args.labels))
    ]
    fdrift = args.filter_drift_per_m
    fconf = {"drift_per_m": 0.03 + args.extra_drift_per_m if fdrift is None else fdrift}
    t0 = time.perf_counter()
    ol = open_loop(loc, frames, search_radius_m=args.radius_m)
    t_ol = time.perf_counter() - t0
    ol["time_s"] = prior.time_s.to_numpy(float)
    fx = ol[["frame_id", "time_s", "status", "x_m", "y_m", "cov_xx", "cov_xy", "cov_yy"]]
    fused = fuse(fx, prior, fconf)
    t0 = time.perf_counter()
    cl = run_closed_loop(loc, frames, prior, {"filter": fconf, "yaw": {"enabled": args.yaw}})
    t_cl = time.perf_counter() - t0
    n = len(truth)
    fin = fx[np.isfinite(fx[["x_m", "y_m"]].to_numpy(float)).all(axis=1)]
    clf = fixes_table(cl)
    clf = clf[np.isfinite(clf[["x_m", "y_m"]].to_numpy(float)).all(axis=1)]
    table = track_rows({"drift_only": prior, "fixes_only (open loop)": fin,
                        "fused (open loop)": fused, "closed_loop fixes": clf, "closed_loop": cl},
                       truth)  # fmt: skip
    cols = ["track", "n_frames", "rmse_2d_m", "median_2d_m", "pct_gt_5m",
            "longest_excursion_frames", "longest_excursion_m"]  # fmt: skip
    drift = np.linalg.norm(pxy - truth[["x_m", "y_m"]].to_numpy(float), axis=1)
    print(f"flight {flight.root}: {n} frames, {along[-1]:.0f} m flown, prior error "
          f"{drift.min():.1f}-{drift.max():.1f} m (extra drift {args.extra_drift_per_m} /m), "
          f"labels {'truth' if args.labels is None else args.labels}")  # fmt: skip
    print(table[cols].round(2).to_string(index=False))
    print(
        "closed loop radius per frame (m):", cl.search_radius_m.round(1).tolist(),
        "\nstatus:", cl.track_status.tolist(), "\ndecision:", cl.decision.tolist(),
        f"\ntime per frame: open loop {1e3 * t_ol / n:.0f} ms, closed loop {1e3 * t_cl / n:.0f} ms",
    )  # fmt: skip
    print(json.dumps({"table": table.to_dict("records"), "radius_m": cl.search_radius_m.tolist(),
                      "ms_per_frame_open": 1e3 * t_ol / n, "ms_per_frame_closed": 1e3 * t_cl / n},
                     default=float))  # fmt: skip
    return 0
