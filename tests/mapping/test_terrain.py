"""The cloud's terrain and the class-height rule (lightsout.mapping.terrain)."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from mapping_scene import ROOF, make_views, raycast_labels, scene_points, true_class
from scipy.spatial import cKDTree

from lightsout.config import ConfigError
from lightsout.geometry.geodesy import LocalFrame
from lightsout.mapping.fuse import main as fuse_main
from lightsout.mapping.fusion import LabelledView
from lightsout.mapping.terrain import (
    enforce_elevated_classes,
    height_above_terrain,
    terrain_model,
)
from lightsout.semantic_map import read_map
from lightsout.taxonomy import BUILDING, IGNORE, IMPERVIOUS, LOW_VEGETATION, PERVIOUS, TREE

FRAME = LocalFrame(47.0, 8.0, 400.0)


SLOPE = np.array([0.02, -0.01])  # ground gradient (m/m), |SLOPE| = 0.022


def plane(xy: np.ndarray, slope: np.ndarray = SLOPE) -> np.ndarray:
    return 5.0 + xy @ slope


def town(seed: int = 0, slope: np.ndarray = SLOPE) -> tuple[np.ndarray, np.ndarray]:
    """A 0.5 m grid of top-surface points over 300 m of sloped ground with buildings up to 60 m
    wide and round crowns, and each point's true height above the ground."""
    rng = np.random.default_rng(seed)
    g = np.arange(0.0, 300.0, 0.5)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    above = np.zeros(len(xy))
    for _ in range(8):  # buildings: axis-aligned boxes 10-60 m a side, 4-30 m tall
        c, (w, l) = rng.uniform(30, 270, 2), rng.uniform(10, 60, 2)
        inside = (np.abs(xy[:, 0] - c[0]) < w / 2) & (np.abs(xy[:, 1] - c[1]) < l / 2)
        above[inside] = np.maximum(above[inside], rng.uniform(4, 30))
    for _ in range(60):  # tree crowns: domes 2-6 m in radius, 4-15 m tall
        c, r, h = rng.uniform(0, 300, 2), rng.uniform(2, 6), rng.uniform(4, 15)
        d2 = ((xy - c) ** 2).sum(1) / r**2
        inside = d2 < 1
        above[inside] = np.maximum(above[inside], h * np.sqrt(1 - d2[inside]))
    return np.column_stack([xy, plane(xy, slope) + above]), above


def clear_ground(xyz: np.ndarray, above: np.ndarray) -> np.ndarray:
    """Ground points more than two 2 m cells from anything standing on the ground."""
    d = cKDTree(xyz[above > 0, :2]).query(xyz[:, :2])[0]
    return (above == 0) & (d > 4.5)


