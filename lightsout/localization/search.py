"""Per-frame localisation: inputs, map culling, coarse-to-fine grid search, confidence and status.

Configuration (``default_conf``; override with ``merge_conf``, unknown keys are errors):

- ``loss``: see ``lightsout.localization.loss.default_loss_conf`` (lambdas, Huber delta, clamp, matching).
- ``search_radius_m``: r, the half-width of the square search region around the prior (paper: 30 m).
- ``spacings_m``: grid spacings of the coarse-to-fine levels, decreasing (last = final resolution).
- ``refine_half_width``: half-width of each level after the first, in units of the previous spacing.
- ``pyramid``: ``"auto"`` evaluates a level on an image pyramid level where its spacing is about
  ``pyramid_target_px`` pixels, so the 5 px clamp still sees a basin between candidates metres
  apart; ``"none"`` evaluates every level at full resolution (the paper's literal search).
- ``thin_points``: keep one map point per (class, voxel of one pixel's ground footprint) at each
  level, so coarse levels do not drown in points that fall into the same pixel.
- ``min_edge_density``: the paper's evidence gate (8000 edge pixels in a 640x512 frame), per pixel.
- ``min_confidence``: edge pixels whose segmentation confidence is lower are dropped.
- ``min_contrast``: a whole-region loss surface whose relative depth (median - min) / median is
  below this flags "low_evidence" (a weak match: the class map explains the map little better at
  the optimum than anywhere); 0 turns the gate off.
- ``ambiguity``: a second local minimum of the first level farther than ``distance_m`` from the best
  whose loss is within ``margin`` of the surface's contrast (median minus best) flags "ambiguous".
- ``temperature``: Laplace approximation ``cov = temperature * inv(Hessian of L)`` (m^2); calibrate
  with ``calibrate_temperature`` on the twin. ``max_std_m``: a larger 1-sigma flags "ambiguous".
- ``model_sigma_m``: an isotropic 1-sigma (m) added to that covariance, ``cov += model_sigma_m^2 I``:
  the error the loss curvature cannot see, because the map's points and the segmentation's
  boundaries are themselves off by a fraction of a metre (0 on synthetic frames; the default profile
  sets the value fitted on its own night frames, docs/localization.md).
- ``final_level``: ``"climb"`` searches the last spacing by descent over 3x3 neighbourhoods from
  the previous level's best; ``"grid"`` evaluates its whole square (the paper's literal search).
- ``climb_recentres``: a descent that reaches the edge of the area its level was prepared for
  (the previous spacing times ``refine_half_width``, plus a step) prepares the level again about
  where it stands and goes on, at most this many times. 0 stops it there, as before session 9:
  its optimum then lacks a 3x3 neighbourhood and the frame is flagged "ambiguous" ("optimum on
  the border of the final grid"; 10 of the default run's 60 vic frames at 175 m AGL).
- ``subgrid``: refine the final grid optimum by a quadratic fit (also gives the Hessian).
- ``prior_loss_per_nat``: how much loss one nat of the position prior weighs when the search
  chooses its basin (0 = not at all, the paper's search). Where a frame carries ``prior_cov`` (the
  closed loop's prediction; the open loop has none) every level but the final one minimises
  ``L(t) + prior_loss_per_nat * m2(t) / 2``, ``m2`` the squared Mahalanobis distance of ``t``
  from ``prior_xy`` under ``prior_cov + (s0^2 / 12 + model_sigma_m^2) I`` (``s0`` the first
  level's spacing); the final level descends on the loss alone from there, so the fix and its covariance are the likelihood's, in the basin the
  posterior prefers. The ambiguity test then reads the first level's posterior. Calibrate with
  ``calibrate_prior_weight`` (docs/localization.md, "The prediction as a prior").
- ``backend``: ``"fast"`` or ``"reference"``; ``device``: torch device for the fast path;
  ``reverse``: the fast reverse term, ``"splat"`` (distance images of splatted points; blocks keep
  the motion error under ``splat_tol`` candidate spacings) or ``"exact"`` (KD-tree pairs, blocks of ``block_px``); see ``loss.py``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

from ..config import merge_conf
from ..geometry.camera import Camera
from ..semantic_map import SemanticMap
from ..taxonomy import IGNORE, NUM_CLASSES
from ..threads import torch_threads
from .edges import class_edges, edge_pixels
from .loss import (
    FastLoss,
    LevelProblem,
    MatchWeights,
    ReferenceLoss,
    default_loss_conf,
    prefetch_edge_costs,
)

logger = logging.getLogger(__name__)

STATUSES = ("ok", "low_evidence", "ambiguous", "outside_map", "bad_input")

default_conf: dict = {
    "loss": default_loss_conf,
    "search_radius_m": 30.0,
    "spacings_m": [4.0, 1.0, 0.25],
    "refine_half_width": 1.0,
    "pyramid": "auto",
    "pyramid_target_px": 1.5,
    "max_pyramid": 8,
    "thin_points": True,
    "min_edge_density": 8000 / (640 * 512),
    "min_confidence": 0.0,
    "ambiguity": {"distance_m": 5.0, "margin": 0.1},
    "min_contrast": 0.0,  # weak-match gate on (median - min) / median of the first level; 0 = off
    "temperature": 0.28,  # lightsout bench calibrate (docs/localization.md, Confidence and status)
    "model_sigma_m": 0.0,  # isotropic error the curvature cannot see (map, segmentation); see docstring
    "max_std_m": 5.0,
    "prior_loss_per_nat": 0.0,  # weight of the prior's nats in the basin choice; 0 = off (paper)
    "subgrid": True,
    "final_level": "climb",
    "climb_recentres": 2,
    "backend": "fast",
    "device": "cpu",
    "reverse": "splat",
    "splat_tol": 0.5,  # lightsout bench localize: 100 of 100 frames within 1.1 cm of the reference (0.25: 14% slower, same answers)
    "block_px": 4.0,
    "threads": 2,  # worker threads for the per-class distance transforms of the fast path
    "torch_threads": 1,  # intra-op threads of the fast path while it runs (0 = leave torch's setting)
}


@dataclass
class FrameInput:
    """One frame's onboard inputs.

    Attributes:
        frame_id: the frame's id (for messages).
        labels: (H, W) uint8 class ids or None if missing; confidence: optional (H, W).
        camera: thermal intrinsics (full resolution).
        R_enu_from_cam: (3, 3) camera-to-world rotation from onboard attitude (None if unknown).
        height_m: camera height (ENU z) from the barometer.
        centre_offset_xy: (2,) camera centre minus the reported (reference) position, ENU metres.
        prior_xy: (2,) position prior (ENU x, y) of the reference.
        search_radius_m: this frame's search radius r (None = the conf's ``search_radius_m``), e.g.
            from a filter's predicted covariance.
        prior_cov: (2, 2) covariance of ``prior_xy`` (m^2), e.g. a filter's prediction; with the
            conf's ``prior_loss_per_nat`` > 0 it weighs in the basin choice (module docstring).
        prior_penalty: ``cands (M, 2) -> (M,)``, a prior's negative log density in loss units
            (e.g. ``tracking.belief.GridBelief.penalty``); where set it is the prior the basin
            choice weighs, in place of ``prior_cov``'s Gaussian, whatever ``prior_loss_per_nat``.
    """

    frame_id: str
    labels: np.ndarray | None
    camera: Camera
    R_enu_from_cam: np.ndarray | None
    height_m: float
    prior_xy: np.ndarray
    centre_offset_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    confidence: np.ndarray | None = None
    search_radius_m: float | None = None
    prior_cov: np.ndarray | None = None
    prior_penalty: Callable[[np.ndarray], np.ndarray] | None = None


@dataclass
class FrameResult:
    """One frame's estimate. ``xy`` is NaN where no estimate was made (see ``status``/``reason``)."""

    frame_id: str
    status: str
    reason: str
    xy: np.ndarray
    cov: np.ndarray
    loss: float = float("nan")
    contrast: float = float("nan")  # (median - min) / median of the whole-region loss surface
    edge_count: int = 0
    n_map_points_in_view: int = 0
    time_ms: float = 0.0
    surfaces: list = field(
        default_factory=list
    )  # per level: (cands (M, 2), loss (M,), shape (n, n))
    # how far the prior moved the first level's choice: |argmin posterior - argmin loss| (m)
    prior_moved_m: float = 0.0


