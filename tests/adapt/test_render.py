"""The map renderer against hand-worked geometry and against the twin's own ray caster."""

from __future__ import annotations

import numpy as np
import pytest

from lightsout.adapt.render import MapRenderer, label_raster
from lightsout.flight import read_flight
from lightsout.geometry.camera import Camera
from lightsout.geometry.geodesy import LocalFrame
from lightsout.semantic_map import SemanticMap
from lightsout.taxonomy import IGNORE, LOW_VEGETATION, WATER

NADIR = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])  # columns: cam x -> E, y -> S, z -> down
FRAME = LocalFrame(-35.0, 149.0, 600.0)


def _plane(step=0.5, half=60.0):
    g = np.arange(-half, half + step / 2, step)
    x, y = np.meshgrid(g, g)
    xyz = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    cls = np.where(xyz[:, 0] < 0, WATER, LOW_VEGETATION).astype(np.uint8)
    return SemanticMap(xyz, cls, FRAME)


def test_boundary_lands_where_the_pinhole_puts_it():
    cam = Camera("t", 200, 160, 300.0, 300.0, 99.5, 79.5, modality="thermal")
    r = MapRenderer(label_raster(_plane(), cell_m=0.5))
    for cx_m, h in ((3.0, 40.0), (-4.0, 60.0)):
        lab = r.render(cam, NADIR, np.array([cx_m, 1.0, h]))
        u_boundary = cam.cx - cam.fx * cx_m / h  # pixel column over x = 0
        row = lab[80]
        water = np.nonzero(row == WATER)[0]
        grass = np.nonzero(row == LOW_VEGETATION)[0]
        assert water.max() < grass.min()  # water west of the boundary, grass east
        # the boundary is quantised by the 0.5 m cells: 0.5 m at h metres is fx * 0.5 / h pixels
        assert abs((water.max() + grass.min()) / 2 - u_boundary) <= cam.fx * 0.5 / h + 1


def test_outside_the_map_and_unlabelled_cells_are_ignore():
    m = _plane(half=10.0)
    m.cls[(np.abs(m.xyz[:, 0] - 5) < 2) & (np.abs(m.xyz[:, 1]) < 2)] = IGNORE
    cam = Camera("t", 200, 160, 100.0, 100.0, 99.5, 79.5, modality="thermal")
    lab = MapRenderer(label_raster(m, 0.5)).render(cam, NADIR, np.array([0.0, 0.0, 50.0]))
    # 20 m of map at 50 m with f = 100 px is 40 px wide: the rest of the frame is off the map
    assert (lab[:, :40] == IGNORE).all() and (lab[:, -40:] == IGNORE).all()
    assert (lab[80, 100:140] != IGNORE).sum() > 0
    u = int(round(99.5 + 100 * 5 / 50))  # the unlabelled hole at x = 5 m
    assert lab[80, u] == IGNORE


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="cell_m"):
        label_raster(_plane(), cell_m=0.0)
    m = _plane(half=5.0)
    m.cls[:] = IGNORE
    with pytest.raises(ValueError, match="no labelled point"):
        label_raster(m)
    r = MapRenderer(label_raster(_plane(half=5.0)))
    cam = Camera("t", 20, 16, 10.0, 10.0, 9.5, 7.5, modality="thermal")
    with pytest.raises(ValueError, match="finite"):
        r.render(cam, NADIR, np.array([0.0, np.nan, 50.0]))


def test_renders_the_twins_true_labels_from_its_true_surface(tiny_site):
    """The twin's own ray caster made the true labels; our height field of its true top surface,
    rendered at the true poses, must agree with them, and must disagree when the pose is off."""
    from lightsout.twin import sample_surface_points

    fl = read_flight(tiny_site / "flights" / "night")
    xyz, cls = sample_surface_points(tiny_site, spacing_m=0.25)
    r = MapRenderer(label_raster(SemanticMap(xyz, cls, fl.frame), cell_m=0.5))
    truth = fl.truth.iloc[:: max(1, len(fl.truth) // 4)].reset_index(drop=True)
    R, C = fl.camera_pose("thermal", truth)
    cam = fl.cameras["thermal"]
    import cv2

    agree, shifted = [], []
    for i, fid in enumerate(truth.frame_id):
        t = cv2.imread(str(fl.truth_path("labels", "thermal", fid)), cv2.IMREAD_UNCHANGED)
        for off, acc in ((0.0, agree), (6.0, shifted)):
            lab = r.render(cam, R[i], C[i] + np.array([off, 0.0, 0.0]))
            keep = (lab != IGNORE) & (t != IGNORE)
            assert keep.mean() > 0.8
            acc.append(float(np.mean(lab[keep] == t[keep])))
    assert min(agree) > 0.9, agree
    assert np.mean(shifted) < np.mean(agree) - 0.1, (agree, shifted)
