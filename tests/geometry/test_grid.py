"""``geometry.grid``: columns against a brute-force binning, point by point."""

from __future__ import annotations

import numpy as np
import pytest

from lightsout.geometry.grid import bin_columns, fill_nearest


def test_columns_match_a_per_cell_loop():
    rng = np.random.default_rng(3)
    xyz = np.c_[rng.uniform(-7.3, 12.1, (500, 2)), rng.normal(0, 5, 500)]
    xyz[:40, :2] = xyz[40:80, :2]  # stacked points: several heights per cell
    col = bin_columns(xyz, 1.5)
    lo = xyz[:, :2].min(0)
    cells: dict[tuple[int, int], list[int]] = {}
    for i, (x, y, _) in enumerate(xyz):
        cells.setdefault((int((y - lo[1]) // 1.5), int((x - lo[0]) // 1.5)), []).append(i)
    rows, cols = col.shape
    assert (col.x0, col.y0) == (lo[0], lo[1])
    assert rows == 1 + max(r for r, _ in cells) and cols == 1 + max(c for _, c in cells)
    assert sorted(r * cols + c for r, c in cells) == col.cell.tolist()
    medians, tops = col.median(xyz[:, 2]), col.top()
    for m, flat in enumerate(col.cell):
        members = cells[divmod(int(flat), cols)]
        assert col.count[m] == len(members)
        assert sorted(col.order[col.start[m] : col.start[m] + col.count[m]]) == sorted(members)
        assert medians[m] == pytest.approx(np.median(xyz[members, 2]))
        assert xyz[tops[m], 2] == xyz[members, 2].max()
    grid = col.scatter(np.arange(len(col.cell)), -1)
    assert grid.shape == (rows, cols) and (grid >= 0).sum() == len(cells)
    r, c = next(iter(cells))
    assert grid[r, c] == col.cell.tolist().index(r * cols + c)


def test_fill_nearest_and_bad_input():
    g = np.full((5, 7), np.nan)
    g[0, 0], g[4, 6] = 1.0, 2.0
    f = fill_nearest(g)
    assert f[1, 1] == 1.0 and f[3, 5] == 2.0 and np.isfinite(f).all()
    assert np.isnan(g[1, 1])  # a copy
    with pytest.raises(ValueError, match="no filled cell"):
        fill_nearest(np.full((2, 2), np.nan))
    with pytest.raises(ValueError, match="cell_m"):
        bin_columns(np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="non-empty"):
        bin_columns(np.zeros((0, 3)), 1.0)
