"""Class-height consistency: trees and buildings stand above the terrain.

A daytime mapping flight sees cast shadows, and a segmentation teacher labels the shadowed
ground beside a tree crown or a building partly as the object that casts the shadow: every view
of the flight sees the same shadow, so the majority vote cannot undo it. On the twin's vic site
the fused tree labels reach about a metre north of the crowns (its mapping flight flies at
14:00, with the sun south-south-west), and the night fixes inherit that as a northward bias
(docs/mapping.md, "Shadows"). The cloud's own geometry tells such points apart: they lie on the
ground, and a crown or a roof does not.

``height_above_terrain`` estimates a digital terrain model from the cloud itself: the median
height of the points in each ``cell_m`` cell (empty cells take their nearest filled cell), then a
grey opening (a minimum filter, then a maximum filter) ``window_m`` wide, read bilinearly. The
opening removes whatever stands on the ground narrower than the window (crowns, buildings) and
returns a plane unchanged. Its errors (``tests/mapping/test_terrain.py`` measures each): under
and beside an object on a slope the terrain comes out between the true ground and the lowest
ground around the object, so heights there are off by at most the slope times the object's
extent (0.3 m for a 13 m crown on a 2% slope); on a hill narrower than the window, and within
half a window of the cloud's border, it comes out lower, never higher than the surface. A
crown or a roof stands metres above the ground, so neither error makes it ground. The window
must be wider than the narrowest side of the largest building (the twin's pier has buildings up
to 80 m a side, hence 100 m).

``enforce_elevated_classes`` then gives every point fused as an elevated class (tree, building)
that lies less than ``elevated_min_m`` above the terrain the most-voted of the other classes its
views saw, or leaves it unlabelled (``IGNORE``, counted) where its views voted for nothing else:
no class is made up.

Configuration (``default_conf``):
    enabled: apply the rule in the fusion step (off leaves the majority vote as it is).
    cell_m: terrain grid cell (m).
    window_m: width of the opening (m); wider than the largest building's narrow side.
    elevated_min_m: least height above the terrain of a tree or building point (m). The twin's
        trees are at least 3.9 m tall with crowns from 20-50% of that height up, its buildings
        at least 3 m; the dense cloud's error is 0.1-0.2 m median, 0.6-0.7 m at p90.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..config import ConfigError, merge_conf
from ..geometry.grid import bin_columns, fill_nearest
from ..taxonomy import BUILDING, CLASSES, IGNORE, TREE

logger = logging.getLogger(__name__)

ELEVATED_CLASSES = (BUILDING, TREE)
# above this share of a class on the ground, the window (or the terrain) is suspect: on the twin's
# default sites the share is 5-21%, and 33% for vic's few small buildings (session 21)
WARN_GROUNDED_FRACTION = 0.5

default_conf = {
    "enabled": False,
    "cell_m": 2.0,
    "window_m": 100.0,
    "elevated_min_m": 1.5,
}


@dataclass
class TerrainGrid:
    """A terrain height grid over the cloud's XY extent.

    Attributes:
        x0, y0: ENU position (m) of the centre of cell ``[0, 0]``; rows grow with y, columns with x.
        cell_m: cell size (m).
        z: (rows, cols) terrain height (m).
    """

    x0: float
    y0: float
    cell_m: float
    z: np.ndarray

    def height(self, xy: np.ndarray) -> np.ndarray:
        """Bilinear terrain height (N,) at ENU positions ``xy`` (N, 2); clamped at the border."""
        r = (np.asarray(xy[:, 1], float) - self.y0) / self.cell_m
        c = (np.asarray(xy[:, 0], float) - self.x0) / self.cell_m
        return ndimage.map_coordinates(self.z, [r, c], order=1, mode="nearest")


def _check(xyz: np.ndarray, conf: dict) -> None:
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) == 0:
        raise ValueError(f"terrain: expected a non-empty (N, 3) cloud, got shape {xyz.shape}")
    if not np.isfinite(xyz).all():
        raise ValueError(f"terrain: the cloud holds {int((~np.isfinite(xyz)).any(1).sum())} "
                         "non-finite points; drop them before fusion")  # fmt: skip
    if not conf["cell_m"] > 0 or not conf["window_m"] >= conf["cell_m"]:
        raise ConfigError(
            f"terrain: need cell_m > 0 and window_m >= cell_m, got {conf['cell_m']} and "
            f"{conf['window_m']}"
        )


def terrain_model(xyz: np.ndarray, conf: dict | None = None) -> TerrainGrid:
    """The cloud's terrain (see the module doc).

    Args:
        xyz: (N, 3) cloud in ENU metres.
        conf: overrides of ``default_conf`` (``cell_m``, ``window_m`` are read).

    Returns:
        The terrain grid covering the cloud's XY extent.
    """
    conf = merge_conf(default_conf, conf, "terrain")
    xyz = np.asarray(xyz, float)
    _check(xyz, conf)
    cell = float(conf["cell_m"])
    columns = bin_columns(xyz, cell)
    grid = fill_nearest(columns.scatter(columns.median(xyz[:, 2]), np.nan, float))
    k = int(np.ceil(conf["window_m"] / cell)) | 1  # odd, so the window is centred
    ground = ndimage.grey_opening(grid, size=(k, k), mode="nearest")
    return TerrainGrid(columns.x0 + cell / 2, columns.y0 + cell / 2, cell, ground)


def height_above_terrain(xyz: np.ndarray, conf: dict | None = None) -> np.ndarray:
    """(N,) height (m) of each point above the cloud's own terrain (``terrain_model``)."""
    xyz = np.asarray(xyz, float)
    return xyz[:, 2] - terrain_model(xyz, conf).height(xyz[:, :2])


