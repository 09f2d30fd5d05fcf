"""Closed loop: the semantic search of every frame is centred and sized by the filter's prediction.

Open loop (the paper, and the ``localize`` stage) searches a fixed square of half-width r = 30 m
around the onboard prior; once the prior has drifted further than r from the truth, every fix is
lost. In the closed loop each frame is handled as

    centre, radius = filter.predict(prior_k - prior_{k-1}, dt)       # FixFusionFilter
    result = Localizer.localize(frame with prior_xy=centre, search_radius_m=radius)
             (or tracking.yaw.yaw_search(...) with the yaw degree of freedom)
    filter.update(Fix(result))                                       # gated, counted

so the search follows the filter, not the drifting prior. The radius is the filter's
``search_radius()`` (``lightsout.tracking.filter``)::

    radius = clip(radius_k * sigma_max * (1 + radius_growth_per_reject * n_since_accept),
                  radius_min_m, radius_max_m)

with ``sigma_max`` the 1-sigma of the predicted position covariance along its worst axis and
``n_since_accept`` the frames since the last accepted fix: defaults k = 3, growth 0.25 per
frame, limits [10, 80] m. While fixes are rejected the covariance grows with distance flown (and
by ``dead_reckoning_inflation`` per frame in dead reckoning), the status goes ``coasting`` then
``dead_reckoning`` (after ``dead_reckoning_after`` frames) and the radius widens, never beyond
``radius_max_m``. The first frame is searched around the first prior position with the filter's
initial radius (``radius_k * init_sigma_m``, clipped).

``run_closed_loop`` returns one row per frame: the filter's ``FUSED_COLUMNS`` (among them the
track smoothed after the flight, ``smooth_*``: ``lightsout.tracking.smooth``) plus the fix the
search produced (``fix_x_m, fix_y_m, fix_cov_*``, ``fix_reason``, ``loss``, ``yaw_deg`` of the
yaw search or 0, ``localize_ms``, and ``prior_moved_m``: how far the prediction, weighed as a
prior by a localiser with ``prior_loss_per_nat`` > 0, moved the search's first-level choice).
``fixes_table`` turns it back into a fixes table (``FIX_COLUMNS``) for ``compare_tracks``.

With ``belief.enabled`` (off in the library's defaults, on in every profile since session 31) a
grid belief over the position (``lightsout.tracking.belief.GridBelief``, a point-mass filter)
runs beside the Kalman filter. It moves with the filter's predicted step, blurred by the
odometry's noise (the filter's ``drift_per_m`` times the step's length), and multiplies in each
frame's whole-region loss surface as a likelihood. Per frame it

* with ``cover_mode``, widens the search square, where needed, to cover its mode;
* with ``choose``, weighs in the search's basin choice as the prior (its nats, in loss units);
* hands the filter an ``ok`` fix with less than ``veto_below`` of its mass within ``support_m``
  as ``ambiguous`` (skipped);
* where an ``ok`` fix holds ``take_above`` of the mass and the filter's prediction less than
  ``veto_below`` while the filter is anchored, tells the filter to re-initialise on it should
  its gate reject it (``FixFusionFilter.update(..., force=True)``). An unanchored filter (at the
  start, or in dead reckoning) keeps its own rule for far fixes, confirmation by a second one.

It never turns a fix the localiser called ``ambiguous`` into one the filter may take: on west
(50 m AGL, the observability limit) the surfaces agree on wrong places, and a first version that
did (e80f63b) re-anchored the track 50 m off on the second frame (docs/tracking.md, "Session 31").

The columns ``belief_fix_mass`` and ``belief_pred_mass`` hold those two masses (NaN when off).

Configuration (``default_conf``): ``filter`` (overrides of the filter's defaults), ``localize``
(overrides of ``lightsout.localization.search.default_conf``), ``yaw`` (``tracking.yaw`` conf;
``enabled: false`` = translation only), ``max_frames`` (0 = all).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import pandas as pd

from ..config import merge_conf
from ..localization.search import FrameInput, FrameResult, Localizer
from .belief import GridBelief
from .belief import default_conf as belief_default_conf
from .filter import Fix, FixFusionFilter
from .filter import default_conf as filter_default_conf
from .fuse import FIX_COLUMNS, FUSED_COLUMNS, check_prior
from .smooth import smoothed_columns
from .yaw import default_conf as yaw_default_conf
from .yaw import yaw_search

logger = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "enabled": True,
    "filter": dict(filter_default_conf),
    "localize": {},
    "yaw": dict(yaw_default_conf),
    "belief": dict(belief_default_conf),
    "max_frames": 0,
}

CLOSED_LOOP_COLUMNS = [
    *FUSED_COLUMNS,
    "fix_x_m", "fix_y_m", "fix_cov_xx", "fix_cov_xy", "fix_cov_yy", "fix_reason", "loss",
    "yaw_deg", "localize_ms", "prior_moved_m", "belief_fix_mass", "belief_pred_mass",
]  # fmt: skip


def _localize(
    localizer: Localizer, frame: FrameInput, yaw_conf: Mapping[str, Any]
) -> tuple[FrameResult, float, float]:
    if yaw_conf["enabled"]:
        y = yaw_search(localizer, frame, yaw_conf)
        return y.result, y.yaw_deg, y.time_ms
    r = localizer.localize(frame)
    return r, 0.0, r.time_ms


def run_closed_loop(
    localizer: Localizer,
    frames: Sequence[FrameInput],
    prior: pd.DataFrame,
    conf: Mapping[str, Any] | None = None,
) -> pd.DataFrame:
    """Localise a flight frame by frame with the search centred on the filter's prediction.

    Args:
        localizer: the map's localiser (its conf sets the search; the radius is set per frame).
        frames: one ``FrameInput`` per frame (``localization.localize.frame_inputs``); their
            ``prior_xy`` and ``search_radius_m`` are replaced by the filter's, nothing else is.
        prior: the onboard table (``frame_id, time_s, x_m, y_m``) in time order; ``frames`` must
            be the same frames in the same order (the first ``len(frames)`` rows are used).
        conf: overrides of ``default_conf`` (``localize`` is ignored here: the localiser is built).

    Returns:
        DataFrame with ``CLOSED_LOOP_COLUMNS``, one row per frame; ``attrs["counts"]`` holds the
        filter's decision counts and ``attrs["conf"]`` the filter conf.

    Raises:
        ValueError: frames and prior disagree (length or frame ids).
    """
    c = merge_conf(default_conf, conf, "tracking.closed_loop")
    prior = check_prior(prior)
    n = len(frames)
    if c["max_frames"]:
        n = min(n, int(c["max_frames"]))
    if n == 0:
        raise ValueError("closed loop: no frames")
    if len(prior) < n:
        raise ValueError(f"closed loop: {n} frames but only {len(prior)} prior rows")
    ids = prior.frame_id.iloc[:n].tolist()
    mismatch = [(f.frame_id, p) for f, p in zip(frames[:n], ids, strict=True) if f.frame_id != p]
    if mismatch:
        raise ValueError(f"closed loop: frames and prior out of step, e.g. {mismatch[:3]}")
    pxy = prior[["x_m", "y_m"]].to_numpy(float)
    t = prior.time_s.to_numpy(float)
    filt = FixFusionFilter(c["filter"], record=True)
    filt.initialise(pxy[0])
    belief = GridBelief(c["belief"]) if c["belief"]["enabled"] else None
    if belief is not None:
        belief.reset(pxy[0], filt.conf["init_sigma_m"])
    rows = []
    for k in range(n):
        if k == 0:
            centre, radius = filt.position, filt.search_radius()
        else:
            before = filt.position
            d = pxy[k] - pxy[k - 1]
            centre, radius = filt.predict(d, t[k] - t[k - 1])
            if belief is not None:
                sigma = filt.conf["drift_per_m"] * float(np.linalg.norm(d))
                belief.predict(centre - before, sigma, centre)
        penalty = None
        if belief is not None:
            if belief.conf["cover_mode"]:
                reach = float(np.abs(belief.mode() - centre).max()) + belief.conf["support_m"]
                radius = min(max(radius, reach), filt.conf["radius_max_m"])
            penalty = belief.penalty() if belief.conf["choose"] else None
        # the prediction's covariance goes with it: a localiser whose conf weighs the prior
        # (``prior_loss_per_nat``) chooses its basin by the posterior
        fr = replace(
            frames[k],
            prior_xy=np.asarray(centre, float),
            search_radius_m=float(radius),
            prior_cov=filt.position_cov.copy(),
            prior_penalty=penalty,
        )
        res, yaw_deg, ms = _localize(localizer, fr, c["yaw"])
        status, force = res.status, False
        fix_mass = pred_mass = float("nan")
        if belief is not None:
            status, force, fix_mass, pred_mass = _consult(belief, res, centre, filt.anchored)
        fix = Fix(res.frame_id, status, np.asarray(res.xy, float), np.asarray(res.cov, float))
        out = filt.update(fix, force=force)
        P, x = filt.position_cov, filt.position
        rows.append({
            "frame_id": ids[k], "time_s": t[k], "x_m": x[0], "y_m": x[1],
            "cov_xx": P[0, 0], "cov_xy": P[0, 1], "cov_yy": P[1, 1], "sigma_m": filt.sigma_max,
            "pred_x_m": centre[0], "pred_y_m": centre[1], "search_radius_m": radius,
            "fix_status": res.status, "decision": out.decision, "track_status": out.status,
            "nis": out.nis, "n_undone": out.n_undone, "n_since_accept": filt.n_since_accept,
            **filt.bias_state(),
            "fix_x_m": res.xy[0], "fix_y_m": res.xy[1], "fix_cov_xx": res.cov[0, 0],
            "fix_cov_xy": res.cov[0, 1], "fix_cov_yy": res.cov[1, 1], "fix_reason": res.reason,
            "loss": res.loss, "yaw_deg": yaw_deg, "localize_ms": ms,
            "prior_moved_m": res.prior_moved_m, "belief_fix_mass": fix_mass,
            "belief_pred_mass": pred_mass,
        })  # fmt: skip
        logger.debug(
            "frame %s: r=%.1f m, fix %s, %s, %s",
            ids[k],
            radius,
            res.status,
            out.decision,
            out.status,
        )
    df = pd.DataFrame(rows).assign(**smoothed_columns(filt.steps))[CLOSED_LOOP_COLUMNS]
    df.attrs["counts"] = dict(filt.counts)
    df.attrs["conf"] = filt.conf
    logger.info(
        "closed loop over %d frames: %s; %d frames in dead reckoning, radius %.1f-%.1f m",
        n,
        ", ".join(f"{k}={v}" for k, v in filt.counts.items() if v),
        int((df.track_status == "dead_reckoning").sum()),
        float(df.search_radius_m.min()),
        float(df.search_radius_m.max()),
    )
    return df


def _consult(
    belief: GridBelief, res: FrameResult, centre: np.ndarray, anchored: bool
) -> tuple[str, bool, float, float]:
    """The belief's say on a frame's fix (module docstring): it takes the frame's evidence,
    then returns the status to hand the filter, whether to force it, and the belief's mass near
    the fix and near the prediction (``anchored``: the filter's, before this frame)."""
    bc = belief.conf
    if res.surfaces and res.status in bc["update_status"]:
        cands, loss, n = res.surfaces[0]
        belief.update(cands, loss, n)
    fix_mass, pred_mass = belief.mass_near(res.xy), belief.mass_near(centre)
    status = res.status
    if status == "ok" and fix_mass < bc["veto_below"]:
        status = "ambiguous"
    force = (
        anchored
        and status == "ok"
        and fix_mass >= bc["take_above"]
        and pred_mass < bc["veto_below"]
    )
    return status, force, fix_mass, pred_mass


def fixes_table(closed: pd.DataFrame) -> pd.DataFrame:
    """The fixes the closed-loop searches produced, as a fixes table (``FIX_COLUMNS``)."""
    out = closed[["frame_id", "time_s", "fix_status"]].rename(columns={"fix_status": "status"})
    for a, b in (("x_m", "fix_x_m"), ("y_m", "fix_y_m"), ("cov_xx", "fix_cov_xx")):
        out[a] = closed[b].to_numpy(float)
    out["cov_xy"] = closed.fix_cov_xy.to_numpy(float)
    out["cov_yy"] = closed.fix_cov_yy.to_numpy(float)
    return out[FIX_COLUMNS].reset_index(drop=True)


def open_loop(
    localizer: Localizer,
    frames: Sequence[FrameInput],
    yaw_conf: Mapping[str, Any] | None = None,
    search_radius_m: float | None = None,
) -> pd.DataFrame:
    """The paper's open loop: every frame searched around its own onboard prior (fixes table).

    Args:
        localizer: the localiser.
        frames: the frames, with their onboard ``prior_xy``.
        yaw_conf: ``tracking.yaw`` conf; with ``enabled`` the yaw search is used.
        search_radius_m: fixed radius (None = each frame's / the localiser's default).

    Returns:
        DataFrame with ``frame_id, status, x_m, y_m, cov_xx, cov_xy, cov_yy, loss, yaw_deg,
        localize_ms`` (no ``time_s``: merge it from the prior when needed).
    """
    yc = merge_conf(yaw_default_conf, yaw_conf, "tracking.yaw")
    rows = []
    for fr in frames:
        if search_radius_m is not None:
            fr = replace(fr, search_radius_m=float(search_radius_m))
        r, yaw_deg, ms = _localize(localizer, fr, yc)
        rows.append({
            "frame_id": fr.frame_id, "status": r.status, "x_m": r.xy[0], "y_m": r.xy[1],
            "cov_xx": r.cov[0, 0], "cov_xy": r.cov[0, 1], "cov_yy": r.cov[1, 1], "loss": r.loss,
            "yaw_deg": yaw_deg, "localize_ms": ms,
        })  # fmt: skip
    return pd.DataFrame(rows)
