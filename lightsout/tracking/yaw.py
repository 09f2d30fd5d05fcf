"""Joint yaw and translation search: a heading error of a few degrees should not become metres.

The localiser (``lightsout.localization.search.Localizer``) searches translation only, with the
attitude taken from the onboard gimbal. ``yaw_search`` adds one degree of freedom around it: for
each candidate yaw offset ``dyaw`` it rotates the attitude about the ENU up axis,

    R' = Rz(dyaw) @ R_enu_from_cam          (Rz: right-handed about +z = up, i.e. counter-clockwise
                                              seen from above; a DJI yaw of +1 deg is Rz(-1 deg))

(and the gimbal-to-camera lever arm ``centre_offset_xy`` with it), runs the whole translation search
for that attitude and keeps the candidate with the lowest alignment loss (``FrameResult.loss``).

The yaw candidates are searched coarse to fine (``levels``: a list of ``[half_range_deg, step_deg]``;
level 0 covers ``[-half_range, half_range]`` around 0, each later level covers its own half range
around the previous level's best, at its own step, skipping yaws already evaluated). The default
``[[4, 2], [1, 1], [0.5, 0.5]]`` evaluates 5 + 2 + 2 = 9 attitudes and reaches 0.5 deg resolution
within +-5 deg: about 9x the cost of a translation-only fix (measured by ``lightsout bench yaw``).
Finally a parabola through the best yaw and its two evaluated neighbours at the last step gives a
sub-step yaw estimate (``yaw_deg``; the position is the one of the best evaluated yaw).

Only candidates whose result has a finite loss and position compete; when none has, the result of
the zero offset is returned (its status says why), so bad input keeps its per-frame status (a
``bad_input`` frame is searched once: nothing that makes it bad depends on the yaw).

Configuration (``default_conf``): ``enabled`` (used by the callers), ``levels``, ``subdeg_fit``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd

from ..config import merge_conf
from ..localization.search import FrameInput, FrameResult, Localizer

logger = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "enabled": False,
    "levels": [[4.0, 2.0], [1.0, 1.0], [0.5, 0.5]],
    "subdeg_fit": True,
}


def rot_z(angle_deg: float) -> np.ndarray:
    """(3, 3) rotation by ``angle_deg`` about the ENU up axis (counter-clockwise seen from above)."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotate_frame_yaw(frame: FrameInput, dyaw_deg: float) -> FrameInput:
    """A copy of ``frame`` whose attitude (and lever arm) is rotated by ``Rz(dyaw_deg)``.

    Args:
        frame: the frame (its ``R_enu_from_cam`` may be None: the copy keeps None, the localiser
            then reports ``bad_input``).
        dyaw_deg: rotation about ENU up, degrees.

    Returns:
        A new ``FrameInput`` sharing the class map arrays.
    """
    if frame.R_enu_from_cam is None:
        return replace(frame)
    Rz = rot_z(dyaw_deg)
    R = Rz @ np.asarray(frame.R_enu_from_cam, float)
    off = Rz[:2, :2] @ np.asarray(frame.centre_offset_xy, float)
    return replace(frame, R_enu_from_cam=R, centre_offset_xy=off)


@dataclass
class YawResult:
    """Outcome of ``yaw_search``.

    Attributes:
        result: the ``FrameResult`` of the best yaw offset (position, covariance, status, loss).
        yaw_deg: estimated yaw offset (sub-step with ``subdeg_fit``), degrees; 0 if nothing competed.
        best_offset_deg: the evaluated offset whose result is returned.
        offsets_deg: every evaluated offset, in evaluation order; ``losses`` their losses (inf when
            the result had no finite loss or position).
        time_ms: wall time of all the searches.
    """

    result: FrameResult
    yaw_deg: float
    best_offset_deg: float
    offsets_deg: list[float] = field(default_factory=list)
    losses: list[float] = field(default_factory=list)
    time_ms: float = 0.0


def _check_levels(levels: list) -> list[tuple[float, float]]:
    out = []
    for lv in levels:
        if len(lv) != 2:
            raise ValueError(f"yaw levels must be [half_range_deg, step_deg] pairs, got {lv}")
        hr, st = float(lv[0]), float(lv[1])
        if not (st > 0 and hr >= 0 and math.isfinite(hr)):
            raise ValueError(f"yaw level needs step > 0 and half range >= 0, got {lv}")
        out.append((hr, st))
    if not out:
        raise ValueError("yaw search needs at least one level")
    return out


