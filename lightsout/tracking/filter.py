"""A Kalman filter fusing single-frame semantic fixes with the drifting onboard (VIO-like) prior.

Why this estimator
------------------
The night problem has a low-dimensional, nearly linear structure: the onboard odometry gives good
*relative* motion (its error grows with distance flown, 1-3 %), the semantic localiser gives
*absolute* 2D fixes every frame or so, each with a covariance, and a small fraction of those fixes
are wrong by tens of metres (ambiguous scenes, see the paper's regions P1-P3). A Kalman filter on
the 2D position, propagated with odometry increments and corrected with gated fixes, is the right
size:

* the state is 2 (or 4) numbers, so every step is closed form, deterministic and cheap enough to run
  on board at the odometry rate;
* the covariance it carries is exactly what the localiser needs to centre and size its search;
* outliers are handled where they enter, by a chi-square test on the innovation, with the
  rejection counted and reported;
* the causal filter is what an onboard system runs; after the flight, the Rauch-Tung-Striebel pass
  of ``lightsout.tracking.smooth`` over a recorded run (``record=True``) gives every frame the
  later fixes too (a factor graph such as GTSAM would do the same, but is not installable here).

State and models
----------------
``x = [x_m, y_m]`` (ENU metres), or with ``vio_bias_states`` ``x = [x_m, y_m, psi_rad, s]`` where
``psi`` is the heading offset and ``s`` the scale error of the odometry frame relative to the world
(the two systematic parts of VIO drift). Propagation with an odometry increment ``d`` (2,)::

    p_k = p_{k-1} + (1 + s) R(psi) d          (R = 2D rotation; psi = s = 0 without bias states)
    Q   = (drift_per_m * |d|)^2 I + drift_var_per_s * dt I     (on the position block)

and ``psi``, ``s`` random walks (``psi_rw_deg_per_m``, ``scale_rw_per_m`` per metre flown). With
bias states the propagation is non-linear in ``psi`` and the filter is an extended Kalman filter
linearised at the current estimate.

With ``vio_drift_states`` instead, ``x = [x_m, y_m, c_x, c_y]``: ``c`` is the odometry's drift
*rate* in the world frame, metres of error per metre flown (an odometry that drifts smoothly errs
in one direction for many steps: consecutive step errors are correlated, which white noise per
step cannot describe). Linear, so a plain Kalman filter::

    p_k = p_{k-1} + d + |d| c                 c_k = c_{k-1} + w,  var(w) = drift_rate_rw_per_m^2 |d|

with ``c`` starting at zero with 1-sigma ``init_drift_rate_sigma`` per axis. ``drift_per_m`` stays
the white part of each step's error. The two kinds of bias state are exclusive.

A fix ``z`` (2,) with covariance ``R_fix`` (2, 2) is used only when its status is in
``accept_status`` and its covariance is finite and positive definite. ``R_fix`` is scaled by
``fix_cov_scale`` and its eigenvalues floored at ``fix_sigma_floor_m**2`` (a localiser on a grid
cannot be better than its last grid step). The innovation ``nu = z - p`` has covariance
``S = P_pp + R_fix``; the normalised innovation squared ``nis = nu^T S^-1 nu`` is chi-square with 2
degrees of freedom for a consistent filter, and a fix is rejected when ``nis`` exceeds the
``gate_prob`` quantile (``-2 ln(1 - gate_prob)``, 13.8 for 0.999). Accepted fixes update the state
with the Joseph form, which keeps ``P`` symmetric positive definite.

Confirmation while the track is not anchored
--------------------------------------------
While the filter is *unanchored* (no fix accepted since ``initialise``, or in ``dead_reckoning``)
its position covariance is wide (``init_sigma_m`` = 10 m, or inflated up to the search limit), so
the chi-square gate admits almost anything the search can return (at 10 m a 34 m error passes the
13.8 gate), and a single fix, far more precise than the prediction, would move the state all the way
to itself: one wrong ``ok`` fix on the first frame then drags the track off and the good fixes that
follow are gated. The rule: while unanchored, a fix that passes the gate is accepted at once only
when its innovation is within ``confirm_sigma`` standard deviations of the prediction
(``nis <= confirm_sigma**2``; 2 sigma = 20 m at 10 m). A fix further out is **held** (decision
``held``, state untouched) until a later fix agrees with it: their implied corrections
``z - x_pred`` (each against the prediction at its own frame, so the odometry cancels) lie within
the chi-square gate of each other under the covariance ``R_1 + R_2 + (P_2 - P_1)`` (the two fixes
and the drift accumulated in between, by the odometry model alone: see "Track status" below for
why the dead-reckoning inflation is left out). The agreeing fix is then **confirmed** (decision
``confirmed``): the held fix is applied first, carried forward as the correction it implied with its
covariance plus the drift accumulated since, then the new fix. A fix within the confirmation gate
is accepted as before and drops the held ones (fix and prior agree). Up to ``confirm_window`` held
fixes are kept (the newest). Once anchored the gate is tight and every fix is treated as before.
The price: a genuine prior error above ``confirm_sigma`` sigmas costs one frame (the first good fix
is held, the second confirms it); two wrong fixes that agree (one compact ambiguous region) still
pull the track, as in reacquisition; an error within ``confirm_sigma`` sigmas of the prior is
indistinguishable from the prior's own error with one fix and is accepted. ``confirm_sigma: 0``
turns the rule off.

Reverting the latest accepted fixes
-----------------------------------
A wrong fix close enough to the prediction passes the gate (3-6 m off, measured on the twin's
closed loops, docs/tracking.md "Session 23"), and a fix is far more precise than the prediction,
so the state moves most of the way to it; the good fixes that follow are then gated against the
now tight covariance until re-acquisition. With ``revert_window`` > 0 the filter keeps, for that
many frames after each accepted fix, the state it would have without that fix (propagated with
the same odometry). A fix that fails the gate but lies within ``revert_nis`` (chi-square, 2 dof;
5.99 is its 0.95 quantile) of that alternative is a vote of the odometry for the new fix against
the old: the filter goes back to the alternative and applies the new fix (decision
``reverted``). The old fix's frame keeps its decision ``accepted`` (it was taken in flight); with
``record`` the frames since it are rewritten as the alternative track's, so the smoother treats
the old fix as never taken. The price: a right fix followed by a wrong one that happens to agree
with the track before it is undone; the next fixes then decide as usual. Only a fix accepted
while the track is anchored keeps an alternative. Unanchored, the state without the fix has the
wide covariance of dead reckoning, within ``revert_nis`` of nearly any fix the search returns, so
a revert would move the track onto one unconfirmed fix, which the confirmation rule above
forbids (docs/tracking.md, "Session 25").

Two wrong fixes in a row that agree with each other (one compact ambiguous region seen twice)
defeat a one-deep rule: the state without the second still holds the first. With
``revert_depth`` = n the filter keeps up to n alternatives, one per fix accepted (anchored) in the
window, each the track without that fix *and every fix accepted after it*; a gated fix is checked
against them newest first and reverts to the first it agrees with, undoing the fewest fixes it can
(``UpdateOutcome.n_undone``, the tables' ``n_undone`` column, which ``kept_fixes`` reads).
A revert that would undo n fixes waits for n gated fixes that agree with that alternative (each
is applied to it as it comes, and the n-th reverts): otherwise one wrong fix, gated against a
track that two right fixes made tight, could undo both by agreeing with the wide track before
them. The earlier of those fixes keep their decision ``gated`` (they were gated in flight) and are
not counted by ``kept_fixes``, though the track after the revert holds them.

Track status and search radius
------------------------------
``track_status`` is ``tracking`` after an accepted fix, ``coasting`` while fewer than
``dead_reckoning_after`` consecutive frames passed without an accepted fix, and ``dead_reckoning``
after that. In dead reckoning the covariance keeps growing with distance flown (nothing shrinks it)
and, once a fix has been gated since the last accepted one, is in addition inflated by
``dead_reckoning_inflation`` per frame until the search radius it implies reaches
``radius_max_m`` (a run of rejections is evidence that the model is too confident, for example
because the odometry drift is systematic rather than a random walk; frames whose fix was skipped
for its status or missing are no such evidence, and the covariance then grows with the odometry
model alone: inflating it there let the first wrong ``ok`` fix after a run of ambiguous frames
pass the gate and confirmation at once, measured on the twin's west flight), so the gate opens
by itself within a bounded number of frames; in addition, when the last ``reacquire_n`` rejected
fixes agree with each other (the chi-square statistic of their implied corrections about their
weighted mean, ``window_spread``, within its ``gate_prob`` quantile with ``2 (reacquire_n - 1)``
degrees of freedom; until session 28 each correction was tested alone against the 2-dof gate
about the plain mean, which let three fixes that wandered by 8 m re-initialise vic's track,
docs/tracking.md "Session 28") the filter re-initialises on the latest of them: this is how it
recovers after having locked onto a wrong position. The spread this test allows is each fix's
covariance plus the drift the odometry model accumulates over the window, *without* the
dead-reckoning inflation: the inflation widens the gate because the absolute position may be
worse than the model says, but how far two fixes a few frames apart may disagree is the
odometry's relative error over those frames. Until session 27 the test used the inflated covariance, which after a few frames of
inflation let fixes that wandered by 10 m pass as one position (vic's closed loop on the octave-0
map, docs/tracking.md "Session 27"). The price: a run of ``dead_reckoning_after + reacquire_n``
consistently wrong fixes (one compact ambiguous region) can pull the track onto them.

The recommended search region for the next frame is centred on the prediction with radius::

    radius = clip(radius_k * sigma_max * (1 + radius_growth_per_reject * n_rejected), r_min, r_max)

where ``sigma_max`` is the square root of the largest eigenvalue of the position covariance and
``n_rejected`` the number of consecutive frames without an accepted fix. ``r_max`` is the documented
upper limit (the widest search the localiser is asked to run); the paper's fixed ``r = 30 m`` lies
within the default ``[radius_min_m, radius_max_m] = [10, 80]``.

Configuration keys (``default_conf``)
-------------------------------------
``init_sigma_m``        1-sigma of the initial position (about the first prior position).
``drift_per_m``         1-sigma per-axis odometry drift per metre flown in one step.
``drift_var_per_s``     extra position variance per second (hover drift), m^2/s.
``vio_bias_states``     also estimate the odometry heading offset and scale error.
``init_psi_sigma_deg``, ``init_scale_sigma``, ``psi_rw_deg_per_m``, ``scale_rw_per_m``: their priors
                        and random walks.
``vio_drift_states``    instead, also estimate the odometry's world-frame drift rate (per metre).
``init_drift_rate_sigma``, ``drift_rate_rw_per_m``: its prior (1 sigma per axis, m/m) and random
                        walk (1 sigma per axis per square-root metre flown).
``accept_status``       fix statuses that may correct the filter (others are counted, not used).
``fix_cov_scale``, ``fix_sigma_floor_m``: how the fix covariance is trusted.
``gate_prob``           chi-square gate probability (2 dof).
``dead_reckoning_after`` consecutive frames without an accepted fix before ``dead_reckoning``.
``dead_reckoning_inflation`` factor on the position covariance per frame in dead reckoning, applied
                        only after a gated fix and while ``radius_k * sigma_max < radius_max_m``
                        (1 = none).
``reacquire_n``         consistent rejected fixes needed to re-initialise (0 = never).
``confirm_sigma``       while unanchored, fixes further than this many sigmas from the prediction
                        wait for a consistent second fix (0 = never).
``confirm_window``      held fixes kept while waiting (the newest).
``revert_window``       frames after an accepted fix in which a gated fix may revert it (0 = never).
``revert_nis``          how well that fix must agree with the track without the reverted one.
``revert_depth``        how many of the latest accepted fixes one revert may undo (>= 1).
``radius_k``, ``radius_growth_per_reject``, ``radius_min_m``, ``radius_max_m``: the search radius.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import chi2

from ..config import merge_conf

logger = logging.getLogger(__name__)

#: Statuses a fix may carry (the localiser's contract).
FIX_STATUSES = ("ok", "low_evidence", "ambiguous", "outside_map", "bad_input")
#: Per-frame decisions on a fix.
DECISIONS = (
    "accepted",
    "gated",
    "skipped_status",
    "invalid",
    "reacquired",
    "no_fix",
    "held",
    "confirmed",
    "reverted",
)
#: Decisions by which the filter took the frame's fix.
TAKEN = ("accepted", "confirmed", "reacquired", "reverted")
#: Track statuses.
TRACK_STATUSES = ("tracking", "coasting", "dead_reckoning")


def kept_fixes(decisions: Sequence[str], n_undone: Sequence[int] | None = None) -> np.ndarray:
    """Which frames' fixes the filter took and kept, from a run's per-frame decisions.

    A ``reverted`` decision undoes the latest ``n_undone`` fixes taken before it (module
    docstring), so those frames' fixes and the poses written at them were wrong.

    Args:
        decisions: per-frame decisions (``DECISIONS``).
        n_undone: per-frame count of fixes a revert undid (the tables' ``n_undone``); ``None``
            for tables written before ``revert_depth`` existed, whose reverts undid one fix.

    Returns:
        Boolean (n,): the decision is in ``TAKEN`` and no later ``reverted`` undid it.
    """
    decisions = np.asarray(decisions, dtype=object)
    if n_undone is None:
        n_undone = (decisions == "reverted").astype(int)
    n_undone = np.asarray(n_undone, dtype=int)
    if n_undone.shape != decisions.shape:
        raise ValueError(f"n_undone has shape {n_undone.shape}, decisions {decisions.shape}")
    kept = np.isin(decisions, TAKEN)
    for k in np.flatnonzero(decisions == "reverted"):
        before = np.flatnonzero(kept[:k])
        if before.size < n_undone[k]:
            raise ValueError(
                f"frame {k}: a revert undid {n_undone[k]} fixes, only {before.size} were kept"
            )
        kept[before[before.size - n_undone[k] :]] = False
    return kept


default_conf: dict[str, Any] = {
    "init_sigma_m": 10.0,
    "drift_per_m": 0.03,
    "drift_var_per_s": 0.01,
    "vio_bias_states": False,
    "init_psi_sigma_deg": 3.0,
    "init_scale_sigma": 0.03,
    "psi_rw_deg_per_m": 0.002,
    "scale_rw_per_m": 1e-5,
    "vio_drift_states": False,
    "init_drift_rate_sigma": 0.02,
    "drift_rate_rw_per_m": 3e-4,
    "accept_status": ["ok"],
    "fix_cov_scale": 1.0,
    "fix_sigma_floor_m": 0.25,
    "gate_prob": 0.999,
    "dead_reckoning_after": 5,
    "dead_reckoning_inflation": 1.1,
    "reacquire_n": 6,
    "confirm_sigma": 2.0,
    "confirm_window": 5,
    "revert_window": 0,
    "revert_nis": 5.99,
    "revert_depth": 1,
    "radius_k": 3.0,
    "radius_growth_per_reject": 0.25,
    "radius_min_m": 10.0,
    "radius_max_m": 80.0,
}


def chi2_2dof_quantile(prob: float) -> float:
    """The ``prob`` quantile of the chi-square distribution with 2 degrees of freedom.

    Args:
        prob: probability in (0, 1).

    Returns:
        ``-2 ln(1 - prob)`` (chi-square with 2 dof is exponential with mean 2).
    """
    if not 0.0 < prob < 1.0:
        raise ValueError(f"gate probability must be in (0, 1), got {prob}")
    return -2.0 * math.log1p(-prob)


def window_spread(zs: Sequence[np.ndarray], covs: Sequence[np.ndarray]) -> float:
    """How far 2-vectors ``zs`` with covariances ``covs`` are from being one position.

    The chi-square statistic of homogeneity: ``sum_i (z_i - m)^T S_i^-1 (z_i - m)`` about the
    inverse-covariance weighted mean ``m``; for n independent Gaussian measurements of one
    position it is chi-square with ``2 (n - 1)`` degrees of freedom.

    Args:
        zs: n >= 2 vectors (2,).
        covs: their (2, 2) covariances, positive definite.

    Returns:
        The statistic (0 when every ``z_i`` is the same).
    """
    infos = [np.linalg.inv(S) for S in covs]
    m = np.linalg.solve(sum(infos), sum(W @ z for W, z in zip(infos, zs, strict=True)))
    return float(sum((z - m) @ W @ (z - m) for W, z in zip(infos, zs, strict=True)))


@dataclass(frozen=True)
class Fix:
    """One single-frame semantic fix (a row of the fixes table).

    Attributes:
        frame_id: the frame it belongs to.
        status: one of ``FIX_STATUSES``.
        xy: (2,) ENU position estimate, metres.
        cov: (2, 2) its covariance, m^2.
    """

    frame_id: str
    status: str
    xy: np.ndarray
    cov: np.ndarray

    @classmethod
    def from_row(cls, row: Mapping[str, Any]) -> Fix:
        """Build a fix from a mapping with the fixes-table columns."""
        xy = np.array([row["x_m"], row["y_m"]], dtype=float)
        cov = np.array(
            [[row["cov_xx"], row["cov_xy"]], [row["cov_xy"], row["cov_yy"]]], dtype=float
        )
        return cls(str(row["frame_id"]), str(row["status"]), xy, cov)


@dataclass
class FilterStep:
    """One frame of a recording filter (``FixFusionFilter(record=True)``), for the smoother.

    Attributes:
        F: (n, n) the transition (Jacobian) of the prediction into this frame; None for the frame
            ``initialise`` started (a segment's first frame).
        x_pred, P_pred: the prediction into this frame (the initial state on a first frame), with
            any dead-reckoning inflation applied.
        x, P: the state after this frame's update (the prediction when it had none).
        reset: the update re-initialised the filter (decision ``reacquired``): the state no longer
            follows from the prediction, so a smoother must not carry it back past this frame.
    """

    F: np.ndarray | None
    x_pred: np.ndarray
    P_pred: np.ndarray
    x: np.ndarray
    P: np.ndarray
    reset: bool = False


@dataclass(frozen=True)
class UpdateOutcome:
    """What ``FixFusionFilter.update`` did with a fix.

    Attributes:
        decision: one of ``DECISIONS``.
        status: the track status after the update (one of ``TRACK_STATUSES``).
        nis: normalised innovation squared of the fix against the prediction (NaN if not computed).
        n_undone: how many earlier accepted fixes a ``reverted`` decision undid (0 otherwise).
    """

    decision: str
    status: str
    nis: float
    n_undone: int = 0


@dataclass
class _Alternative:
    """The track without one accepted fix and every later one (``revert_window``): its state,
    and its frames since that fix as a recording filter would have kept them."""

    x: np.ndarray
    P: np.ndarray
    steps: list[FilterStep]
    votes: int = 0  # gated fixes that agreed with it and were applied to it


def _rot(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


class FixFusionFilter:
    """Causal (extended) Kalman filter on 2D position, optionally with odometry bias states.

    Typical use, per frame::

        centre, radius = filt.predict(prior_xy[k] - prior_xy[k - 1], dt_s)
        fix = localiser(image, search_centre=centre, search_radius=radius)   # the caller's
        outcome = filt.update(fix)                                         # or update(None)

    Args:
        conf: overrides of ``default_conf`` (unknown keys raise ``ConfigError``).
        record: keep every frame's prediction, transition and update in ``steps``
            (``FilterStep``), which ``lightsout.tracking.smooth.rts_smooth`` smooths after the
            flight.
    """

    def __init__(self, conf: Mapping[str, Any] | None = None, record: bool = False):
        self.conf = merge_conf(default_conf, conf, "tracking.filter")
        self.record = bool(record)
        self.steps: list[FilterStep] = []
        c = self.conf
        if c["radius_min_m"] <= 0 or c["radius_max_m"] < c["radius_min_m"]:
            raise ValueError(
                "tracking.filter: need 0 < radius_min_m <= radius_max_m, got "
                f"{c['radius_min_m']}, {c['radius_max_m']}"
            )
        unknown = [s for s in c["accept_status"] if s not in FIX_STATUSES]
        if unknown:
            raise ValueError(f"tracking.filter.accept_status: unknown statuses {unknown}")
        if c["confirm_sigma"] < 0 or c["confirm_window"] < 1:
            raise ValueError(
                "tracking.filter: need confirm_sigma >= 0 and confirm_window >= 1, got "
                f"{c['confirm_sigma']}, {c['confirm_window']}"
            )
        if c["vio_bias_states"] and c["vio_drift_states"]:
            raise ValueError("tracking.filter: vio_bias_states and vio_drift_states are exclusive")
        if c["init_drift_rate_sigma"] < 0 or c["drift_rate_rw_per_m"] < 0:
            raise ValueError("tracking.filter: drift-rate sigmas must be >= 0")
        if int(c["revert_depth"]) != c["revert_depth"] or c["revert_depth"] < 1:
            raise ValueError(
                f"tracking.filter: revert_depth must be an integer >= 1, got {c['revert_depth']}"
            )
        self.gate = chi2_2dof_quantile(c["gate_prob"])
        # the re-acquisition test's bound: chi-square with 2 (n - 1) dof at the gate's probability
        self._reacquire_gate = float(chi2.ppf(c["gate_prob"], 2 * max(c["reacquire_n"] - 1, 1)))
        self.n_state = 4 if c["vio_bias_states"] or c["vio_drift_states"] else 2
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.n_since_accept = 0
        # (correction z - x_pred, fix covariance, P_pp at that frame) for fixes gated since the
        # last accepted one; used to detect a filter that has locked onto a wrong position
        self._rejected: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        # the same for fixes held for confirmation while unanchored
        self._held: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        # the covariance as the odometry model alone would have grown it since the last
        # correction, without the dead-reckoning inflation: how far two fixes' corrections may
        # differ is the odometry's doing, not the inflation's (module docstring)
        self._P_odo: np.ndarray | None = None
        self._anchored = False
        # the states before the latest accepted fixes (oldest first, at most ``revert_depth``),
        # each propagated for ``revert_window`` frames without its fix or any later one
        self._alts: list[_Alternative] = []
        self.counts = dict.fromkeys(DECISIONS, 0)

    # ---------------------------------------------------------------- state
    def initialise(self, xy: np.ndarray, sigma_m: float | None = None) -> None:
        """Start the filter at ``xy`` (2,) with an isotropic 1-sigma ``sigma_m`` (default conf)."""
        xy = np.asarray(xy, dtype=float).reshape(-1)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValueError(f"initial position must be a finite (2,) vector, got {xy}")
        s = self.conf["init_sigma_m"] if sigma_m is None else float(sigma_m)
        self.x = np.zeros(self.n_state)
        self.x[:2] = xy
        self.P = np.zeros((self.n_state, self.n_state))
        self.P[:2, :2] = np.eye(2) * s**2
        if self.conf["vio_bias_states"]:
            self.P[2, 2] = math.radians(self.conf["init_psi_sigma_deg"]) ** 2
            self.P[3, 3] = self.conf["init_scale_sigma"] ** 2
        elif self.conf["vio_drift_states"]:
            self.P[2:, 2:] = np.eye(2) * self.conf["init_drift_rate_sigma"] ** 2
        self.n_since_accept = 0
        self._rejected = []
        self._held = []
        self._anchored = False
        self._P_odo = self.P.copy()
        self._drop_alt()
        self._record_step(None)

    def _record_step(self, F: np.ndarray | None) -> None:
        """With ``record``: start this frame's ``FilterStep`` at the current (predicted) state."""
        if self.record:
            x, P = self.x.copy(), self.P.copy()
            self.steps.append(FilterStep(F, x, P, x.copy(), P.copy()))

    def _require_init(self) -> None:
        if self.x is None or self.P is None:
            raise RuntimeError("FixFusionFilter used before initialise()")

    @property
    def position(self) -> np.ndarray:
        """(2,) current position estimate, ENU metres."""
        self._require_init()
        return self.x[:2].copy()

    @property
    def position_cov(self) -> np.ndarray:
        """(2, 2) current position covariance, m^2."""
        self._require_init()
        return self.P[:2, :2].copy()

    def bias_state(self) -> dict[str, float]:
        """The odometry bias estimates: ``psi_deg``, ``scale_err`` (with ``vio_bias_states``),
        ``drift_rate_x``, ``drift_rate_y`` (with ``vio_drift_states``); 0 where not estimated."""
        self._require_init()
        out = dict.fromkeys(("psi_deg", "scale_err", "drift_rate_x", "drift_rate_y"), 0.0)
        if self.conf["vio_bias_states"]:
            out["psi_deg"], out["scale_err"] = math.degrees(self.x[2]), float(self.x[3])
        elif self.conf["vio_drift_states"]:
            out["drift_rate_x"], out["drift_rate_y"] = float(self.x[2]), float(self.x[3])
        return out

    @property
    def sigma_max(self) -> float:
        """Square root of the largest eigenvalue of the position covariance, metres."""
        return float(math.sqrt(max(np.linalg.eigvalsh(self.position_cov)[-1], 0.0)))

    @property
    def status(self) -> str:
        """``tracking``, ``coasting`` or ``dead_reckoning`` (see the module docstring)."""
        if self.n_since_accept == 0:
            return "tracking"
        if self.n_since_accept < self.conf["dead_reckoning_after"]:
            return "coasting"
        return "dead_reckoning"

    @property
    def anchored(self) -> bool:
        """Whether a fix was accepted since ``initialise`` and the track is not dead reckoning
        (unanchored, fixes far from the prediction need confirmation; module docstring)."""
        return self._anchored and self.status != "dead_reckoning"

    def search_radius(self) -> float:
        """The recommended search radius around the current estimate, metres (clipped)."""
        c = self.conf
        r = (
            c["radius_k"]
            * self.sigma_max
            * (1.0 + c["radius_growth_per_reject"] * self.n_since_accept)
        )
        return float(np.clip(r, c["radius_min_m"], c["radius_max_m"]))

    def _propagate(
        self, x: np.ndarray, P: np.ndarray, d: np.ndarray, dt_s: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """One prediction step of state ``x`` and covariance ``P``; returns them, ``F`` and ``Q``."""
        c = self.conf
        x = x.copy()
        dist = float(np.linalg.norm(d))
        F = np.eye(self.n_state)
        if c["vio_drift_states"]:
            x[:2] = x[:2] + d + dist * x[2:]
            F[:2, 2:] = dist * np.eye(2)
        elif c["vio_bias_states"]:
            psi, s = x[2], x[3]
            R = _rot(psi)
            dR = np.array([[-math.sin(psi), -math.cos(psi)], [math.cos(psi), -math.sin(psi)]])
            x[:2] = x[:2] + (1.0 + s) * R @ d
            F[:2, 2] = (1.0 + s) * dR @ d
            F[:2, 3] = R @ d
        else:
            x[:2] = x[:2] + d
        Q = np.zeros((self.n_state, self.n_state))
        Q[:2, :2] = np.eye(2) * ((c["drift_per_m"] * dist) ** 2 + c["drift_var_per_s"] * dt_s)
        if c["vio_bias_states"]:
            Q[2, 2] = (math.radians(c["psi_rw_deg_per_m"]) ** 2) * dist
            Q[3, 3] = (c["scale_rw_per_m"] ** 2) * dist
        elif c["vio_drift_states"]:
            Q[2:, 2:] = np.eye(2) * c["drift_rate_rw_per_m"] ** 2 * dist
        return x, F @ P @ F.T + Q, F, Q

    # ---------------------------------------------------------------- predict
    def predict(self, increment_xy: np.ndarray, dt_s: float = 0.0) -> tuple[np.ndarray, float]:
        """Propagate with one odometry increment.

        Args:
            increment_xy: (2,) displacement reported by the odometry since the last call, metres
                in the odometry's (drifting) ENU frame.
            dt_s: elapsed time, seconds (>= 0), for the hover-drift term.

        Returns:
            centre (2,) and radius (metres) of the recommended search region for this frame.
        """
        self._require_init()
        d = np.asarray(increment_xy, dtype=float).reshape(-1)
        if d.shape != (2,) or not np.all(np.isfinite(d)):
            raise ValueError(f"odometry increment must be a finite (2,) vector, got {d}")
        if not dt_s >= 0.0:
            raise ValueError(f"dt_s must be >= 0, got {dt_s}")
        c = self.conf
        self.x, self.P, F, Q = self._propagate(self.x, self.P, d, dt_s)
        P_odo = F @ self._P_odo @ F.T + Q  # the same step, never inflated
        self._P_odo = 0.5 * (P_odo + P_odo.T)
        # an alternative older than the window is dropped (the oldest go first)
        self._alts = [a for a in self._alts if len(a.steps) <= c["revert_window"]]
        for alt in self._alts:
            alt.x, alt.P, Fa, _ = self._propagate(alt.x, alt.P, d, dt_s)
            alt.steps.append(FilterStep(Fa, alt.x, alt.P, alt.x.copy(), alt.P.copy()))
        if (
            self.status == "dead_reckoning"
            and self._rejected
            and c["radius_k"] * self.sigma_max < c["radius_max_m"]
        ):
            # only gated fixes are evidence of an over-confident model; frames whose fix was
            # skipped (ambiguous, low evidence) or missing say nothing about it
            self.P[:2, :2] *= c["dead_reckoning_inflation"]
        self.P = 0.5 * (self.P + self.P.T)
        self._record_step(F)
        return self.position, self.search_radius()

    # ---------------------------------------------------------------- update
    def _fix_cov(self, cov: np.ndarray) -> np.ndarray | None:
        if cov.shape != (2, 2) or not np.all(np.isfinite(cov)):
            return None
        cov = 0.5 * (cov + cov.T) * self.conf["fix_cov_scale"]
        w, V = np.linalg.eigh(cov)
        if w[0] <= 0.0:
            return None
        w = np.maximum(w, self.conf["fix_sigma_floor_m"] ** 2)
        return (V * w) @ V.T

    def _nis(self, z: np.ndarray, R: np.ndarray) -> float:
        nu = z - self.x[:2]
        S = self.P[:2, :2] + R
        return float(nu @ np.linalg.solve(S, nu))

    def _correct(self, z: np.ndarray, R: np.ndarray) -> None:
        self.x, self.P = self._corrected(self.x, self.P, z, R)

    def _corrected(
        self, x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """State ``x``, ``P`` corrected by a position fix ``z`` with covariance ``R``."""
        H = np.zeros((2, self.n_state))
        H[:, :2] = np.eye(2)
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T  # (n, 2); S and P symmetric
        x = x + K @ (z - x[:2])
        A = np.eye(self.n_state) - K @ H
        P = A @ P @ A.T + K @ R @ K.T  # Joseph form
        return x, 0.5 * (P + P.T)

    def _start_alt(self) -> None:
        """Keep the state before the fix about to be accepted (``revert_window``)."""
        F = self.steps[-1].F if self.record and self.steps else None
        step = FilterStep(F, self.x.copy(), self.P.copy(), self.x.copy(), self.P.copy())
        self._alts.append(_Alternative(self.x.copy(), self.P.copy(), [step]))
        self._alts = self._alts[-self.conf["revert_depth"] :]

    def _revert(self, i: int) -> int:
        """Go back to alternative ``i``, the track without the fix it was kept for and every
        later one; with ``record`` its frames replace the recorded ones, so a smoother sees
        those fixes as never taken. Returns how many accepted fixes that undid."""
        alt = self._alts[i]
        n_undone = len(self._alts) - i  # one alternative per fix accepted since (module docstring)
        self.x, self.P = alt.x, alt.P
        if self.record:
            self.steps[-len(alt.steps) :] = alt.steps
        self._drop_alt()
        return n_undone

    def _drop_alt(self) -> None:
        self._alts = []

    def _vote(self, i: int, z: np.ndarray, R: np.ndarray) -> None:
        """Apply gated fix ``z`` to alternative ``i`` and count it towards reverting to it."""
        alt = self._alts[i]
        alt.votes += 1
        alt.x, alt.P = self._corrected(alt.x, alt.P, z, R)
        alt.steps[-1].x, alt.steps[-1].P = alt.x.copy(), alt.P.copy()

    def _agreeing_alt(self, z: np.ndarray, R: np.ndarray) -> int | None:
        """The newest alternative that fix ``z`` lies within ``revert_nis`` of, or ``None``."""
        for i in range(len(self._alts) - 1, -1, -1):
            nu = z - self._alts[i].x[:2]
            S = self._alts[i].P[:2, :2] + R
            if float(nu @ np.linalg.solve(S, nu)) <= self.conf["revert_nis"]:
                return i
        return None

    def _try_confirm(self, z: np.ndarray, R: np.ndarray) -> bool:
        """Apply a held fix and ``z`` when their implied corrections agree; see the docstring."""
        c = z - self.x[:2]
        P_now = self._P_odo[:2, :2]
        for k in range(len(self._held) - 1, -1, -1):
            c1, R1, P1 = self._held[k]
            drift = P_now - P1
            S = R1 + R + drift
            if float((c - c1) @ np.linalg.solve(S, c - c1)) <= self.gate:
                self._correct(self.x[:2] + c1, R1 + drift)
                self._correct(z, R)
                return True
        return False

    def _try_reacquire(self) -> bool:
        n = self.conf["reacquire_n"]
        if n <= 0 or len(self._rejected) < n or self.status != "dead_reckoning":
            return False
        # corrections implied by the recent rejected fixes, each relative to the prediction at its
        # own frame, so the odometry motion in between cancels
        window = self._rejected[-n:]
        # spread allowed: each fix's covariance plus the odometry drift accumulated over the
        # window, by the odometry model alone (the inflation widens the gate, not this test)
        P_drift = self._P_odo[:2, :2] - window[0][2]
        if window_spread([z for z, _, _ in window], [R + P_drift for _, R, _ in window]) > (
            self._reacquire_gate
        ):
            return False
        z_last, R_last, _ = self._rejected[-1]
        self._recentre(self.x[:2] + z_last, R_last)  # stored as corrections
        return True

    def _recentre(self, z: np.ndarray, R: np.ndarray) -> None:
        """Re-initialise the position on fix ``z`` with its covariance ``R``; the bias states
        keep their estimates and lose their correlation with the position."""
        self.x[:2] = z
        self.P[:2, :2] = R.copy()
        self.P[:2, 2:] = 0.0
        self.P[2:, :2] = 0.0

    def update(self, fix: Fix | Mapping[str, Any] | None, force: bool = False) -> UpdateOutcome:
        """Correct the prediction with a fix, or record that the frame had none.

        Args:
            fix: a ``Fix``, a mapping with the fixes-table columns, or ``None`` (no fix this frame).
            force: the caller's own evidence says the track is wrong and this fix right (the
                closed loop's grid belief, ``lightsout.tracking.belief``): a fix the gate
                rejects then re-initialises the track on it at once (decision ``reacquired``)
                instead of waiting for ``reacquire_n`` fixes that agree. A fix the gate passes
                is taken as without it.

        Returns:
            The decision (``accepted``, ``gated``, ``skipped_status``, ``invalid``, ``reacquired``,
            ``no_fix``, ``held``, ``confirmed``, ``reverted``), the track status after it, and the
            fix's NIS against the prediction (NaN when not computed).
        """
        self._require_init()
        if fix is not None and not isinstance(fix, Fix):
            fix = Fix.from_row(fix)
        nis = float("nan")
        n_undone = 0
        if fix is None:
            decision = "no_fix"
        elif fix.status not in FIX_STATUSES:
            raise ValueError(f"frame {fix.frame_id}: unknown fix status {fix.status!r}")
        elif fix.status not in self.conf["accept_status"]:
            decision = "skipped_status"
        else:
            R = self._fix_cov(fix.cov)
            if R is None or not np.all(np.isfinite(fix.xy)):
                decision = "invalid"
                logger.debug("frame %s: fix with non-finite or non-PD covariance", fix.frame_id)
            else:
                nis = self._nis(fix.xy, R)
                cs = self.conf["confirm_sigma"]
                needs_confirm = cs > 0 and not self.anchored and nis > cs**2
                # a gated fix may agree with the track as it would be without the latest
                # accepted fix(es): the odometry sides with it (module docstring)
                agree = self._agreeing_alt(fix.xy, R) if nis > self.gate else None
                if nis <= self.gate and not needs_confirm:
                    # only an anchored track keeps the state without this fix: unanchored, that
                    # state's wide covariance admits nearly any later fix, and a revert would
                    # take a single unconfirmed fix (module docstring)
                    if self.conf["revert_window"] > 0 and self.anchored:
                        self._start_alt()
                    else:
                        self._drop_alt()
                    self._correct(fix.xy, R)
                    decision = "accepted"
                elif agree is not None and self._alts[agree].votes + 1 >= len(self._alts) - agree:
                    # as many fixes side with that track as the revert undoes: drop them
                    n_undone = self._revert(agree)
                    self._correct(fix.xy, R)
                    decision = "reverted"
                elif nis <= self.gate:
                    if self._try_confirm(fix.xy, R):
                        decision = "confirmed"
                    else:
                        decision = "held"
                        self._held.append((fix.xy - self.x[:2], R, self._P_odo[:2, :2].copy()))
                        self._held = self._held[-self.conf["confirm_window"] :]
                else:
                    decision = "gated"
                    self._rejected.append((fix.xy - self.x[:2], R, self._P_odo[:2, :2].copy()))
                    if agree is not None:  # a vote for a deeper revert, applied to its track
                        self._vote(agree, fix.xy, R)
        if decision == "confirmed":
            self._drop_alt()
        if decision in ("accepted", "confirmed", "reverted"):
            self.n_since_accept = 0
            self._rejected = []
            self._held = []
            self._anchored = True
        else:
            self.n_since_accept += 1
            if decision == "gated" and force:
                self._recentre(fix.xy, R)
                decision = "reacquired"
            elif decision == "gated" and self._try_reacquire():
                decision = "reacquired"
            if decision == "reacquired":
                self._drop_alt()
                self.n_since_accept = 0
                self._rejected = []
                self._held = []
                self._anchored = True
        if decision in TAKEN:
            self._P_odo = self.P.copy()
        self.counts[decision] += 1
        if self.record and self.steps:
            step = self.steps[-1]
            step.x, step.P = self.x.copy(), self.P.copy()
            step.reset = step.reset or decision == "reacquired"
        return UpdateOutcome(decision, self.status, nis, n_undone)
