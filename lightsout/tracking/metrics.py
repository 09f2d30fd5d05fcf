"""Trajectory error metrics for drift-only, fixes-only (the paper) and fused tracks.

All errors are horizontal (x, y in the site's ENU frame) against a truth table with
``frame_id, x_m, y_m``. The figures, per track:

* ``rmse_2d_m``: sqrt(mean(|e|^2)) over the frames the track has a position for;
* ``median_2d_m``, ``p75_2d_m``, ``max_2d_m``, ``pct_lt_2m``, ``pct_gt_5m`` (the paper's table);
* ``longest_excursion_frames``: the longest run of consecutive evaluated frames above the threshold;
* ``longest_excursion_m``: the length of truth track flown during the longest such excursion,
  measured from its first frame to the first frame back below the threshold (to the last frame if it
  never comes back), i.e. how far the aircraft flew on a position more than 5 m wrong;
* ``coverage``: fraction of the flight's frames with a position.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

METRIC_COLUMNS = [
    "track", "n_frames", "coverage", "rmse_2d_m", "median_2d_m", "p75_2d_m", "max_2d_m",
    "pct_lt_2m", "pct_gt_5m", "longest_excursion_frames", "longest_excursion_m",
]  # fmt: skip


def position_errors(track: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """Per-frame horizontal errors of ``track`` against ``truth``, in the truth's frame order.

    Args:
        track: ``frame_id, x_m, y_m`` (rows with NaN positions count as missing).
        truth: ``frame_id, x_m, y_m`` for every frame of the flight, time-ordered.

    Returns:
        DataFrame with ``frame_id``, ``err_m`` (NaN where the track has no position) and
        ``along_m`` (cumulative truth track length at that frame), one row per truth frame.
    """
    tr = truth[["frame_id", "x_m", "y_m"]].astype({"frame_id": str}).reset_index(drop=True)
    tk = track[["frame_id", "x_m", "y_m"]].astype({"frame_id": str})
    if tk.frame_id.duplicated().any():
        raise ValueError(
            f"track has duplicate frame_id {tk.frame_id[tk.frame_id.duplicated()].tolist()[:5]}"
        )
    extra = sorted(set(tk.frame_id) - set(tr.frame_id))
    if extra:
        raise ValueError(f"track has {len(extra)} frames not in the truth, e.g. {extra[:5]}")
    j = tr.merge(tk, on="frame_id", how="left", suffixes=("_true", ""))
    e = j[["x_m", "y_m"]].to_numpy(float) - j[["x_m_true", "y_m_true"]].to_numpy(float)
    txy = tr[["x_m", "y_m"]].to_numpy(float)
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(txy, axis=0), axis=1))])
    return pd.DataFrame(
        {"frame_id": tr.frame_id, "err_m": np.linalg.norm(e, axis=1), "along_m": along}
    )


def longest_excursion(
    err_m: np.ndarray, along_m: np.ndarray, threshold_m: float = 5.0
) -> tuple[int, float]:
    """The longest run of consecutive frames with error above ``threshold_m``.

    Args:
        err_m: (N,) errors of the evaluated frames in time order (no NaN).
        along_m: (N,) cumulative truth track length at those frames.
        threshold_m: the excursion threshold.

    Returns:
        (frames in the longest run, truth track metres from its first frame to the next frame below
        threshold, or to the last frame). (0, 0.0) when no frame is above.
    """
    err_m = np.asarray(err_m, float)
    along_m = np.asarray(along_m, float)
    if err_m.shape != along_m.shape or err_m.ndim != 1:
        raise ValueError(
            f"err_m and along_m must be (N,) of equal length, got {err_m.shape}, {along_m.shape}"
        )
    best_n, best_m = 0, 0.0
    k, n = 0, len(err_m)
    while k < n:
        if err_m[k] > threshold_m:
            j = k
            while j < n and err_m[j] > threshold_m:
                j += 1
            end = along_m[j] if j < n else along_m[n - 1]
            if j - k > best_n or (j - k == best_n and end - along_m[k] > best_m):
                best_n, best_m = j - k, float(end - along_m[k])
            k = j
        else:
            k += 1
    return best_n, best_m


def error_summary(errors: pd.DataFrame, n_flight_frames: int, threshold_m: float = 5.0) -> dict:
    """Summary figures (see the module docstring) of one ``position_errors`` table."""
    ev = errors[np.isfinite(errors.err_m)]
    e = ev.err_m.to_numpy(float)
    if e.size == 0:
        return {"n_frames": 0, "coverage": 0.0, **dict.fromkeys(METRIC_COLUMNS[3:], float("nan"))}
    n_exc, m_exc = longest_excursion(e, ev.along_m.to_numpy(float), threshold_m)
    return {
        "n_frames": int(e.size),
        "coverage": e.size / max(n_flight_frames, 1),
        "rmse_2d_m": float(np.sqrt(np.mean(e**2))),
        "median_2d_m": float(np.median(e)),
        "p75_2d_m": float(np.percentile(e, 75)),
        "max_2d_m": float(e.max()),
        "pct_lt_2m": float(100 * np.mean(e < 2.0)),
        "pct_gt_5m": float(100 * np.mean(e > threshold_m)),
        "longest_excursion_frames": n_exc,
        "longest_excursion_m": m_exc,
    }


def compare_tracks(
    prior: pd.DataFrame,
    fixes: pd.DataFrame,
    fused: pd.DataFrame,
    truth: pd.DataFrame,
    threshold_m: float = 5.0,
) -> pd.DataFrame:
    """Drift-only, fixes-only and fused side by side.

    Args:
        prior: onboard table (drift-only track), ``frame_id, x_m, y_m``.
        fixes: fixes table; fixes-only uses every fix with a finite position whatever its status
            (what the paper's single-frame pipeline outputs); its coverage says how many frames
            had one.
        fused: output of ``fuse``.
        truth: truth table of the flight, time-ordered.
        threshold_m: the error threshold of ``pct_gt_5m`` and of the excursions.

    Returns:
        DataFrame with ``METRIC_COLUMNS``, rows ``drift_only``, ``fixes_only``, ``fused``.
    """
    fx = fixes[np.isfinite(fixes[["x_m", "y_m"]].to_numpy(float)).all(axis=1)]
    return track_rows({"drift_only": prior, "fixes_only": fx, "fused": fused}, truth, threshold_m)


def track_rows(
    tracks: dict[str, pd.DataFrame], truth: pd.DataFrame, threshold_m: float = 5.0
) -> pd.DataFrame:
    """One ``METRIC_COLUMNS`` row per named track (``frame_id, x_m, y_m``; NaN = no position),
    scored against ``truth`` over all of the flight's frames."""
    n = len(truth)
    rows = [
        {"track": name, **error_summary(position_errors(track, truth), n, threshold_m)}
        for name, track in tracks.items()
    ]
    return pd.DataFrame(rows, columns=METRIC_COLUMNS)