class TestTerrainModel:
    def test_flat_ground_under_buildings_and_crowns(self):
        xyz, above = town(slope=np.zeros(2))
        h = height_above_terrain(xyz, {"window_m": 70.0})
        np.testing.assert_allclose(h, above, atol=1e-9)

    def test_sloped_ground(self):
        xyz, above = town()
        h = height_above_terrain(xyz, {"window_m": 70.0})
        interior = np.all((xyz[:, :2] > 40) & (xyz[:, :2] < 260), axis=1)
        clear = clear_ground(xyz, above)
        # the 2 m cell's median sits 0.25 m from its centre along the slope: 0.006 m
        np.testing.assert_allclose(h[interior & clear], 0.0, atol=0.01)
        # under an object (and beside it, by the interpolation) the terrain comes out between
        # the true ground and the lowest ground around the object, so heights are off by at most
        # the slope times the object's extent (a 60 m building's diagonal, 85 m); within half a
        # window of the border it comes out lower
        bound = np.linalg.norm(SLOPE) * 85 + 0.01
        assert np.all(np.abs(h - above)[interior] < bound)
        assert np.all(h[~interior] > above[~interior] - bound)

    def test_curved_ground_is_never_overestimated(self):
        g = np.arange(0.0, 200.0, 0.5)
        xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
        z = 3.0 * np.sin(xy[:, 0] / 25.0) * np.cos(xy[:, 1] / 30.0)  # hills 80-95 m across
        h = height_above_terrain(np.column_stack([xy, z]), {"window_m": 40.0})
        # the cell median sits 0.25 m from the cell centre, on slopes up to 0.12: 0.03 m; beyond
        # the outer cell centres the terrain is held at the border cell's height
        inner = np.all((xy > 2) & (xy < 198), axis=1)
        assert h[inner].min() > -0.035
        assert np.percentile(h, 99) > 0.3  # the hill tops do come out lower: what the doc says

    def test_grid_and_shapes(self):
        xyz, _ = town()
        t = terrain_model(xyz, {"cell_m": 4.0, "window_m": 70.0})
        assert t.cell_m == 4.0 and t.z.shape == (75, 75)
        assert t.height(xyz[:10, :2]).shape == (10,)

    def test_empty_cells_take_their_neighbours(self):
        xyz, above = town()
        hole = np.hypot(xyz[:, 0] - 150, xyz[:, 1] - 150) < 15  # no points at all here
        h = height_above_terrain(xyz[~hole], {"window_m": 70.0})
        interior = np.all((xyz[~hole, :2] > 40) & (xyz[~hole, :2] < 260), axis=1)
        # the filled hole is off by up to the slope times its width, and through the opening it
        # reaches half a window around it
        clear = clear_ground(xyz[~hole], above[~hole])
        assert np.all(np.abs(h[interior & clear]) < np.linalg.norm(SLOPE) * 30)
        far = np.hypot(xyz[~hole, 0] - 150, xyz[~hole, 1] - 150) > 15 + 35 + 2
        np.testing.assert_allclose(h[interior & clear & far], 0.0, atol=0.01)

    def test_bad_input(self):
        xyz, _ = town()
        with pytest.raises(ValueError, match="non-finite"):
            terrain_model(np.vstack([xyz[:5], [np.nan, 0, 0]]))
        with pytest.raises(ValueError, match="non-empty"):
            terrain_model(np.zeros((0, 3)))
        with pytest.raises(ConfigError, match="window_m >= cell_m"):
            terrain_model(xyz, {"cell_m": 5.0, "window_m": 2.0})
        with pytest.raises(ConfigError):
            terrain_model(xyz, {"window": 50.0})  # unknown key


class TestEnforceElevatedClasses:
    def test_grounded_points_take_their_best_other_class(self):
        cls = np.array([TREE, TREE, TREE, BUILDING, LOW_VEGETATION, IGNORE, BUILDING], np.uint8)
        votes = np.zeros((7, 8), np.int32)
        votes[0, [TREE, LOW_VEGETATION, PERVIOUS]] = [5, 2, 1]  # on the ground: lawn
        votes[1, TREE] = 4  # on the ground, nothing else seen: unlabelled
        votes[2, [TREE, LOW_VEGETATION]] = [5, 4]  # a crown: stays
        votes[3, [BUILDING, TREE, IMPERVIOUS]] = [3, 2, 1]  # grounded: not the other elevated one
        votes[4, LOW_VEGETATION] = 3  # a ground class on the ground: untouched
        votes[6, [BUILDING, IMPERVIOUS]] = [6, 1]  # a roof: stays
        height = np.array([0.2, -0.1, 6.0, 0.5, 0.0, 0.0, 12.0])
        out, stats = enforce_elevated_classes(cls, votes, height)
        np.testing.assert_array_equal(
            out, [LOW_VEGETATION, IGNORE, TREE, IMPERVIOUS, LOW_VEGETATION, IGNORE, BUILDING]
        )
        assert stats["num_grounded"] == 3
        assert stats["tree_relabelled"] == 1 and stats["tree_unlabelled"] == 1
        assert stats["building_relabelled"] == 1 and stats["building_unlabelled"] == 0
        assert cls[0] == TREE  # the input is not modified

    def test_threshold(self):
        cls = np.full(3, TREE, np.uint8)
        votes = np.zeros((3, 8), np.int32)
        votes[:, [TREE, PERVIOUS]] = [3, 1]
        out, _ = enforce_elevated_classes(
            cls, votes, np.array([1.0, 2.0, 3.0]), {"elevated_min_m": 2.5}
        )
        np.testing.assert_array_equal(out, [PERVIOUS, PERVIOUS, TREE])

    def test_a_building_wider_than_the_window_is_reported(self, caplog):
        """A 150 m roof under a 100 m opening is taken for ground: every point of it is grounded,
        and the log says which key to raise; a 200 m window leaves it a building."""
        g = np.arange(0.0, 300.0, 1.0)
        xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
        roof = np.all(np.abs(xy - 150) < 75, axis=1)
        xyz = np.column_stack([xy, np.where(roof, 12.0, 0.0)])
        cls = np.where(roof, BUILDING, IMPERVIOUS).astype(np.uint8)
        votes = np.zeros((len(xyz), 8), np.int32)
        votes[np.arange(len(xyz)), cls] = 3
        votes[:, IMPERVIOUS] += 1
        for window, too_narrow in ((100.0, True), (200.0, False)):
            caplog.clear()
            h = height_above_terrain(xyz, {"window_m": window})
            out, stats = enforce_elevated_classes(cls, votes, h)
            share = stats["building_grounded_fraction"]
            # too narrow: all but the rim, where the bilinear read mixes in the ground beside the roof
            assert share > 0.95 if too_narrow else share == 0
            warned = [r for r in caplog.records if "terrain.window_m" in r.getMessage()]
            assert len(warned) == too_narrow
            assert (out[roof] == BUILDING).mean() == pytest.approx(1 - share)

    def test_bad_input(self):
        with pytest.raises(ValueError, match="one row per point"):
            enforce_elevated_classes(np.zeros(3, np.uint8), np.zeros((2, 8)), np.zeros(3))


