"""After the flight: the Rauch-Tung-Striebel smoother over a recorded filter run.

The filter (``lightsout.tracking.filter``) is causal: frame k's estimate uses the fixes of frames
0..k only, which is what an aircraft has in flight. After landing, every frame can also use the
fixes that came later. The fixed-interval RTS smoother does that in one backward pass over what
the forward filter kept (``FixFusionFilter(record=True).steps``)::

    G_k   = P_k F_{k+1}^T P_pred_{k+1}^-1
    xs_k  = x_k + G_k (xs_{k+1} - x_pred_{k+1})
    Ps_k  = P_k + G_k (Ps_{k+1} - P_pred_{k+1}) G_k^T

starting from the last frame's filtered state. For a linear Gaussian model (position only, or
the drift-rate states) this is exactly the posterior given every fix of the flight: the batch
least-squares solution (``tests/tracking/test_smooth.py`` checks it against one). With the
heading and scale states the prediction is linearised at the forward estimate (the extended
smoother), as the forward filter is.

What the smoother takes from the forward run, unchanged: which fixes were used (the gate, the
confirmation and the status rules decided that in flight), the dead-reckoning inflation (part of
``P_pred``), and the segments. A re-acquisition (decision ``reacquired``) re-initialises the
filter because its track had locked onto a wrong position; the smoother then does not carry
what came after it back to the frames before (``FilterStep.reset``), nor across a second
``initialise``.

This is an offline product, for a post-flight trajectory (geotagging the night's frames, a map
update): it cannot steer the closed loop's searches, and its figures are not what the aircraft
knew in flight. The track stage reports both (``closed_loop`` and ``closed_loop_smoothed``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from .filter import FilterStep

#: Columns ``smoothed_columns`` adds to a track table.
SMOOTH_COLUMNS = ["smooth_x_m", "smooth_y_m", "smooth_cov_xx", "smooth_cov_xy", "smooth_cov_yy"]


def rts_smooth(steps: Sequence[FilterStep]) -> tuple[np.ndarray, np.ndarray]:
    """Smoothed states and covariances of a recorded filter run.

    Args:
        steps: ``FixFusionFilter.steps`` of a filter made with ``record=True``, one per frame.

    Returns:
        ``xs`` (n, n_state) and ``Ps`` (n, n_state, n_state), frame by frame.

    Raises:
        ValueError: no steps, or a covariance that is not finite.
    """
    n = len(steps)
    if n == 0:
        raise ValueError("rts_smooth: no filter steps (was the filter made with record=True?)")
    xs = np.stack([s.x for s in steps]).astype(float)
    Ps = np.stack([s.P for s in steps]).astype(float)
    if not (np.isfinite(xs).all() and np.isfinite(Ps).all()):
        raise ValueError("rts_smooth: the recorded filter states are not finite")
    for k in range(n - 2, -1, -1):
        nxt = steps[k + 1]
        if nxt.F is None or nxt.reset:
            continue  # a segment ends at k: its filtered state is its smoothed state
        # G = P_k F^T P_pred^-1, with P_pred symmetric: solve instead of inverting
        G = np.linalg.solve(nxt.P_pred, nxt.F @ steps[k].P).T
        xs[k] = steps[k].x + G @ (xs[k + 1] - nxt.x_pred)
        Pk = steps[k].P + G @ (Ps[k + 1] - nxt.P_pred) @ G.T
        Ps[k] = 0.5 * (Pk + Pk.T)
    return xs, Ps


def smoothed_columns(steps: Sequence[FilterStep]) -> dict[str, np.ndarray]:
    """``SMOOTH_COLUMNS`` of a recorded run: the smoothed position and its covariance per frame."""
    xs, Ps = rts_smooth(steps)
    return {
        "smooth_x_m": xs[:, 0],
        "smooth_y_m": xs[:, 1],
        "smooth_cov_xx": Ps[:, 0, 0],
        "smooth_cov_xy": Ps[:, 0, 1],
        "smooth_cov_yy": Ps[:, 1, 1],
    }


def smoothed_track(track: pd.DataFrame) -> pd.DataFrame:
    """The smoothed positions of a ``fuse`` or closed-loop table as a track (``frame_id, time_s,
    x_m, y_m, cov_xx, cov_xy, cov_yy``), for the error metrics and the plots."""
    missing = [c for c in SMOOTH_COLUMNS if c not in track.columns]
    if missing:
        raise ValueError(f"track table has no smoothed columns {missing}")
    out = track[["frame_id", "time_s"]].copy()
    for c in SMOOTH_COLUMNS:
        out[c.removeprefix("smooth_")] = track[c].to_numpy(float)
    return out.reset_index(drop=True)
