"""Seeded synthetic tracks, drifting priors and fixes with planted outliers (tests and benchmarks).

``simulate_fixes`` is also how the fusion stage is exercised on a twin flight before a localiser
exists: fixes are drawn about the truth with a stated noise, a bias (to mimic a translation-only
search absorbing an attitude error) and planted outliers. Numbers from it are marked "simulated".
"""

from __future__ import annotations

import numpy as np
import pandas as pd


def constant_velocity_track(
    n_frames: int = 200, speed_mps: float = 8.0, dt_s: float = 1.0, heading_deg: float = 30.0
) -> pd.DataFrame:
    """A straight constant-velocity truth track starting at the origin.

    Returns:
        DataFrame ``frame_id, time_s, x_m, y_m`` with ``n_frames`` rows.
    """
    t = np.arange(n_frames) * dt_s
    h = np.radians(heading_deg)
    # ENU: heading measured from north, clockwise
    x, y = speed_mps * t * np.sin(h), speed_mps * t * np.cos(h)
    return pd.DataFrame(
        {"frame_id": [f"{k:05d}" for k in range(n_frames)], "time_s": t, "x_m": x, "y_m": y}
    )


def drifting_prior(
    truth: pd.DataFrame,
    rng: np.random.Generator,
    heading_bias_deg: float = 2.0,
    scale_err: float = 0.01,
    rw_per_m: float = 0.01,
) -> pd.DataFrame:
    """A VIO-like prior: truth increments rotated by a heading bias, scaled, plus a random walk.

    Args:
        truth: ``frame_id, time_s, x_m, y_m``.
        rng: seeded generator.
        heading_bias_deg: constant heading error of the odometry frame.
        scale_err: odometry scale error (0.01 = 1 % long).
        rw_per_m: per-axis 1-sigma random-walk drift per metre flown.

    Returns:
        A copy of ``truth`` with drifting ``x_m, y_m``, starting at the true first position.
    """
    xy = truth[["x_m", "y_m"]].to_numpy(float)
    d = np.diff(xy, axis=0)
    a = np.radians(heading_bias_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    step = np.linalg.norm(d, axis=1, keepdims=True)
    d_vio = (1 + scale_err) * d @ R.T + rng.normal(size=d.shape) * rw_per_m * step
    out = truth.copy()
    out[["x_m", "y_m"]] = np.vstack([xy[:1], xy[:1] + np.cumsum(d_vio, axis=0)])
    return out


def simulate_fixes(
    truth: pd.DataFrame,
    rng: np.random.Generator,
    sigma_m: float = 1.5,
    claimed_sigma_m: float | None = None,
    bias_xy_m: tuple[float, float] = (0.0, 0.0),
    outlier_rate: float = 0.1,
    outlier_range_m: tuple[float, float] = (10.0, 30.0),
    outlier_run: int = 1,
    drop_rate: float = 0.0,
) -> pd.DataFrame:
    """Fixes about the truth with Gaussian noise, an optional bias, and planted outliers.

    Outliers are displaced by a uniformly random distance in ``outlier_range_m`` in a random
    direction, in runs of ``outlier_run`` consecutive frames with the same displacement (as in the
    paper's compact failure regions), and carry status ``ok`` (a localiser that does not know it is
    wrong). Dropped frames get status ``low_evidence`` and NaN positions.

    Args:
        truth: ``frame_id, time_s, x_m, y_m``.
        rng: seeded generator.
        sigma_m: true per-axis noise of inliers.
        claimed_sigma_m: the per-axis sigma written in the covariance columns (default ``sigma_m``).
        bias_xy_m: constant error added to every fix.
        outlier_rate: fraction of frames that start an outlier run.
        outlier_range_m: outlier displacement range.
        outlier_run: frames per outlier run.
        drop_rate: fraction of frames reported ``low_evidence`` with no position.

    Returns:
        Fixes table (``FIX_COLUMNS``) plus a boolean ``is_outlier`` column for evaluation.
    """
    n = len(truth)
    xy = (
        truth[["x_m", "y_m"]].to_numpy(float)
        + rng.normal(size=(n, 2)) * sigma_m
        + np.asarray(bias_xy_m)
    )
    is_out = np.zeros(n, bool)
    k = 0
    while k < n:
        if rng.random() < outlier_rate:
            r = rng.uniform(*outlier_range_m)
            a = rng.uniform(0, 2 * np.pi)
            sl = slice(k, min(k + outlier_run, n))
            xy[sl] += r * np.array([np.cos(a), np.sin(a)])
            is_out[sl] = True
            k += outlier_run
        else:
            k += 1
    claimed = sigma_m if claimed_sigma_m is None else claimed_sigma_m
    fixes, drop = fixes_table(truth, xy, claimed, rng, drop_rate)
    fixes["is_outlier"] = is_out & ~drop
    return fixes


def fixes_table(
    truth: pd.DataFrame,
    xy: np.ndarray,
    claimed_sigma_m: float,
    rng: np.random.Generator,
    drop_rate: float,
) -> tuple[pd.DataFrame, np.ndarray]:
    """Simulated fix positions as a fixes table, with a share of frames dropped.

    Args:
        truth: ``frame_id, time_s`` of each frame.
        xy: (n, 2) fix positions (changed in place: dropped rows become NaN).
        claimed_sigma_m: the per-axis sigma written in the covariance columns.
        rng: seeded generator (one draw per frame decides the drops).
        drop_rate: fraction of frames reported ``low_evidence`` with no position.

    Returns:
        The table (``FIX_COLUMNS``, every other status ``ok``) and the dropped frames' mask.
    """
    n = len(truth)
    status = np.full(n, "ok", dtype=object)
    drop = rng.random(n) < drop_rate
    status[drop] = "low_evidence"
    xy[drop] = np.nan
    s2 = claimed_sigma_m**2
    table = pd.DataFrame(
        {
            "frame_id": truth.frame_id.astype(str).to_numpy(),
            "time_s": truth.time_s.to_numpy(float),
            "status": status,
            "x_m": xy[:, 0],
            "y_m": xy[:, 1],
            "cov_xx": s2,
            "cov_xy": 0.0,
            "cov_yy": s2,
        }
    )
    return table, drop