def test_fuse_step_takes_shadowed_ground_back_from_the_roof(tmp_path):
    """The scene's roof 'casts a shadow' 2 m deep north of it that four of six views label as
    building; with the rule, the ground under it takes the class the other two views saw."""
    xyz = scene_points(0.25)
    x0, x1, y0, y1, h = ROOF
    ground = xyz[:, 2] < 1
    band = (
        ground
        & (xyz[:, 0] > x0)
        & (xyz[:, 0] < x1)
        & (xyz[:, 1] > y1 + 0.3)
        & (xyz[:, 1] < y1 + 2.3)
    )
    views = []
    for i, v in enumerate(make_views(6, seed=1)):
        lab = raycast_labels(v.camera, v.R_world_from_cam, v.centre)
        if i < 4:
            uv, ok = v.camera.project((xyz[band] - v.centre) @ v.R_world_from_cam)
            px = np.round(uv[ok]).astype(int)
            lab[px[:, 1], px[:, 0]] = BUILDING
        views.append(LabelledView(v.name, v.camera, v.R_world_from_cam, v.centre, lab))
    conf = {"prune": {"voxel_size_m": 0.5}, "terrain": {"window_m": 30.0}}
    plain = read_map(fuse_main(conf, xyz, None, views, FRAME, tmp_path / "plain") / "labelled").cls
    assert (plain[band] == BUILDING).mean() > 0.9  # the majority vote keeps the shadow
    out = fuse_main({**conf, "terrain": {"enabled": True, "window_m": 30.0}}, xyz, None, views,
                    FRAME, tmp_path / "rule")  # fmt: skip
    fixed = read_map(out / "labelled").cls
    truth = true_class(xyz)
    seen = fixed[band] != IGNORE
    # the roof hides part of the band from the two right views; those points stay unlabelled
    assert seen.mean() > 0.5
    assert (fixed[band][seen] == truth[band][seen]).mean() > 0.97  # two votes at x = 20 may split
    assert not (ground & (fixed == BUILDING)).any()
    roof = truth == BUILDING
    np.testing.assert_array_equal(fixed[roof], plain[roof])  # the roof keeps its class
    other = plain != BUILDING  # points the vote did not make a building keep their class
    np.testing.assert_array_equal(fixed[other], plain[other])
    stats = yaml.safe_load((out / "fusion.yaml").read_text())["fusion"]
    t = stats["terrain"]
    assert t["building_relabelled"] + t["building_unlabelled"] == int(
        (ground & (plain == BUILDING)).sum()
    )
    assert stats["num_unlabelled"] == int((fixed == IGNORE).sum())
