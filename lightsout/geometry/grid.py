"""Points binned into square columns of the XY plane, the 2.5D view of a nadir-mapped cloud.

``bin_columns`` sorts a cloud by cell, then by height, once; a caller then reads what it needs
per occupied cell: its lowest or highest point, its median height, its count. ``fill_nearest``
gives every empty cell of a grid the value of its nearest filled cell. The terrain model of the
class-height rule (``mapping.terrain``) and the map renderer of the night adaptation
(``adapt.render``) both grid a cloud this way.

Cell ``(row, col)`` spans ``[x0 + col * cell_m, x0 + (col + 1) * cell_m)`` in x and likewise in
y from ``y0``; ``(x0, y0)`` is the cloud's minimum corner, so every point falls in a cell.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class Columns:
    """A cloud's points grouped by XY cell, each group sorted by height (lowest first)."""

    x0: float  # the grid's minimum corner (m)
    y0: float
    cell_m: float
    shape: tuple[int, int]  # (rows, cols): y, then x
    order: np.ndarray  # (N,) point indices, by flat cell index, then by height
    cell: np.ndarray  # (M,) flat index (row * cols + col) of each occupied cell, ascending
    start: np.ndarray  # (M,) where each occupied cell's points begin in ``order``
    count: np.ndarray  # (M,) how many points it holds

    def top(self) -> np.ndarray:
        """(M,) the index of each occupied cell's highest point (the last of its ties)."""
        return self.order[self.start + self.count - 1]

    def median(self, z: np.ndarray) -> np.ndarray:
        """(M,) each occupied cell's median of ``z`` (the mean of the middle two for even counts),
        ``z`` being the heights the columns were sorted by."""
        z_s = np.asarray(z)[self.order]
        return 0.5 * (z_s[self.start + (self.count - 1) // 2] + z_s[self.start + self.count // 2])

    def scatter(self, values: np.ndarray, fill: float | int, dtype=None) -> np.ndarray:
        """A (rows, cols) grid holding ``values`` (M,) in the occupied cells and ``fill`` elsewhere."""
        values = np.asarray(values)
        grid = np.full(self.shape[0] * self.shape[1], fill, dtype or values.dtype)
        grid[self.cell] = values
        return grid.reshape(self.shape)


def bin_columns(xyz: np.ndarray, cell_m: float) -> Columns:
    """Group an (N, 3) cloud (N >= 1, finite) into ``cell_m`` columns.

    Raises:
        ValueError: ``cell_m`` is not positive, or the cloud is empty or not (N, 3).
    """
    if not cell_m > 0:
        raise ValueError(f"cell_m must be > 0, got {cell_m}")
    xyz = np.asarray(xyz, float)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) == 0:
        raise ValueError(f"expected a non-empty (N, 3) cloud, got shape {xyz.shape}")
    lo = xyz[:, :2].min(0)
    ij = np.floor((xyz[:, :2] - lo) / cell_m).astype(np.int64)  # (col, row)
    cols, rows = ij.max(0) + 1
    flat = ij[:, 1] * cols + ij[:, 0]
    order = np.lexsort((xyz[:, 2], flat))  # by cell, then by height
    flat_s = flat[order]
    start = np.flatnonzero(np.r_[True, flat_s[1:] != flat_s[:-1]])
    count = np.diff(np.r_[start, len(flat_s)])
    return Columns(
        float(lo[0]), float(lo[1]), float(cell_m), (int(rows), int(cols)), order,
        flat_s[start], start, count,
    )  # fmt: skip


def fill_nearest(grid: np.ndarray) -> np.ndarray:
    """A copy of a 2D float grid whose NaN cells take the value of their nearest finite cell
    (Euclidean distance in cells). Raises ValueError for a grid with no finite cell."""
    empty = ~np.isfinite(grid)
    if not empty.any():
        return grid.copy()
    if empty.all():
        raise ValueError("the grid has no filled cell to fill from")
    idx = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
    return grid[tuple(idx)]
