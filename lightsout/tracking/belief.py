"""A grid belief over the planar position that keeps every loss surface's evidence.

Why
---
The closed loop's Kalman filter (``lightsout.tracking.filter``) holds one Gaussian: each frame's
search returns one basin, and the filter takes it or gates it. On the twin its misses are runs of
fixes 4-11 m off that pass the gate, while the basin of the truth ranked just behind on the same
loss surfaces (docs/tracking.md, "Session 30"). A Gaussian cannot remember that a second basin
was nearly as good; a grid can. ``GridBelief`` is a point-mass filter, the estimator of
terrain-referenced navigation:

    predict:  b(x) <- blur(b(x - d), sigma_step)          (the odometry's step and its noise)
    update:   b(x) <- b(x) exp(-(L(x) - min L) / loss_per_nat)   (the search's first level)

where ``L`` is the whole-region loss surface of the frame's search (interpolated onto the
cells; cells outside the searched square get the surface's median, "no better than anywhere")
and ``loss_per_nat`` reads the loss as a negative log-likelihood (``calibrate_prior_weight`` of
``lightsout.localization.search`` fits it on surfaces with known truth). A share ``floor`` of
the mass is spread over the grid every frame, so no cell is ever ruled out.

The closed loop (``closed_loop.belief``: off in the library's defaults, on in every profile)
keeps the Kalman filter as the estimator and asks the belief three things per frame: its nats
as a prior for the search's basin choice (``penalty``), how much mass lies near the fix and near
the filter's prediction (``mass_near``), and where its mode is, so that the search square covers
it.

The grid is ``(2 k + 1)^2`` cells of ``cell_m`` about an anchor (the filter's prediction). It
moves with the odometry exactly (its origin shifts by ``d``, no resampling) and is re-anchored
by whole cells, so the mass never blurs by interpolation.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter, map_coordinates

from ..config import merge_conf

default_conf: dict[str, Any] = {
    "enabled": False,
    "cell_m": 2.0,  # grid cell (the search's first level has 4 m candidates)
    "half_width_m": 80.0,  # the grid's half-width about the filter's prediction (radius_max_m)
    "loss_per_nat": 0.168,  # the loss read as -log likelihood: calibrate_prior_weight (session 30)
    "floor": 1e-3,  # share of the mass spread uniformly every frame
    "support_m": 3.0,  # mass_near's radius for a fix and for the prediction
    "veto_below": 0.2,  # an ok fix with less mass near it goes to the filter as ambiguous
    "take_above": 0.6,  # an ok fix with this much, the prediction < veto_below: re-anchor
    # the belief's nats weigh in the search's basin choice: off, because a prior about a wrong
    # place then makes the fix the prior's own (tests/tracking/test_belief.py)
    "choose": False,
    "update_status": ["ok", "ambiguous"],  # fixes whose first-level surface is evidence
    "cover_mode": True,  # widen the search square to cover the belief's mode
}


class GridBelief:
    """A probability mass over a square grid of planar positions (ENU metres).

    Args:
        conf: overrides of ``default_conf`` (unknown keys raise ``ConfigError``).
    """

    def __init__(self, conf: Mapping[str, Any] | None = None):
        self.conf = merge_conf(default_conf, conf, "tracking.closed_loop.belief")
        c = self.conf
        for key in ("cell_m", "half_width_m", "loss_per_nat", "support_m"):
            if not c[key] > 0:
                raise ValueError(f"tracking.closed_loop.belief.{key} must be > 0, got {c[key]}")
        if not 0 <= c["floor"] < 1:
            raise ValueError(
                f"tracking.closed_loop.belief.floor must be in [0, 1), got {c['floor']}"
            )
        if not 0 <= c["veto_below"] <= c["take_above"] <= 1:
            raise ValueError(
                "tracking.closed_loop.belief: need 0 <= veto_below <= take_above <= 1, got "
                f"{c['veto_below']}, {c['take_above']}"
            )
        self.h = float(c["cell_m"])
        self.k = int(np.ceil(c["half_width_m"] / self.h))
        self.n = 2 * self.k + 1
        self.origin: np.ndarray | None = None  # world xy of cell [0, 0]
        self.b: np.ndarray | None = None  # (n, n) mass, [iy, ix], sums to 1

    # ---------------------------------------------------------------- grid
    def _require(self) -> None:
        if self.b is None:
            raise RuntimeError("GridBelief used before reset()")

    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """The cells' world x (n,) and y (n,) coordinates."""
        self._require()
        o = self.h * np.arange(self.n)
        return self.origin[0] + o, self.origin[1] + o

    def reset(self, centre: np.ndarray, sigma_m: float) -> None:
        """An isotropic Gaussian of 1-sigma ``sigma_m`` about ``centre`` (2,)."""
        centre = np.asarray(centre, np.float64).reshape(2)
        if not np.all(np.isfinite(centre)) or not sigma_m > 0:
            raise ValueError(f"belief: need a finite centre and sigma > 0, got {centre}, {sigma_m}")
        o = self.h * np.arange(-self.k, self.k + 1)
        self.origin = centre + o[0]
        gx, gy = np.meshgrid(o, o)
        b = np.exp(-0.5 * (gx**2 + gy**2) / sigma_m**2)
        self.b = self._floored(b / b.sum())

    def _floored(self, b: np.ndarray) -> np.ndarray:
        f = float(self.conf["floor"])
        b = (1.0 - f) * b / b.sum() + f / b.size
        return b / b.sum()

    def predict(self, step_xy: np.ndarray, sigma_m: float, anchor: np.ndarray) -> None:
        """Move the mass by the odometry's ``step_xy`` (2,), blur it by ``sigma_m`` (the step's
        1-sigma per axis) and re-anchor the grid by whole cells about ``anchor`` (2,)."""
        self._require()
        step = np.asarray(step_xy, np.float64).reshape(2)
        anchor = np.asarray(anchor, np.float64).reshape(2)
        if not (np.all(np.isfinite(step)) and np.all(np.isfinite(anchor)) and sigma_m >= 0):
            raise ValueError(f"belief: bad step {step}, sigma {sigma_m} or anchor {anchor}")
        self.origin = self.origin + step
        b = self.b
        if sigma_m > 0:
            b = gaussian_filter(b, sigma_m / self.h, mode="constant", truncate=4.0)
        # whole-cell shift so that the anchor sits in the centre cell; what leaves is dropped
        sx, sy = np.round((anchor - self.k * self.h - self.origin) / self.h).astype(int)
        out = np.zeros_like(b)
        n = self.n
        ys, yd = slice(max(sy, 0), min(n + sy, n)), slice(max(-sy, 0), min(n - sy, n))
        xs, xd = slice(max(sx, 0), min(n + sx, n)), slice(max(-sx, 0), min(n - sx, n))
        out[yd, xd] = b[ys, xs]
        self.origin = self.origin + self.h * np.array([sx, sy], np.float64)
        if out.sum() <= 0:  # all the mass left the grid: start afresh about the anchor
            out = np.ones_like(b)
        self.b = self._floored(out)

    # ---------------------------------------------------------------- evidence
    def update(self, cands: np.ndarray, loss: np.ndarray, n: int) -> None:
        """Multiply in one whole-region loss surface as a likelihood.

        Args:
            cands: (n*n, 2) candidates, a square grid row-major over y then x
                (``search.grid_around``); loss: (n*n,) their losses, non-finite outside the
                searched region; n: the grid's side.
        """
        self._require()
        cands = np.asarray(cands, np.float64)
        loss = np.asarray(loss, np.float64)
        if cands.shape != (n * n, 2) or loss.shape != (n * n,) or n < 2:
            raise ValueError(f"belief: surface of {cands.shape}, {loss.shape} for n = {n}")
        fin = np.isfinite(loss)
        if fin.sum() < 2:
            return  # nothing to learn
        lmin, lmed = float(loss[fin].min()), float(np.median(loss[fin]))
        grid = np.where(fin, loss, lmed).reshape(n, n)
        x0, y0 = cands[0]
        dx = cands[1, 0] - x0
        dy = cands[n, 1] - y0
        xs, ys = self.axes()
        gx, gy = np.meshgrid((xs - x0) / dx, (ys - y0) / dy)
        inside = (gx >= 0) & (gx <= n - 1) & (gy >= 0) & (gy <= n - 1)
        L = np.full(self.b.shape, lmed)
        L[inside] = map_coordinates(grid, [gy[inside], gx[inside]], order=1)
        ll = -(L - lmin) / float(self.conf["loss_per_nat"])
        b = self.b * np.exp(ll - ll.max())
        if b.sum() > 0:
            self.b = b / b.sum()

    # ---------------------------------------------------------------- queries
    def mass_near(self, xy: np.ndarray, radius_m: float | None = None) -> float:
        """The mass of the cells within ``radius_m`` (default ``support_m``) of ``xy``; NaN for a
        non-finite ``xy``."""
        self._require()
        xy = np.asarray(xy, np.float64).reshape(2)
        if not np.all(np.isfinite(xy)):
            return float("nan")
        r = float(self.conf["support_m"] if radius_m is None else radius_m)
        xs, ys = self.axes()
        gx, gy = np.meshgrid(xs - xy[0], ys - xy[1])
        return float(self.b[gx**2 + gy**2 <= r**2].sum())

    def mode(self) -> np.ndarray:
        """(2,) the most probable cell's centre."""
        self._require()
        iy, ix = np.unravel_index(int(np.argmax(self.b)), self.b.shape)
        xs, ys = self.axes()
        return np.array([xs[ix], ys[iy]])

    def penalty(self) -> Callable[[np.ndarray], np.ndarray]:
        """``cands (M, 2) -> (M,)``: the belief's nats at each candidate (relative to its most
        probable cell) in loss units, for the search's basin choice
        (``search.FrameInput.prior_penalty``). Candidates off the grid get the floor's."""
        self._require()
        w = float(self.conf["loss_per_nat"])
        logb = np.log(self.b)
        top, bottom = float(logb.max()), float(logb.min())
        x0, y0 = self.origin
        h = self.h

        def penalty(cands: np.ndarray) -> np.ndarray:
            c = np.asarray(cands, np.float64)
            gx, gy = (c[:, 0] - x0) / h, (c[:, 1] - y0) / h
            v = map_coordinates(logb, [gy, gx], order=1, mode="constant", cval=bottom)
            return w * (top - v)

        return penalty
