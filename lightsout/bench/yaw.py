"""``lightsout bench yaw``: what the joint yaw search costs and buys on a night flight.

Reads a night flight, its semantic map, optionally the student's class maps (default: the flight's
true class maps, to measure the estimator apart from segmentation) and confusion matrix; injects
yaw errors of ``--levels`` degrees (sign alternating frame to frame) into the first ``--max-frames``
frames' attitude and localises each about its onboard prior, translation-only and with
``lightsout.tracking.yaw.yaw_search``. Prints, per level: position error of both (RMSE_2D, median,
% > 5 m), the median residual yaw after the search, the time per frame of both and the x-fold
cost, then the same as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np

from ..localization.localize import frame_inputs
from ..tracking.yaw import yaw_injection_study
from .flight_inputs import add_flight_arguments, load_flight_and_localizer

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_flight_arguments(parser)
    parser.add_argument("--levels", type=float, nargs="+", default=[0.0, 1.0, 2.0, 4.0])
    parser.add_argument("--max-frames", type=int, default=0, help="0 = every frame")
    parser.add_argument(
        "--yaw-levels",
        type=str,
        default="",
        help='yaw search levels as JSON, e.g. "[[4, 2], [1, 1], [0.5, 0.5]]" (default: the conf)',
    )
    parser.add_argument("--csv", type=Path, default=None, help="also write the per-frame table")


def run(args: argparse.Namespace) -> int:
    flight, loc = load_flight_and_localizer(args, "the yaw benchmark")
    frames = frame_inputs(flight, "thermal", args.labels)
    if args.max_frames:
        frames = frames[: args.max_frames]
    tr = flight.truth.astype({"frame_id": str}).set_index("frame_id")
    txy = tr.loc[[f.frame_id for f in frames], ["x_m", "y_m"]].to_numpy(float)
    yconf = {"levels": json.loads(args.yaw_levels)} if args.yaw_levels else None
    t0 = time.perf_counter()
    summary, per = yaw_injection_study(loc, frames, txy, list(args.levels), yconf)
    wall = time.perf_counter() - t0
    if args.csv:
        per.to_csv(args.csv, index=False)
    t = summary.pivot(index="yaw_error_deg", columns="search")
    cost = (t["time_ms_median"]["yaw"] / t["time_ms_median"]["translation"]).to_numpy()
    print(f"flight {flight.root} ({len(frames)} frames, camera {frames[0].camera.width}x"
          f"{frames[0].camera.height}, labels {'truth' if args.labels is None else args.labels})")  # fmt: skip
    print(summary.round(3).to_string(index=False))
    print(f"yaw search cost: {np.round(cost, 1).tolist()} x the translation-only search "
          f"(median per frame, per level); total wall {wall:.0f} s")  # fmt: skip
    rec = {"frames": len(frames), "wall_s": wall, "cost_x": [float(c) for c in cost],
           "summary": summary.to_dict("records")}  # fmt: skip
    print(json.dumps(rec, default=float))
    return 0