class MapIndex:
    """A labelled map with a 2D cell index for fast box queries (built once per flight).

    Args:
        semantic_map: the map; points with class ``IGNORE`` are dropped.
        cell_m: cell size of the index.
    """

    def __init__(self, semantic_map: SemanticMap, cell_m: float = 10.0):
        keep = semantic_map.cls != IGNORE
        xyz, cls = semantic_map.xyz[keep], semantic_map.cls[keep].astype(np.int64)
        self.dropped_unlabelled = int((~keep).sum())
        self.cell = float(cell_m)
        if len(xyz) == 0:
            self.xyz, self.cls = xyz, cls
            self.lo, self.ny, self.keys = np.zeros(2), 1, np.zeros(0, np.int64)
            return
        self.lo = xyz[:, :2].min(0)
        ij = np.floor((xyz[:, :2] - self.lo) / self.cell).astype(np.int64)
        self.nx, self.ny = int(ij[:, 0].max()) + 1, int(ij[:, 1].max()) + 1
        keys = ij[:, 0] * self.ny + ij[:, 1]
        order = np.argsort(keys, kind="stable")
        self.xyz, self.cls, self.keys = xyz[order], cls[order], keys[order]
        self.zmin, self.zmax = float(xyz[:, 2].min()), float(xyz[:, 2].max())
        self.hi = xyz[:, :2].max(0)

    def __len__(self) -> int:
        return len(self.xyz)

    def query_box(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Indices of points with lo <= (x, y) <= hi (sorted)."""
        if len(self.xyz) == 0:
            return np.zeros(0, np.int64)
        i0, j0 = np.floor((np.asarray(lo) - self.lo) / self.cell).astype(np.int64)
        i1, j1 = np.floor((np.asarray(hi) - self.lo) / self.cell).astype(np.int64)
        i0, j0, i1, j1 = max(i0, 0), max(j0, 0), min(i1, self.nx - 1), min(j1, self.ny - 1)
        if i0 > i1 or j0 > j1:
            return np.zeros(0, np.int64)
        parts = []
        for i in range(i0, i1 + 1):
            a = np.searchsorted(self.keys, i * self.ny + j0, "left")
            b = np.searchsorted(self.keys, i * self.ny + j1, "right")
            parts.append(np.arange(a, b))
        idx = np.concatenate(parts)
        p = self.xyz[idx, :2]
        return idx[np.all((p >= lo) & (p <= hi), axis=1)]


def footprint_box(
    camera: Camera, R_enu_from_cam: np.ndarray, centre: np.ndarray, zmin: float, zmax: float
) -> tuple[np.ndarray, np.ndarray]:
    """Conservative (x, y) box of the ground seen by the camera for map heights in [zmin, zmax].

    Rays through the image border that do not reach ``zmin`` (above the horizon) are cut at 20x the
    height above ``zmin``, which bounds the box for oblique views.
    """
    w, h = camera.width, camera.height
    s = np.linspace(0, 1, 9)
    border = np.concatenate([
        np.stack([s * (w - 1), np.zeros_like(s)], -1), np.stack([s * (w - 1), np.full_like(s, h - 1)], -1),
        np.stack([np.zeros_like(s), s * (h - 1)], -1), np.stack([np.full_like(s, w - 1), s * (h - 1)], -1),
    ])  # fmt: skip
    xy = camera.undistort_pixels(border)
    d = np.concatenate([xy, np.ones((len(xy), 1))], -1) @ R_enu_from_cam.T  # (B, 3) ENU directions
    height = max(centre[2] - zmin, 1e-3)
    cap = (
        20 * height / np.maximum(np.linalg.norm(d[:, :2], axis=1), 1e-9)
    )  # horizontal reach <= 20 h
    pts = [centre[None, :2]]
    for z in (zmin, zmax):
        dz = centre[2] - z
        down = d[:, 2] < -1e-9
        lam = (
            np.where(down, dz / np.where(down, -d[:, 2], 1.0), np.inf)
            if dz > 0
            else np.zeros(len(d))
        )
        lam = np.minimum(lam, cap)
        pts.append(centre[None, :2] + lam[:, None] * d[:, :2])
    pts = np.concatenate(pts)
    return pts.min(0), pts.max(0)


def thin_points(xyz: np.ndarray, cls: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices keeping the first point of each (class, voxel) cell, in input order (deterministic)."""
    if len(xyz) == 0 or voxel_m <= 0:
        return np.arange(len(xyz))
    ijk = np.floor(xyz / voxel_m).astype(np.int64)
    ijk -= ijk.min(0)
    span = ijk.max(0) + 1
    key = ((ijk[:, 0] * span[1] + ijk[:, 1]) * span[2] + ijk[:, 2]) * NUM_CLASSES + cls
    # a hash table, not a sort: 2.6x faster than np.unique(return_index=True) on 40k points
    return np.flatnonzero(~pd.Series(key).duplicated(keep="first").to_numpy())


def pyramid_scale(spacing_m: float, px_per_m: float, conf: dict, level: int = 0) -> int:
    """Power-of-two downsampling factor that makes ``spacing_m`` about ``pyramid_target_px`` pixels
    (a number, or one per level)."""
    if conf["pyramid"] == "none":
        return 1
    if conf["pyramid"] != "auto":
        raise ValueError(f"pyramid must be 'auto' or 'none', got {conf['pyramid']!r}")
    target = conf["pyramid_target_px"]
    if isinstance(target, list | tuple):
        target = target[min(level, len(target) - 1)]
    ratio = spacing_m * px_per_m / float(target)
    s = 2 ** int(np.floor(np.log2(max(ratio, 1.0))))
    return int(min(s, conf["max_pyramid"]))


def coarse_to_fine(
    evaluate,
    prior_xy: np.ndarray,
    radius: float,
    spacings: list[float],
    refine_half_width: float,
    final_level: str = "grid",
    recentres: int = 0,
    penalty=None,
) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """Coarse-to-fine grid search over the square [-radius, radius]^2 around ``prior_xy``.

    Level 0 covers the whole region at ``spacings[0]``; each later level covers
    ``refine_half_width * spacings[l-1]`` around the previous level's best candidate at ``spacings[l]``.
    With ``final_level="climb"`` the last level is not a full grid but a descent at its spacing:
    the 3x3 neighbourhood of the current best is evaluated and the search moves to its best
    candidate until that is the centre (at most as far as the grid would reach, plus one step).
    Where the descent's neighbourhood reaches past that, ``recentres`` times at most it starts
    again from where it stands, with a new area of the same size about it (``evaluate`` gets the
    new centre, so a caller that prepares one problem per (level, centre) prepares it anew, and
    only losses of the new area are compared). Candidates outside the region get an infinite loss.

    Args:
        evaluate: ``evaluate(level, centre (2,), half_width, cands (M, 2)) -> (M,) losses``; within
            a level ``centre`` and ``half_width`` stay the same (the area the level may visit).
        prior_xy: (2,) centre of the search region.
        final_level: "grid" or "climb".
        penalty: optional ``penalty(cands (M, 2)) -> (M,)`` added to the losses when every level
            but the last chooses its best (a prior's negative log density in loss units); the
            last level's choice is the loss's alone. The surfaces returned hold the losses alone.

    Returns:
        Per level ``(cands (n*n, 2), loss (n*n,), n)``; the optimum is the last level's argmin
        (for "climb", the last entry is the final 3x3 neighbourhood, its optimum at the centre).
    """
    if final_level not in ("grid", "climb"):
        raise ValueError(f"final_level must be 'grid' or 'climb', got {final_level!r}")
    if recentres < 0:
        raise ValueError(f"recentres must be >= 0, got {recentres}")
    centre = np.asarray(prior_xy, np.float64)
    prior = centre.copy()

    def run(lvl, c, hw, cands, limit):
        inside = np.all(np.abs(cands - prior) <= radius + 1e-9, axis=1)
        inside &= np.all(np.abs(cands - c) <= limit + 1e-9, axis=1)
        loss = np.full(len(cands), np.inf)
        if inside.any():
            loss[inside] = evaluate(lvl, c, hw, cands[inside])
        return np.where(np.isfinite(loss), loss, np.inf)

    surfaces = []
    n_grid = len(spacings) - (final_level == "climb")
    for lvl in range(n_grid):
        hw = radius if lvl == 0 else refine_half_width * spacings[lvl - 1]
        cands, n = grid_around(centre, hw, spacings[lvl])
        loss = run(lvl, centre, hw, cands, np.inf)
        surfaces.append((cands, loss, n))
        last = lvl == len(spacings) - 1
        choose = loss if penalty is None or last else loss + penalty(cands)
        centre = cands[int(np.argmin(choose))]
    if final_level == "climb":
        lvl, step = len(spacings) - 1, spacings[-1]
        hw = (refine_half_width * spacings[-2] if len(spacings) > 1 else radius) + step
        for attempt in range(recentres + 1):
            start, seen = centre.copy(), {}
            for _ in range(int(np.ceil(hw / step)) + 1):
                cands, _ = grid_around(centre, step, step)
                keys = [tuple(np.round(c / step).astype(np.int64)) for c in cands]
                new = [i for i, k in enumerate(keys) if k not in seen]
                if new:
                    for i, v in zip(new, run(lvl, start, hw, cands[new], hw), strict=True):
                        seen[keys[i]] = v
                loss = np.array([seen[k] for k in keys])
                best = int(np.argmin(loss))
                if best == 4 or not np.isfinite(loss[best]):
                    break
                centre = cands[best]
            # stopped by the edge of its area (not by the region's): start again from here
            clipped = np.any(np.abs(cands - start) > hw + 1e-9, axis=1)
            clipped &= np.all(np.abs(cands - prior) <= radius + 1e-9, axis=1)
            if attempt == recentres or not clipped.any() or (best == 4 and np.isfinite(loss).all()):
                break
            centre = cands[best]
        surfaces.append((cands, loss, 3))
    return surfaces


def grid_around(centre: np.ndarray, half_width: float, spacing: float) -> tuple[np.ndarray, int]:
    """(n*n, 2) square grid of candidates (row-major over y then x) and its side n."""
    k = int(round(half_width / spacing))
    o = spacing * np.arange(-k, k + 1)
    gy, gx = np.meshgrid(o, o, indexing="ij")
    return centre[None] + np.stack([gx.ravel(), gy.ravel()], -1), 2 * k + 1


def quadratic_fit(offsets: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares L(d) = c + g.d + d^T H d / 2 over (M, 2) offsets; returns g (2,), H (2, 2), c."""
    dx, dy = offsets[:, 0], offsets[:, 1]
    A = np.stack([np.ones_like(dx), dx, dy, 0.5 * dx * dx, dx * dy, 0.5 * dy * dy], -1)
    coef = np.linalg.lstsq(A, values, rcond=None)[0]
    return coef[1:3], np.array([[coef[3], coef[4]], [coef[4], coef[5]]]), float(coef[0])


def local_minima(values: np.ndarray, n: int) -> np.ndarray:
    """Flat indices of the strict-or-equal local minima (8-neighbourhood) of an (n, n) grid."""
    g = values.reshape(n, n)
    pad = np.pad(g, 1, constant_values=np.inf)
    is_min = np.ones_like(g, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx or dy:
                is_min &= g <= pad[1 + dy : 1 + dy + n, 1 + dx : 1 + dx + n]
    return np.flatnonzero(is_min)


class Localizer:
    """Localise frames against one map; holds the map index, the class weights and the config.

    Args:
        semantic_map: the labelled (pruned) map.
        confusion: (K, K) confusion matrix ``C[y, k] = P(pred k | true y)`` or None (identity).
        conf: overrides of ``default_conf``.
    """

    def __init__(
        self,
        semantic_map: SemanticMap,
        confusion: np.ndarray | None = None,
        conf: dict | None = None,
    ):
        self.conf = merge_conf(default_conf, conf, "localize")
        if any(
            b >= a
            for a, b in zip(self.conf["spacings_m"], self.conf["spacings_m"][1:], strict=False)
        ):
            raise ValueError(f"localize.spacings_m must decrease, got {self.conf['spacings_m']}")
        if not self.conf["model_sigma_m"] >= 0:
            raise ValueError(
                f"localize.model_sigma_m must be >= 0 (metres), got {self.conf['model_sigma_m']!r}"
            )
        if not self.conf["prior_loss_per_nat"] >= 0:
            raise ValueError(
                "localize.prior_loss_per_nat must be >= 0 (loss per nat), got "
                f"{self.conf['prior_loss_per_nat']!r}"
            )
        n = self.conf["climb_recentres"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"localize.climb_recentres must be an integer >= 0, got {n!r}")
        if self.conf["backend"] not in ("fast", "reference"):
            raise ValueError(
                f"localize.backend must be 'fast' or 'reference', got {self.conf['backend']!r}"
            )
        self.index = MapIndex(semantic_map)
        self._full_edges: tuple | None = None  # (class map, its full-resolution edges)
        self.weights = MatchWeights.from_confusion(
            confusion, self.conf["loss"]["matching"], self.conf["loss"]["min_weight"]
        )

    # -- level problems -------------------------------------------------------------------------
    def _level(
        self,
        fr: FrameInput,
        R_cw: np.ndarray,
        pts: np.ndarray,
        scale: int,
        centre: np.ndarray,
        hw: float,
        gsd: float,
    ):
        cam = fr.camera if scale == 1 else fr.camera.scaled(1.0 / scale)
        C = np.array(
            [centre[0] + fr.centre_offset_xy[0], centre[1] + fr.centre_offset_xy[1], fr.height_m]
        )
        lo, hi = footprint_box(cam, R_cw.T, C, self.index.zmin, self.index.zmax)
        sel = pts[
            np.all(
                (self.index.xyz[pts, :2] >= lo - hw) & (self.index.xyz[pts, :2] <= hi + hw), axis=1
            )
        ]
        xyz, cls = self.index.xyz[sel], self.index.cls[sel]
        if self.conf["thin_points"]:
            keep = thin_points(xyz, cls, scale * gsd)
            xyz, cls = xyz[keep], cls[keep]
        labels = (
            fr.labels
            if scale == 1
            else cv2.resize(
                fr.labels, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST_EXACT
            )
        )
        conf_map = None
        if fr.confidence is not None and self.conf["min_confidence"] > 0:
            conf_map = (
                fr.confidence
                if scale == 1
                else cv2.resize(
                    fr.confidence, (cam.width, cam.height), interpolation=cv2.INTER_NEAREST_EXACT
                )
            )
        if scale == 1 and self._full_edges is not None and self._full_edges[0] is fr.labels:
            edges = self._full_edges[1]  # computed once per frame by localize()
        else:
            edges = class_edges(labels, conf_map, self.conf["min_confidence"])
        uv, ecls = edge_pixels(edges)
        off = np.array([fr.centre_offset_xy[0], fr.centre_offset_xy[1], fr.height_m])
        return LevelProblem(cam, R_cw, off, xyz, cls, uv, ecls, edges)

    def _loss(self, prob: LevelProblem, edge_costs=None):
        if self.conf["backend"] == "reference":
            return ReferenceLoss(prob, self.weights, self.conf["loss"])
        c = self.conf
        return FastLoss(
            prob,
            self.weights,
            c["loss"],
            c["device"],
            c["reverse"],
            c["splat_tol"],
            c["block_px"],
            threads=c["threads"],
            edge_costs=edge_costs,
        )

    # -- one frame ------------------------------------------------------------------------------
    def localize(self, fr: FrameInput) -> FrameResult:
        """Estimate the planar position of one frame; never raises for bad per-frame data."""
        # many small tensor ops: extra intra-op threads cost more than they give, badly so on a
        # loaded machine (7x slower with 2 threads next to other jobs on 2 cores)
        with torch_threads(self.conf["torch_threads"]):
            return self._localize(fr)

    def _localize(self, fr: FrameInput) -> FrameResult:
        t0 = time.perf_counter()
        nan2, nancov = np.full(2, np.nan), np.full((2, 2), np.nan)

        def fail(status: str, reason: str, **kw) -> FrameResult:
            logger.warning("frame %s: %s (%s)", fr.frame_id, status, reason)
            return FrameResult(
                fr.frame_id,
                status,
                reason,
                nan2,
                nancov,
                time_ms=1e3 * (time.perf_counter() - t0),
                **kw,
            )

        bad = self._check_input(fr)
        if bad:
            return fail("bad_input", bad)
        c = self.conf
        r = c["search_radius_m"] if fr.search_radius_m is None else float(fr.search_radius_m)
        R_cw = np.asarray(fr.R_enu_from_cam, np.float64).T
        C0 = np.array(
            [
                fr.prior_xy[0] + fr.centre_offset_xy[0],
                fr.prior_xy[1] + fr.centre_offset_xy[1],
                fr.height_m,
            ]
        )
        if len(self.index) == 0:
            return fail("outside_map", "the map has no labelled points")
        lo, hi = footprint_box(fr.camera, fr.R_enu_from_cam, C0, self.index.zmin, self.index.zmax)
        region = self.index.query_box(lo - r, hi + r)
        if len(region) == 0:
            return fail(
                "outside_map",
                f"no map points can be seen from within {r} m of the prior {fr.prior_xy.round(1).tolist()}",
            )
        z_ground = float(np.median(self.index.xyz[region, 2]))
        if fr.height_m - z_ground <= 1.0:
            return fail(
                "bad_input",
                f"camera height {fr.height_m:.1f} m is not above the map ground ({z_ground:.1f} m)",
            )
        px_per_m = fr.camera.fx / (fr.height_m - z_ground)
        full_edges = class_edges(fr.labels, fr.confidence, c["min_confidence"])
        self._full_edges = (fr.labels, full_edges)
        edge_count = int((full_edges != IGNORE).sum())
        if edge_count == 0:
            return fail("low_evidence", "the class map has no edges")

        losses, n_visible = {}, {}
        scales = [pyramid_scale(s, px_per_m, c, lvl) for lvl, s in enumerate(c["spacings_m"])]
        full_costs = None
        if c["backend"] == "fast" and 1 in scales[1:]:
            # the full-resolution level's edge cost images depend on the frame alone: computed on
            # the other core while the coarse levels run (88.6 vs 102.4 ms per paper-scale frame)
            loss_conf = c["loss"]
            full_costs = prefetch_edge_costs(
                full_edges, loss_conf["huber_delta_px"], loss_conf["clamp_px"]
            )

        def evaluate(lvl: int, centre: np.ndarray, hw: float, cands: np.ndarray) -> np.ndarray:
            # one level problem (culling, thinning, edges, distance images) per level and area
            key = (lvl, *np.round(centre, 6).tolist(), hw)
            if key not in losses:
                prob = self._level(fr, R_cw, region, scales[lvl], centre, hw, 1.0 / px_per_m)
                costs = full_costs if prob.edge_image is full_edges else None
                losses[key] = self._loss(prob, costs)
            res = losses[key](cands)
            n_visible.update(zip(map(tuple, cands), res["n_visible"], strict=True))
            return res["loss"]

        penalty = self._prior_penalty(fr)
        surfaces = coarse_to_fine(
            evaluate,
            np.asarray(fr.prior_xy, np.float64),
            r,
            c["spacings_m"],
            c["refine_half_width"],
            c["final_level"],
            int(c["climb_recentres"]),
            penalty,
        )
        cands, loss, n = surfaces[-1]
        best = int(np.argmin(loss))
        # evaluate() saw only the candidates inside the region
        n_vis = int(n_visible.get(tuple(cands[best]), 0))
        if n_vis == 0:
            return fail(
                "outside_map",
                "no map points project into the image at the best candidate",
                edge_count=edge_count,
                surfaces=surfaces,
            )
        xy, cov, cov_note = self._refine(surfaces[-1], best)
        cov = cov + c["model_sigma_m"] ** 2 * np.eye(2)  # NaN (no fit) stays NaN
        contrast = _contrast(surfaces[0])  # the evidence is the loss's alone
        status, reason = "ok", ""
        first, moved = surfaces[0], 0.0
        if penalty is not None:  # is there a competing basin once the prior has weighed in?
            post = first[1] + penalty(first[0])
            moved = float(np.linalg.norm(first[0][np.argmin(post)] - first[0][np.argmin(first[1])]))
            first = (first[0], post, first[2])
        amb, spread = self._ambiguity(first)
        if amb and np.all(np.isfinite(cov)):
            cov = cov + spread  # the local curvature alone would claim too much certainty
        gate = c["min_edge_density"] * fr.camera.width * fr.camera.height
        if edge_count < gate:
            status, reason = "low_evidence", f"{edge_count} edge pixels < gate {gate:.0f}"
        elif contrast < c["min_contrast"]:
            status = "low_evidence"
            reason = f"weak match: loss contrast {contrast:.2f} < {c['min_contrast']}"
        elif amb:
            status, reason = "ambiguous", amb
        elif cov_note:
            status, reason = "ambiguous", cov_note
        elif np.sqrt(np.linalg.eigvalsh(cov).max()) > c["max_std_m"]:
            status, reason = (
                "ambiguous",
                f"1-sigma {np.sqrt(np.linalg.eigvalsh(cov).max()):.1f} m > {c['max_std_m']} m",
            )
        return FrameResult(
            fr.frame_id,
            status,
            reason,
            xy,
            cov,
            float(loss[best]),
            contrast,
            edge_count,
            n_vis,
            1e3 * (time.perf_counter() - t0),
            surfaces,
            moved,
        )

    def _prior_penalty(self, fr: FrameInput):
        """The frame's ``prior_penalty`` where it has one; else ``cands -> prior_loss_per_nat *
        m2 / 2`` for a frame with ``prior_cov``; else None.

        ``m2`` is under ``prior_cov`` plus, per axis, the variance of the first level's grid
        quantisation (``spacing^2 / 12``) and ``model_sigma_m^2``: a candidate stands for its
        cell, and the map itself is off by that much.
        """
        if fr.prior_penalty is not None:
            return fr.prior_penalty
        w = float(self.conf["prior_loss_per_nat"])
        if w == 0 or fr.prior_cov is None:
            return None
        s0 = float(self.conf["spacings_m"][0])
        S = np.asarray(fr.prior_cov, np.float64) + (
            s0**2 / 12 + self.conf["model_sigma_m"] ** 2
        ) * np.eye(2)
        W = np.linalg.inv(S)
        mu = np.asarray(fr.prior_xy, np.float64)

        def penalty(cands: np.ndarray) -> np.ndarray:
            d = np.asarray(cands, np.float64) - mu
            return 0.5 * w * np.einsum("mi,ij,mj->m", d, W, d)

        return penalty

    def _check_input(self, fr: FrameInput) -> str:
        if fr.labels is None:
            return "no class map for this frame"
        if fr.labels.shape != (fr.camera.height, fr.camera.width):
            return f"class map is {fr.labels.shape[1]}x{fr.labels.shape[0]} but the intrinsics are {fr.camera.width}x{fr.camera.height}"
        if fr.labels.dtype != np.uint8:
            return f"class map must be uint8, got {fr.labels.dtype}"
        bad = np.setdiff1d(
            np.flatnonzero(np.bincount(fr.labels.ravel(), minlength=256)),
            [*range(NUM_CLASSES), IGNORE],
        )
        if len(bad):
            return f"class map holds values {bad.tolist()} that are not class ids"
        if fr.confidence is not None and fr.confidence.shape != fr.labels.shape:
            return f"confidence map shape {fr.confidence.shape} differs from the class map {fr.labels.shape}"
        if fr.R_enu_from_cam is None or not np.all(np.isfinite(fr.R_enu_from_cam)):
            return "attitude is missing or NaN"
        if not np.isfinite(fr.height_m):
            return "height is missing or NaN"
        if not np.all(np.isfinite(fr.prior_xy)):
            return "position prior is missing or NaN"
        if fr.search_radius_m is not None and not (
            np.isfinite(fr.search_radius_m) and fr.search_radius_m > 0
        ):
            return f"search radius must be a positive number, got {fr.search_radius_m}"
        if fr.prior_cov is not None:
            P = np.asarray(fr.prior_cov, np.float64)
            if (
                P.shape != (2, 2)
                or not np.all(np.isfinite(P))
                or not np.allclose(P, P.T)
                or np.linalg.eigvalsh(P).min() < 0
            ):
                return f"prior covariance must be a finite, symmetric, non-negative 2x2, got {P.tolist()}"
        return ""

    def _refine(self, surface, best: int) -> tuple[np.ndarray, np.ndarray, str]:
        """Sub-grid optimum and Laplace covariance from the final level's 3x3 neighbourhood."""
        cands, loss, n = surface
        i, j = divmod(best, n)
        xy = cands[best].copy()
        nb = [
            (a, b)
            for a in (i - 1, i, i + 1)
            for b in (j - 1, j, j + 1)
            if 0 <= a < n and 0 <= b < n
        ]
        idx = np.array([a * n + b for a, b in nb])
        if len(idx) < 9 or not np.all(np.isfinite(loss[idx])):
            return xy, np.full((2, 2), np.nan), "optimum on the border of the final grid"
        g, H, _ = quadratic_fit(cands[idx] - cands[best], loss[idx])
        ev = np.linalg.eigvalsh(H)
        if ev.min() <= 1e-12:
            return xy, np.full((2, 2), np.nan), "loss surface is flat or a saddle at the optimum"
        spacing = self.conf["spacings_m"][-1]
        if self.conf["subgrid"]:
            xy = xy + np.clip(-np.linalg.solve(H, g), -spacing, spacing)
        return xy, self.conf["temperature"] * np.linalg.inv(H), ""

    def _ambiguity(self, surface) -> tuple[str, np.ndarray]:
        """Second basins and flat directions of the first (whole-region) level.

        Returns a reason ("" if none) and the spread (2, 2) of the candidates weighted by
        ``exp(-4 (L - L_min) / (margin * contrast))``, contrast = median - min of the surface.
        """
        cands, loss, n = surface
        finite = np.isfinite(loss)
        zero = np.zeros((2, 2))
        if finite.sum() < 4:
            return "", zero
        mins = local_minima(np.where(finite, loss, np.inf), n)
        mins = mins[np.argsort(loss[mins], kind="stable")]
        best = mins[0]
        contrast = float(np.median(loss[finite]) - loss[best])
        if contrast <= 0:
            return "loss surface has no contrast", zero
        amb = self.conf["ambiguity"]
        # a sharper weighting than the basin test: candidates at margin * contrast weigh e^-4
        w = np.exp(-4.0 * (loss[finite] - loss[best]) / (amb["margin"] * contrast))
        d = cands[finite] - cands[best]
        spread = (w[:, None, None] * d[:, :, None] * d[:, None, :]).sum(0) / w.sum()
        std = float(np.sqrt(np.linalg.eigvalsh(spread).max()))
        far = mins[np.linalg.norm(cands[mins] - cands[best], axis=1) > amb["distance_m"]]
        if len(far):
            gap = float(loss[far[0]] - loss[best])
            if gap < amb["margin"] * contrast:
                dist = float(np.linalg.norm(cands[far[0]] - cands[best]))
                return (
                    f"second basin {dist:.1f} m away within {gap / contrast:.1%} of the loss contrast",
                    spread,
                )
        if std > self.conf["max_std_m"]:
            return f"loss surface is flat: {std:.1f} m spread of near-optimal candidates", spread
        return "", spread


def _contrast(surface) -> float:
    """Relative depth (median - min) / median of a loss surface (NaN if it has no finite value)."""
    loss = surface[1][np.isfinite(surface[1])]
    if len(loss) == 0:
        return float("nan")
    med = float(np.median(loss))
    return (med - float(loss.min())) / med if med > 0 else 0.0


def calibrate_temperature(errors_xy: np.ndarray, cov: np.ndarray) -> float:
    """Temperature that makes the Laplace covariances calibrated on frames with known truth.

    Args:
        errors_xy: (N, 2) estimate minus truth; cov: (N, 2, 2) covariances computed with temperature 1.

    Returns:
        T such that the median squared Mahalanobis distance equals chi^2_2's median (2 ln 2).
    """
    ok = np.all(np.isfinite(errors_xy), 1) & np.all(np.isfinite(cov.reshape(len(cov), -1)), 1)
    if ok.sum() == 0:
        raise ValueError("no frame with a finite error and covariance to calibrate on")
    m2 = np.einsum("ni,nij,nj->n", errors_xy[ok], np.linalg.inv(cov[ok]), errors_xy[ok])
    return float(np.median(m2) / (2 * np.log(2)))


def calibrate_prior_weight(
    surfaces: list[tuple[np.ndarray, np.ndarray]], truths_xy: np.ndarray
) -> float:
    """``prior_loss_per_nat`` fitted on whole-region loss surfaces of frames with known truth.

    Reads each surface as a likelihood over its candidates, ``p(t_i) ~ exp(-L_i / w)``, and
    returns the ``w`` (loss per nat) under which the candidates nearest the truths are the most
    probable (maximum likelihood). With it, the loss's and a Gaussian prior's nats add up: the
    basin choice of the closed loop (``prior_loss_per_nat``) is the posterior's.

    Args:
        surfaces: per frame ``(cands (M, 2), loss (M,))``, the first level of a search about a
            centre that does not know the truth (the open loop's prior, or the closed loop's
            prediction); non-finite losses are outside the region.
        truths_xy: (N, 2) true positions.

    Returns:
        The fitted weight, in [1e-4, 1e2] times the surfaces' median loss contrast.
    """
    from scipy.optimize import minimize_scalar

    gaps, hits = [], []
    for (cands, loss), t in zip(surfaces, np.asarray(truths_xy, np.float64), strict=True):
        fin = np.isfinite(loss)
        if fin.sum() < 2 or not np.all(np.isfinite(t)):
            continue
        c, g = np.asarray(cands)[fin], np.asarray(loss)[fin] - float(np.min(loss[fin]))
        gaps.append(g)
        hits.append(int(np.argmin(np.linalg.norm(c - t, axis=1))))
    if not gaps:
        raise ValueError("no surface with two finite candidates and a finite truth to calibrate on")
    scale = float(np.median([np.median(g) for g in gaps])) or 1.0

    def nll(log_w: float) -> float:
        w = np.exp(log_w)
        total = 0.0
        for g, i in zip(gaps, hits, strict=True):
            z = -g / w
            total -= z[i] - (z.max() + np.log(np.exp(z - z.max()).sum()))
        return total

    lo, hi = np.log(scale * 1e-4), np.log(scale * 1e2)
    res = minimize_scalar(nll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    return float(np.exp(res.x))
