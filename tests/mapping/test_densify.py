"""The CPU 2.5D plane sweep against the analytic textured scene (true heights known)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from mapping_scene import ROOF, raycast_image, scene_points

from lightsout.config import ConfigError
from lightsout.geometry.camera import Camera
from lightsout.geometry.rotations import R_enu_from_cv_dji
from lightsout.mapping.densify import DensifyError, ImageView, densify, write_ply


@pytest.fixture(scope="module")
def textured_views():
    cam = Camera("t", 320, 240, 260.0, 260.0, 159.5, 119.5, dist=(-0.02, 0.0, 0.0, 0.0, 0.0))
    rng = np.random.default_rng(0)
    views = []
    for i in range(6):
        C = np.array([rng.uniform(12, 28), rng.uniform(12, 28), rng.uniform(45, 55)])
        R = R_enu_from_cv_dji(rng.uniform(0, 360), -90 + rng.uniform(-5, 5), rng.uniform(-3, 3))
        views.append(ImageView(f"v{i}", cam, R, C, raycast_image(cam, R, C)[0]))
    return views


def true_height(xyz):
    x0, x1, y0, y1, h = ROOF
    roof = (xyz[:, 0] > x0) & (xyz[:, 0] < x1) & (xyz[:, 1] > y0) & (xyz[:, 1] < y1)
    return np.where(roof, h, 0.0)


def test_recovers_heights(textured_views, tmp_path):
    xyz, rgb, st = densify(textured_views, scene_points(2.0), {"cell_m": 1.0, "dz_m": 0.2})
    assert st["method"] == "plane_sweep" and st["kept"] == len(xyz) > 0.8 * st["cells"]
    err = np.abs(xyz[:, 2] - true_height(xyz))
    assert np.median(err) < 0.1 and np.percentile(err, 90) < 0.3
    assert rgb.shape == (len(xyz), 3) and rgb.dtype == np.uint8
    write_ply(tmp_path / "d.ply", xyz, rgb)
    back = np.asarray(o3d.io.read_point_cloud(str(tmp_path / "d.ply")).points)
    np.testing.assert_allclose(back, xyz)


def test_textureless_cells_are_dropped_and_counted(textured_views):
    flat = [
        ImageView(v.name, v.camera, v.R_world_from_cam, v.centre, np.full_like(v.image, 128))
        for v in textured_views
    ]
    xyz, _, st = densify(flat, scene_points(2.0), {"cell_m": 2.0, "dz_m": 0.5})
    assert len(xyz) == 0 and st["low_texture"] > 0.8 * st["cells"]


def test_bad_input(textured_views):
    with pytest.raises(DensifyError, match="no views"):
        densify([], scene_points(2.0))
    with pytest.raises(DensifyError, match="sparse points"):
        densify(textured_views, np.zeros((3, 3)))
    with pytest.raises(ConfigError):
        densify(textured_views, scene_points(2.0), {"method": "mvs"})


def test_fill_gaps_takes_the_nearest_kept_cell_within_reach():
    from scipy.spatial import cKDTree

    from lightsout.mapping.densify import _fill_gaps

    rng = np.random.default_rng(3)
    cell, nx, ny, lo = 0.5, 40, 30, np.array([10.0, -5.0])
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny))
    keep = rng.random((ny, nx)) < 0.3
    keep[10:20, 15:30] = False  # a large hole: its middle is out of reach
    xyz = np.stack(
        [
            lo[0] + (gx[keep] + 0.5) * cell,
            lo[1] + (gy[keep] + 0.5) * cell,
            rng.normal(0, 1, keep.sum()),
        ],
        1,
    )
    rgb = rng.integers(0, 255, (len(xyz), 3)).astype(np.uint8)
    pts, col = _fill_gaps(xyz, rgb, lo, cell, nx, ny, fill_m=2.0)
    # an independent reference: every empty cell centre within 2 m of a kept one, its nearest kept
    centres = np.stack([lo[0] + (gx[~keep] + 0.5) * cell, lo[1] + (gy[~keep] + 0.5) * cell], 1)
    d, _ = cKDTree(xyz[:, :2]).query(centres)
    want = d <= 2.0 + 1e-9
    assert len(pts) == want.sum() and 0 < len(pts) < (~keep).sum()
    got = {tuple(np.round(p[:2], 6)): (p[2], tuple(c)) for p, c in zip(pts, col, strict=True)}
    for c, dist in zip(centres[want], d[want], strict=True):
        z, colour = got[tuple(np.round(c, 6))]
        # the nearest kept cell, or one equally near (ties)
        near = np.flatnonzero(np.abs(np.hypot(*(xyz[:, :2] - c).T) - dist) < 1e-9)
        assert any(z == xyz[n, 2] and colour == tuple(rgb[n]) for n in near)
    assert not set(got) & {tuple(np.round(p, 6)) for p in xyz[:, :2]}  # kept cells untouched


def test_fill_is_counted_and_off_by_default(textured_views):
    conf = {"cell_m": 1.0, "dz_m": 0.2, "min_texture": 12.0}
    xyz0, _, st0 = densify(textured_views, scene_points(2.0), conf)
    xyz1, _, st1 = densify(textured_views, scene_points(2.0), {**conf, "fill_m": 3.0})
    assert st0["filled"] == 0 and st0["kept"] == len(xyz0)
    assert st1["kept"] == st0["kept"] and st1["filled"] == len(xyz1) - len(xyz0) > 0
    assert len(np.unique(np.round(xyz1[:, :2], 6), axis=0)) == len(xyz1)  # one point per cell


def test_patch_grid_matches_projecting_every_sample():
    """The affine patch sampling against the exact projection of each sample (``_project``):
    a tilted H20T wide camera with its distortion, patches across the whole image."""
    import torch

    from lightsout.geometry.camera import camera_preset
    from lightsout.mapping.densify import _patch_grid, _project

    cam = camera_preset("h20t_wide").scaled(0.25)
    C = np.array([3.0, -2.0, 120.0])
    R = R_enu_from_cv_dji(35.0, -85.0, 2.0)  # 5 deg off nadir, rolled 2 deg
    view = ImageView("v", cam, R, C, np.zeros((cam.height, cam.width, 3), np.uint8))
    rng = np.random.default_rng(1)
    n, D, r, step = 200, 7, 2, 0.2
    X, Y = rng.uniform(-110, 110, n), rng.uniform(-85, 85, n)  # the footprint and beyond it
    Z = rng.uniform(-5, 30, (n, D))
    base = np.empty((n, D, 3, 3), np.float32)
    base[..., 0] = X[:, None, None] + np.array([0.0, step, 0.0])
    base[..., 1] = Y[:, None, None] + np.array([0.0, 0.0, step])
    base[..., 2] = Z[:, :, None]
    grid, valid = _patch_grid(view, torch.from_numpy(base), r)
    o = np.arange(-r, r + 1) * step
    OX, OY = np.meshgrid(o, o, indexing="xy")  # sample j * (2r + 1) + i: x offset o[i]
    P = np.empty((n, D, OX.size, 3), np.float32)
    P[..., 0] = X[:, None, None] + OX.reshape(1, 1, -1)
    P[..., 1] = Y[:, None, None] + OY.reshape(1, 1, -1)
    P[..., 2] = Z[:, :, None]
    exact, ok = _project(view, torch.from_numpy(P))  # (n, D, S, 2)
    exact = exact.permute(2, 0, 1, 3).reshape(OX.size, n * D, 2)
    px = torch.tensor([(cam.width - 1) / 2, (cam.height - 1) / 2])
    assert 0.2 < valid.float().mean() < 0.9  # both inside and outside the image are exercised
    inside = valid.reshape(-1)
    err_px = ((grid - exact) * px).abs()[:, inside].max()
    assert err_px < 0.005, err_px  # 0.0033 px at the worst corner
    torch.testing.assert_close(valid, ok.all(-1))
