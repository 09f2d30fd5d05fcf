"""The vectorised label fusion against a straightforward per-point reference (dict z-buffer).

The scene is built so that float32 and float64 arithmetic cannot disagree: nadir views whose
centres sit on whole metres, a ground on a 0.5 m grid (1 m pixels) and a roof on a 0.25 m grid
(0.5 m pixels), every point a quarter pixel from the nearest pixel border and all depths far from
the z-buffer's tolerance edge. So the fast code must reproduce the reference exactly: the same
votes, visibility counts and classes, including the occluded ground under and beside the roof,
ties, IGNORE pixels and points outside every image.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from lightsout.geometry.camera import Camera
from lightsout.mapping.fusion import NUM_CLASSES, LabelledView, default_conf, fuse_labels
from lightsout.taxonomy import IGNORE

CAM = Camera("ref", 64, 48, 40.0, 40.0, 31.5, 23.5)  # 1 m pixels at 40 m depth, 0.5 m at 20 m
NADIR = np.diag([1.0, -1.0, -1.0])  # cv camera axes in ENU: x east, y south, z down
CAM_HEIGHT = 40.0
ROOF = (14.0, 22.0, 14.0, 22.0, 20.0)  # xmin, xmax, ymin, ymax, height


def scene() -> np.ndarray:
    g = np.arange(0.25, 40.0, 0.5)
    X, Y = np.meshgrid(g, g, indexing="ij")
    ground = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    x0, x1, y0, y1, h = ROOF
    RX, RY = np.meshgrid(np.arange(x0 + 0.125, x1, 0.25), np.arange(y0 + 0.125, y1, 0.25))
    roof = np.stack([RX.ravel(), RY.ravel(), np.full(RX.size, h)], 1)
    far = ground[:200] + [200.0, 0.0, 0.0]  # outside every view: must stay unlabelled
    return np.concatenate([ground, roof, far])


def views(seed: int = 0) -> list[LabelledView]:
    rng = np.random.default_rng(seed)
    centres = [(20, 20), (10, 12), (30, 28), (5, 35), (38, 4), (20, 45), (18, 26)]
    out = []
    for i, (x, y) in enumerate(centres):
        # random labels per pixel, 10 % IGNORE: plenty of disagreement and ties between views
        lab = rng.integers(0, NUM_CLASSES, (CAM.height, CAM.width)).astype(np.uint8)
        lab[rng.random(lab.shape) < 0.1] = IGNORE
        out.append(LabelledView(f"v{i}", CAM, NADIR, np.array([x, y, CAM_HEIGHT], float), lab))
    return out


def reference_fusion(xyz: np.ndarray, views: list[LabelledView], conf: dict):
    """Per view, per point: project (float64), keep the nearest depth per coarse cell in a dict,
    then let each point vote if its depth is within the tolerance of the nearest depth of the
    cells within ``zbuffer_dilate`` of its own. Majority vote, ties to the lower class id.

    Returns:
        ``(cls, votes, visible, num_occluded)``: the last counts the (point, view) pairs that
        land in the image but fail the depth test.
    """
    s, r = conf["zbuffer_downscale"], conf["zbuffer_dilate"]
    votes = np.zeros((len(xyz), NUM_CLASSES), np.int64)
    visible = np.zeros(len(xyz), np.int64)
    num_occluded = 0
    for view in views:
        cam, lab = view.camera, view.labels
        projected = []  # (point, u, v, cell, depth)
        zbuf: dict[tuple[int, int], float] = {}
        for i, X in enumerate(xyz):
            xc, yc, z = view.R_world_from_cam.T @ (X - view.centre)
            if z <= conf["near_m"]:
                continue
            u = math.floor(cam.fx * xc / z + cam.cx + 0.5)
            v = math.floor(cam.fy * yc / z + cam.cy + 0.5)
            if not (0 <= u < cam.width and 0 <= v < cam.height):
                continue
            cell = (v // s, u // s)
            zbuf[cell] = min(zbuf.get(cell, math.inf), z)
            projected.append((i, u, v, cell, z))
        for i, u, v, (cv, cu), z in projected:
            nearest = min(
                zbuf.get((cv + dv, cu + du), math.inf)
                for dv, du in itertools.product(range(-r, r + 1), repeat=2)
            )
            if z <= nearest + conf["depth_tolerance_m"] + conf["depth_tolerance_rel"] * z:
                visible[i] += 1
                if lab[v, u] != IGNORE:
                    votes[i, lab[v, u]] += 1
            else:
                num_occluded += 1
    cls = np.full(len(xyz), IGNORE, np.uint8)
    for i in range(len(xyz)):
        if votes[i].sum() > 0:
            best = max(votes[i])
            cls[i] = min(c for c in range(NUM_CLASSES) if votes[i, c] == best)
    return cls, votes, visible, num_occluded


@pytest.mark.parametrize(
    "conf",
    [
        {},
        # small chunks and tiles: many candidate ranges per chunk, ranges split across chunks
        {"chunk_points": 700, "tile_size_m": 3.0},
        {"zbuffer_downscale": 1, "zbuffer_dilate": 0},
        {"zbuffer_downscale": 3, "zbuffer_dilate": 2, "depth_tolerance_m": 1.0},
    ],
)
def test_fast_fusion_equals_reference(conf):
    xyz, vs = scene(), views()
    full = {**default_conf, **conf}
    ref_cls, ref_votes, ref_visible, num_occluded = reference_fusion(xyz, vs, full)
    res = fuse_labels(xyz, vs, conf, progress=False)
    np.testing.assert_array_equal(res.votes, ref_votes)
    np.testing.assert_array_equal(res.num_visible, ref_visible)
    np.testing.assert_array_equal(res.cls, ref_cls)
    assert res.stats["num_unlabelled"] == int((ref_cls == IGNORE).sum())
    # the case exercises what it claims: occlusion, ties, unlabelled points
    assert num_occluded > 500
    # the ground straight under the roof's middle is hidden from the view above it
    below = (xyz[:, 2] == 0) & (np.abs(xyz[:, 0] - 18) < 1) & (np.abs(xyz[:, 1] - 18) < 1)
    alone = fuse_labels(xyz, vs[:1], conf, progress=False)
    assert below.sum() == 16 and not alone.num_visible[below].any()
    assert alone.num_visible[xyz[:, 2] == ROOF[4]].all()
    top2 = np.sort(ref_votes, 1)[:, -2:]
    assert ((top2[:, 0] == top2[:, 1]) & (top2[:, 1] > 0)).sum() > 100  # ties
    assert (ref_cls == IGNORE).sum() >= 200
