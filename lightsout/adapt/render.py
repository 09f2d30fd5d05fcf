"""Render a semantic map into a camera: the class image the map predicts at a pose.

The labelled cloud (every point with its fused class, ``fuse``'s ``labelled/`` map) is rasterised
into a 2.5D grid: per cell the highest point's height and class (the surface a nadir camera
sees). The grid becomes a height-field mesh with one vertex per cell centre, and open3d's
``RaycastingScene`` casts one ray per pixel; the hit's cell gives the pixel's class. Cells without
a labelled point take the nearest cell's height (so the mesh has no holes) and the ``IGNORE``
class (so they label nothing), and rays that miss the grid are ``IGNORE`` too.

``render_labels(raster_scene, camera, R_enu_from_cam, centre)`` is what the night adaptation uses
to label night thermal frames at their tracked poses (``lightsout.adapt.night_set``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from ..geometry.camera import Camera
from ..geometry.grid import bin_columns, fill_nearest
from ..semantic_map import SemanticMap
from ..taxonomy import IGNORE

logger = logging.getLogger(__name__)


@dataclass
class LabelRaster:
    """A 2.5D class grid in the map's ENU frame.

    Attributes:
        x0, y0: ENU of the grid's lower-left corner (cell (0, 0) spans [x0, x0 + cell_m)).
        cell_m: cell size.
        height: (ny, nx) top-surface height per cell (filled from the nearest cell where empty).
        cls: (ny, nx) uint8 class of the highest labelled point per cell, ``IGNORE`` where empty.
    """

    x0: float
    y0: float
    cell_m: float
    height: np.ndarray
    cls: np.ndarray

    def cell_of(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col, inside) of ENU points; row/col are clipped where ``inside`` is False."""
        c = np.floor((np.asarray(x) - self.x0) / self.cell_m).astype(np.int64)
        r = np.floor((np.asarray(y) - self.y0) / self.cell_m).astype(np.int64)
        ny, nx = self.cls.shape
        inside = (r >= 0) & (r < ny) & (c >= 0) & (c < nx)
        return np.clip(r, 0, ny - 1), np.clip(c, 0, nx - 1), inside


def label_raster(smap: SemanticMap, cell_m: float = 1.0) -> LabelRaster:
    """Rasterise the labelled points of ``smap`` (class != IGNORE) into a ``LabelRaster``.

    Raises:
        ValueError: ``cell_m`` is not positive, or the map has no labelled point.
    """
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0, got {cell_m}")
    keep = smap.cls != IGNORE
    if not keep.any():
        raise ValueError(f"the map has no labelled point ({len(smap)} points, all unlabelled)")
    xyz, cls = smap.xyz[keep], smap.cls[keep]
    columns = bin_columns(xyz, cell_m)  # each cell takes its top point's height and class
    top = columns.top()
    height = fill_nearest(columns.scatter(xyz[top, 2], np.nan, float))
    grid_cls = columns.scatter(cls[top], IGNORE, np.uint8)
    return LabelRaster(columns.x0, columns.y0, float(cell_m), height, grid_cls)


class MapRenderer:
    """Ray casting against a ``LabelRaster``'s height field (built once per map)."""

    def __init__(self, raster: LabelRaster):
        self.raster = raster
        ny, nx = raster.height.shape
        if ny < 2 or nx < 2:
            raise ValueError(f"the label grid is {ny}x{nx} cells; a height field needs 2x2")
        yy, xx = np.mgrid[0:ny, 0:nx]
        verts = np.stack(
            [
                raster.x0 + (xx + 0.5) * raster.cell_m,
                raster.y0 + (yy + 0.5) * raster.cell_m,
                raster.height,
            ],
            -1,
        ).reshape(-1, 3)
        i = (yy[:-1, :-1] * nx + xx[:-1, :-1]).ravel()
        tris = np.concatenate(
            [np.stack([i, i + 1, i + nx + 1], 1), np.stack([i, i + nx + 1, i + nx], 1)]
        )
        mesh = o3d.t.geometry.TriangleMesh()
        mesh.vertex.positions = o3d.core.Tensor(verts.astype(np.float32))
        mesh.triangle.indices = o3d.core.Tensor(tris.astype(np.uint32))
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=0)
        self.scene.add_triangles(mesh)
        self._rays: dict[tuple, np.ndarray] = {}

    def render(self, camera: Camera, R_enu_from_cam: np.ndarray, centre: np.ndarray) -> np.ndarray:
        """(H, W) uint8 class image of the map seen by ``camera`` at (``R_enu_from_cam``, ``centre``).

        Pixels whose ray misses the grid, or hits a cell without a labelled point, are ``IGNORE``.
        """
        R = np.asarray(R_enu_from_cam, np.float64)
        C = np.asarray(centre, np.float64).reshape(3)
        if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.all(np.isfinite(C)):
            raise ValueError("render: the pose must be a finite (3, 3) rotation and (3,) centre")
        key = (camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy,
               tuple(np.ravel(camera.dist)))  # fmt: skip
        if key not in self._rays:
            self._rays[key] = camera.pixel_rays().reshape(-1, 3)
        d = self._rays[key] @ R.T
        rays = np.concatenate([np.broadcast_to(C, d.shape), d], 1).astype(np.float32)
        t = self.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t)
        p = C + d * np.where(hit, t, 0.0)[:, None]
        r, c, inside = self.raster.cell_of(p[:, 0], p[:, 1])
        out = np.where(hit & inside, self.raster.cls[r, c], IGNORE).astype(np.uint8)
        return out.reshape(camera.height, camera.width)