def enforce_elevated_classes(
    cls: np.ndarray, votes: np.ndarray, height_m: np.ndarray, conf: dict | None = None
) -> tuple[np.ndarray, dict]:
    """Tree and building points on the ground take their next class (see the module doc).

    Args:
        cls: (N,) uint8 fused classes (``IGNORE`` = unlabelled).
        votes: (N, NUM_CLASSES) vote counts of the fusion (``fusion.keep_votes``).
        height_m: (N,) heights above the terrain (``height_above_terrain``).
        conf: overrides of ``default_conf`` (``elevated_min_m`` is read).

    Returns:
        ``(cls, stats)``: the new classes (a copy) and per elevated class the counts of the
        points that took another class (``relabelled``) or none (``unlabelled``), and the share
        of its points that were on the ground (``grounded_fraction``; a warning is logged above
        ``WARN_GROUNDED_FRACTION``).
    """
    conf = merge_conf(default_conf, conf, "terrain")
    n = len(cls)
    if votes.shape != (n, len(CLASSES)) or height_m.shape != (n,):
        raise ValueError(f"terrain: cls {cls.shape}, votes {votes.shape} and heights "
                         f"{height_m.shape} must have one row per point and a column per class")  # fmt: skip
    out = cls.copy()
    low = height_m < conf["elevated_min_m"]
    grounded = np.isin(cls, ELEVATED_CLASSES) & low
    v = votes[grounded].astype(np.int64)
    v[:, list(ELEVATED_CLASSES)] = -1  # a grounded point may take any class but these
    best = v.argmax(1)
    new = np.where(v[np.arange(len(best)), best] > 0, best, IGNORE).astype(np.uint8)
    stats = {"elevated_min_m": float(conf["elevated_min_m"]), "num_grounded": int(grounded.sum())}
    for c in ELEVATED_CLASSES:
        was = cls[grounded] == c
        name = CLASSES[c].name
        stats[f"{name}_relabelled"] = int((was & (new != IGNORE)).sum())
        stats[f"{name}_unlabelled"] = int((was & (new == IGNORE)).sum())
        share = float(was.sum() / max(int((cls == c).sum()), 1))
        stats[f"{name}_grounded_fraction"] = share
        if share > WARN_GROUNDED_FRACTION:
            logger.warning(
                "terrain: %.0f%% of the %s points lie within %.1f m of the estimated ground: "
                "a %s wider than terrain.window_m is taken for ground, or the terrain is wrong; "
                "raise window_m above the widest one's narrow side, or turn the rule off",
                100 * share, name, conf["elevated_min_m"], name,
            )  # fmt: skip
    out[grounded] = new
    logger.info("terrain: %d tree or building points lie within %.1f m of the ground: %s",
                stats["num_grounded"], conf["elevated_min_m"], stats)  # fmt: skip
    return out, stats