def yaw_search(
    localizer: Localizer, frame: FrameInput, conf: Mapping[str, Any] | None = None
) -> YawResult:
    """Search yaw offsets jointly with translation (see the module docstring).

    Args:
        localizer: the frame's localiser (map, confusion, search config).
        frame: the frame as the onboard system believes it (attitude possibly wrong in yaw).
        conf: overrides of ``default_conf`` (``enabled`` is ignored here: this always searches).

    Returns:
        A ``YawResult``.
    """
    c = merge_conf(default_conf, conf, "tracking.yaw")
    levels = _check_levels(c["levels"])
    seen: dict[float, FrameResult] = {}
    order: list[float] = []

    def loss_of(r: FrameResult) -> float:
        ok = math.isfinite(r.loss) and bool(np.all(np.isfinite(r.xy)))
        return float(r.loss) if ok else math.inf

    def evaluate(d: float) -> None:
        key = round(d, 6)
        if key in seen:
            return
        seen[key] = localizer.localize(rotate_frame_yaw(frame, key))
        order.append(key)

    evaluate(0.0)
    if seen[0.0].status == "bad_input":  # nothing about the input depends on the yaw
        r0 = seen[0.0]
        return YawResult(r0, 0.0, 0.0, [0.0], [math.inf], r0.time_ms)
    best = 0.0
    for hr, st in levels:
        k = int(round(hr / st))
        for d in best + st * np.arange(-k, k + 1):
            evaluate(float(d))
        best = min(seen, key=lambda d: (loss_of(seen[d]), abs(d)))
    losses = [loss_of(seen[d]) for d in order]
    if not math.isfinite(loss_of(seen[best])):
        evaluate(0.0)
        r0 = seen[0.0]
        t = sum(seen[d].time_ms for d in order)
        return YawResult(r0, 0.0, 0.0, list(order), losses, t)
    yaw = best
    st = levels[-1][1]
    lo, hi = round(best - st, 6), round(best + st, 6)
    if c["subdeg_fit"] and lo in seen and hi in seen:
        fl, f0, fh = loss_of(seen[lo]), loss_of(seen[best]), loss_of(seen[hi])
        den = fl - 2 * f0 + fh
        if math.isfinite(den) and den > 0:
            yaw = best + float(np.clip(0.5 * st * (fl - fh) / den, -st / 2, st / 2))
    t = sum(seen[d].time_ms for d in order)
    logger.debug("frame %s: yaw %.2f deg after %d attitudes", frame.frame_id, yaw, len(order))
    return YawResult(seen[best], yaw, best, list(order), losses, t)


YAW_STUDY_COLUMNS = [
    "yaw_error_deg", "search", "n_frames", "n_ok", "rmse_2d_m", "median_2d_m", "pct_gt_5m",
    "yaw_residual_median_deg", "time_ms_median",
]  # fmt: skip


def yaw_injection_study(
    localizer: Localizer,
    frames: list[FrameInput],
    truth_xy: np.ndarray,
    levels_deg: list[float],
    conf: Mapping[str, Any] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """What the yaw search buys: position error with and without it under injected yaw errors.

    Each frame's attitude is rotated by ``Rz(+-level)`` (the sign alternates frame to frame, so the
    errors do not all push the same way) and localised about its own ``prior_xy`` with its own radius
    (open loop, so the filter does not mix in), once translation-only and once with ``yaw_search``.

    Args:
        localizer: the localiser.
        frames: the frames with their onboard attitude (which may already carry its own error).
        truth_xy: (N, 2) true positions of the frames' reference (same frame as the fixes).
        levels_deg: injected yaw error magnitudes, degrees (>= 0).
        conf: ``tracking.yaw`` conf of the search.

    Returns:
        (summary with ``YAW_STUDY_COLUMNS``: one row per level and search kind, errors over every
        frame with a finite position whatever its status; per-frame table with ``frame_id,
        yaw_error_deg, search, status, err_m, yaw_deg, time_ms``).
    """
    truth_xy = np.asarray(truth_xy, float)
    if truth_xy.shape != (len(frames), 2):
        raise ValueError(f"truth_xy must be ({len(frames)}, 2), got {truth_xy.shape}")
    if any(not (math.isfinite(lv) and lv >= 0) for lv in levels_deg):
        raise ValueError(f"yaw error levels must be finite and >= 0, got {levels_deg}")
    rows = []
    for lv in levels_deg:
        for k, fr in enumerate(frames):
            inj = float(lv) * (1 if k % 2 == 0 else -1)
            f = rotate_frame_yaw(fr, inj)
            r = localizer.localize(f)
            y = yaw_search(localizer, f, conf)
            for name, res, yaw, ms in (
                ("translation", r, float("nan"), r.time_ms),
                ("yaw", y.result, y.yaw_deg, y.time_ms),
            ):
                rows.append({
                    "frame_id": fr.frame_id, "yaw_error_deg": float(lv), "search": name,
                    "status": res.status, "err_m": float(np.linalg.norm(res.xy - truth_xy[k])),
                    "yaw_deg": yaw, "yaw_residual_deg": abs(yaw + inj), "time_ms": ms,
                })  # fmt: skip
    per = pd.DataFrame(rows)
    out = []
    for (lv, name), g in per.groupby(["yaw_error_deg", "search"], sort=True):
        e = g.err_m.to_numpy(float)
        e = e[np.isfinite(e)]
        out.append({
            "yaw_error_deg": lv, "search": name, "n_frames": len(g),
            "n_ok": int((g.status == "ok").sum()),
            "rmse_2d_m": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
            "median_2d_m": float(np.median(e)) if e.size else float("nan"),
            "pct_gt_5m": float(100 * np.mean(e > 5.0)) if e.size else float("nan"),
            "yaw_residual_median_deg": float(np.nanmedian(g.yaw_residual_deg))
            if g.yaw_residual_deg.notna().any() else float("nan"),
            "time_ms_median": float(g.time_ms.median()),
        })  # fmt: skip
    return pd.DataFrame(out, columns=YAW_STUDY_COLUMNS), per
