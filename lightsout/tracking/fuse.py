"""Batch fusion of a fixes table with an onboard prior table, and the filter's consistency check.

The input contract (independent of the localiser's internals):

* ``fixes``: one row per frame that the localiser processed, columns ``FIX_COLUMNS`` =
  ``frame_id, time_s, status, x_m, y_m, cov_xx, cov_xy, cov_yy`` (ENU metres, m^2; ``status`` one of
  ``ok, low_evidence, ambiguous, outside_map, bad_input``; position/covariance may be NaN when the
  status is not ``ok``). Frames of the prior without a row simply have no fix.
* ``prior``: the onboard table of a night flight (``read_flight(dir).frames``): ``frame_id, time_s,
  x_m, y_m`` at least (the drifting VIO-like position), in time order.

``fuse`` returns one row per prior frame (``FUSED_COLUMNS``); ``consistency`` turns the NIS of the
accepted fixes (and, when truth is given, the NEES of the track) into a verdict.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from statistics import NormalDist
from typing import Any

import numpy as np
import pandas as pd

from .filter import FIX_STATUSES, Fix, FixFusionFilter, chi2_2dof_quantile
from .smooth import SMOOTH_COLUMNS, smoothed_columns

logger = logging.getLogger(__name__)

FIX_COLUMNS = ["frame_id", "time_s", "status", "x_m", "y_m", "cov_xx", "cov_xy", "cov_yy"]
FUSED_COLUMNS = [
    "frame_id",
    "time_s",
    "x_m",
    "y_m",
    "cov_xx",
    "cov_xy",
    "cov_yy",
    "sigma_m",
    "pred_x_m",
    "pred_y_m",
    "search_radius_m",
    "fix_status",
    "decision",
    "track_status",
    "nis",
    "n_undone",  # fixes a ``reverted`` decision undid (kept_fixes reads it)
    "n_since_accept",
    "psi_deg",
    "scale_err",
    "drift_rate_x",
    "drift_rate_y",
    *SMOOTH_COLUMNS,  # the same run smoothed after the flight (lightsout.tracking.smooth)
]


class FixTableError(ValueError):
    """A fixes or prior table that breaks the contract; the message names the column or frame."""


def check_fixes(fixes: pd.DataFrame, where: str = "fixes") -> pd.DataFrame:
    """Validate a fixes table and return it with ``frame_id`` as str.

    Args:
        fixes: table with ``FIX_COLUMNS``.
        where: name used in error messages (e.g. the CSV path).

    Returns:
        A copy with ``frame_id`` as str.

    Raises:
        FixTableError: missing columns, duplicate frames, unknown statuses, or an ``ok`` fix with a
            non-finite position.
    """
    missing = [c for c in FIX_COLUMNS if c not in fixes.columns]
    if missing:
        raise FixTableError(f"{where}: missing columns {missing} (expected {FIX_COLUMNS})")
    out = fixes.copy()
    out["frame_id"] = out["frame_id"].astype(str)
    dup = out.frame_id[out.frame_id.duplicated()].unique().tolist()
    if dup:
        raise FixTableError(f"{where}: duplicate frame_id {dup[:5]}")
    bad = sorted(set(out.status.astype(str)) - set(FIX_STATUSES))
    if bad:
        raise FixTableError(f"{where}: unknown status {bad}; expected one of {FIX_STATUSES}")
    ok = out.status == "ok"
    nonfinite = ok & ~np.isfinite(out[["x_m", "y_m"]].to_numpy(float)).all(axis=1)
    if nonfinite.any():
        raise FixTableError(
            f"{where}: status 'ok' with non-finite x_m/y_m at frames "
            f"{out.frame_id[nonfinite].tolist()[:5]}"
        )
    return out


def check_prior(prior: pd.DataFrame, where: str = "prior") -> pd.DataFrame:
    """Validate the onboard prior table (``frame_id, time_s, x_m, y_m``, finite, time-ordered)."""
    missing = [c for c in ("frame_id", "time_s", "x_m", "y_m") if c not in prior.columns]
    if missing:
        raise FixTableError(f"{where}: missing columns {missing}")
    out = prior.copy()
    out["frame_id"] = out["frame_id"].astype(str)
    if out.empty:
        raise FixTableError(f"{where}: no frames")
    vals = out[["time_s", "x_m", "y_m"]].to_numpy(float)
    bad = ~np.isfinite(vals).all(axis=1)
    if bad.any():
        raise FixTableError(
            f"{where}: non-finite time_s/x_m/y_m at frames {out.frame_id[bad].tolist()[:5]}"
        )
    back = np.flatnonzero(np.diff(vals[:, 0]) < 0)
    if back.size:
        raise FixTableError(
            f"{where}: time_s goes backwards at frame {out.frame_id.iloc[back[0] + 1]}"
        )
    if out.frame_id.duplicated().any():
        raise FixTableError(
            f"{where}: duplicate frame_id {out.frame_id[out.frame_id.duplicated()].tolist()[:5]}"
        )
    return out


def fuse(
    fixes: pd.DataFrame, prior: pd.DataFrame, conf: Mapping[str, Any] | None = None
) -> pd.DataFrame:
    """Run the filter over a whole flight.

    The filter starts at the first prior position with ``init_sigma_m``; each later frame is
    predicted with the prior increment from the previous frame, then corrected with that frame's
    fix.

    Args:
        fixes: fixes table (``FIX_COLUMNS``); frames missing from it have no fix.
        prior: onboard table (``frame_id, time_s, x_m, y_m``), time-ordered.
        conf: overrides of ``lightsout.tracking.filter.default_conf``.

    Returns:
        One row per prior frame with ``FUSED_COLUMNS``: the posterior position and covariance, the
        prediction (= search centre) and recommended search radius, what was done with the fix and
        the track status, and the track smoothed after the flight (``smooth_*``, the RTS pass
        over this run). ``attrs["counts"]`` holds the decision counts.

    Raises:
        FixTableError: bad tables, or fixes for frames that the prior does not have.
    """
    fixes = check_fixes(fixes)
    prior = check_prior(prior)
    unknown = sorted(set(fixes.frame_id) - set(prior.frame_id))
    if unknown:
        raise FixTableError(f"fixes: {len(unknown)} frame_id not in the prior, e.g. {unknown[:5]}")
    filt = FixFusionFilter(conf, record=True)
    by_frame = {r["frame_id"]: r for r in fixes.to_dict("records")}
    pxy = prior[["x_m", "y_m"]].to_numpy(float)
    t = prior.time_s.to_numpy(float)
    rows = []
    filt.initialise(pxy[0])
    for k, fid in enumerate(prior.frame_id):
        if k == 0:
            centre, radius = filt.position, filt.search_radius()
        else:
            centre, radius = filt.predict(pxy[k] - pxy[k - 1], t[k] - t[k - 1])
        row = by_frame.get(fid)
        out = filt.update(None if row is None else Fix.from_row(row))
        P = filt.position_cov
        x = filt.position
        rows.append(
            {
                "frame_id": fid,
                "time_s": t[k],
                "x_m": x[0],
                "y_m": x[1],
                "cov_xx": P[0, 0],
                "cov_xy": P[0, 1],
                "cov_yy": P[1, 1],
                "sigma_m": filt.sigma_max,
                "pred_x_m": centre[0],
                "pred_y_m": centre[1],
                "search_radius_m": radius,
                "fix_status": "" if row is None else str(row["status"]),
                "decision": out.decision,
                "track_status": out.status,
                "nis": out.nis,
                "n_undone": out.n_undone,
                "n_since_accept": filt.n_since_accept,
                **filt.bias_state(),
            }
        )
    df = pd.DataFrame(rows).assign(**smoothed_columns(filt.steps))[FUSED_COLUMNS]
    df.attrs["counts"] = dict(filt.counts)
    df.attrs["conf"] = filt.conf
    logger.info(
        "fused %d frames: %s; %d frames in dead reckoning",
        len(df),
        ", ".join(f"{k}={v}" for k, v in filt.counts.items() if v),
        int((df.track_status == "dead_reckoning").sum()),
    )
    return df


def _truncated_chi2_2dof_moments(gate: float) -> tuple[float, float]:
    """Mean and variance of a chi-square(2) variable conditioned on being below ``gate``."""
    theta = 2.0  # chi2(2) is exponential with mean 2
    e = math.exp(-gate / theta)
    m1 = theta - gate * e / (1.0 - e)
    m2 = (2 * theta**2 - e * (gate**2 + 2 * theta * gate + 2 * theta**2)) / (1.0 - e)
    return m1, m2 - m1**2


def consistency(
    fused: pd.DataFrame,
    truth: pd.DataFrame | None = None,
    gate_prob: float | None = None,
    prob: float = 0.99,
    min_fixes: int = 10,
    max_gated_fraction: float = 0.5,
) -> dict[str, Any]:
    """Is the filter's uncertainty honest? Normalised innovation (and estimation) error statistics.

    For a consistent filter the NIS of the accepted fixes is chi-square(2) truncated at the gate,
    and independent from fix to fix, so their mean lies within a two-sided ``prob`` interval of
    that truncated distribution's mean (normal approximation, fine for ``min_fixes`` or more). A
    mean above the interval means the claimed covariances (fix or process) are too small
    ("overconfident"); below, too large ("underconfident"). When more than ``max_gated_fraction``
    of the ``ok`` fixes were gated the verdict is "overconfident" whatever the accepted ones say:
    the gate has hidden the evidence (a localiser claiming 0.1 m with 3 m errors looks like this).

    Args:
        fused: output of ``fuse`` (``attrs["conf"]`` supplies ``gate_prob`` if not given).
        truth: optional table with ``frame_id, x_m, y_m``; adds the NEES of the fused track.
        gate_prob: the gate used by the filter.
        prob: two-sided probability of the acceptance interval.
        min_fixes: fewer accepted fixes than this gives the verdict "insufficient".
        max_gated_fraction: above this fraction of gated ``ok`` fixes: "overconfident".

    Returns:
        dict with ``n_ok``, ``n_accepted``, ``gated_fraction``, ``nis_mean``, ``nis_bounds``,
        ``nis_median_all_ok`` (incl. gated), ``verdict``, ``reason``, and with truth
        ``nees_mean`` and ``nees_frac_above_99`` (fraction of frames whose NEES exceeds the
        chi-square(2) 99 % quantile; about 0.01 for a consistent filter, frames are correlated).
    """
    if gate_prob is None:
        gate_prob = fused.attrs.get("conf", {}).get("gate_prob", 0.999)
    gate = chi2_2dof_quantile(gate_prob)
    ok = fused.fix_status == "ok"
    acc = fused.decision.isin(["accepted"])
    nis_acc = fused.nis[acc].to_numpy(float)
    n_ok = int(ok.sum())
    res: dict[str, Any] = {
        "n_ok": n_ok,
        "n_accepted": int(acc.sum()),
        "gated_fraction": float((fused.decision[ok] == "gated").mean()) if n_ok else float("nan"),
        "nis_median_all_ok": float(np.nanmedian(fused.nis[ok])) if n_ok else float("nan"),
        "nis_median_expected": 2.0 * math.log(2.0),
    }
    m, v = _truncated_chi2_2dof_moments(gate)
    mean = float(nis_acc.mean()) if nis_acc.size else float("nan")
    lo = hi = float("nan")
    if nis_acc.size:
        half = NormalDist().inv_cdf(0.5 + prob / 2) * math.sqrt(v / nis_acc.size)
        lo, hi = m - half, m + half
    if n_ok < min_fixes:
        verdict, reason = "insufficient", f"{n_ok} ok fixes < {min_fixes}"
    elif res["gated_fraction"] > max_gated_fraction:
        verdict = "overconfident"
        pct, lim = 100 * res["gated_fraction"], 100 * max_gated_fraction
        reason = f"{pct:.0f}% of ok fixes gated > {lim:.0f}%"
    elif nis_acc.size < min_fixes:
        verdict, reason = "insufficient", f"{nis_acc.size} accepted fixes < {min_fixes}"
    elif mean > hi:
        verdict, reason = "overconfident", f"mean NIS {mean:.2f} > {hi:.2f}"
    elif mean < lo:
        verdict, reason = "underconfident", f"mean NIS {mean:.2f} < {lo:.2f}"
    else:
        verdict, reason = "consistent", f"mean NIS {mean:.2f} in [{lo:.2f}, {hi:.2f}]"
    res.update(nis_mean=mean, nis_bounds=(lo, hi), verdict=verdict, reason=reason)
    if truth is not None:
        j = fused.merge(
            truth[["frame_id", "x_m", "y_m"]].astype({"frame_id": str}),
            on="frame_id",
            suffixes=("", "_true"),
        )
        e = j[["x_m", "y_m"]].to_numpy(float) - j[["x_m_true", "y_m_true"]].to_numpy(float)
        P = np.stack(
            [j[["cov_xx", "cov_xy"]].to_numpy(float), j[["cov_xy", "cov_yy"]].to_numpy(float)],
            axis=1,
        )
        nees = np.einsum("ni,ni->n", e, np.linalg.solve(P, e[..., None])[..., 0])
        res.update(
            nees_mean=float(nees.mean()),
            nees_frac_above_99=float((nees > chi2_2dof_quantile(0.99)).mean()),
        )
    if res["verdict"] != "consistent":
        logger.warning("filter consistency: %s (%s)", verdict, reason)
    return res
