"""End to end on a small COLMAP model written to disk: known poses come back, labels fuse, map files open."""

from __future__ import annotations

import cv2
import laspy
import numpy as np
import pytest
import yaml
from mapping_scene import make_views, scene_points, true_class

from lightsout.geometry.camera import Camera
from lightsout.geometry.geodesy import LocalFrame
from lightsout.mapping.colmap_io import (
    ColmapModelError,
    ColmapView,
    camera_from_colmap,
    colmap_camera,
    model_points,
    read_views,
    write_model,
)
from lightsout.mapping.fuse import main as fuse_main
from lightsout.mapping.fuse import views_from_model
from lightsout.semantic_map import read_map

FRAME = LocalFrame(-27.47, 153.02, 10.0)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    root = tmp_path_factory.mktemp("colmap")
    views = make_views(6, seed=1)
    xyz = scene_points(0.5)
    cv = [
        ColmapView(f"img_{i:03d}.jpg", v.camera, v.R_world_from_cam, v.centre)
        for i, v in enumerate(views)
    ]
    write_model(
        root / "sparse", [views[0].camera], cv, [0] * len(cv), xyz, np.full((len(xyz), 3), 90)
    )
    (root / "labels").mkdir()
    for c, v in zip(cv, views, strict=True):
        assert cv2.imwrite(str(root / "labels" / c.name.replace(".jpg", ".png")), v.labels)
    return root, views, xyz


def test_known_poses_and_intrinsics_come_back(model):
    root, views, xyz = model
    back = read_views(root / "sparse")
    assert [b.name for b in back] == [f"img_{i:03d}.jpg" for i in range(len(views))]
    for b, v in zip(back, views, strict=True):
        np.testing.assert_allclose(b.R_world_from_cam, v.R_world_from_cam, atol=1e-12)
        np.testing.assert_allclose(b.centre, v.centre, atol=1e-9)
        assert b.camera.fx == v.camera.fx and b.camera.cx == pytest.approx(v.camera.cx)
        assert b.camera.dist == pytest.approx(v.camera.dist)
    pts, rgb = model_points(root / "sparse")
    assert len(pts) == len(xyz) and np.all(rgb == 90)


def test_colmap_projection_matches_lightsout(model):
    import pycolmap

    _, views, xyz = model
    cam = views[0].camera
    pc = colmap_camera(cam)
    X = (xyz[:50] - views[0].centre) @ views[0].R_world_from_cam
    X = X[X[:, 2] > 0]
    uv_colmap = (
        np.array([pc.img_from_cam(x) for x in X]) - 0.5
    )  # COLMAP: top-left pixel centre at 0.5
    uv, _ = cam.project(X)
    np.testing.assert_allclose(uv_colmap, uv, atol=1e-6)
    assert camera_from_colmap(pc) == cam.__class__(**{**cam.__dict__, "name": "colmap"})
    assert isinstance(pycolmap.Reconstruction(str(model[0] / "sparse")), pycolmap.Reconstruction)


def test_fuse_step_writes_labelled_and_pruned_maps(model, tmp_path):
    root, views, xyz = model
    vs, missing = views_from_model(root / "sparse", root / "labels")
    assert missing == 0 and len(vs) == len(views)
    out = fuse_main(
        {"prune": {"voxel_size_m": 1.0}, "write_recording": True},
        xyz,
        None,
        vs,
        FRAME,
        tmp_path / "map",
    )
    full = read_map(out / "labelled")
    edge = read_map(out / "map")
    truth = true_class(full.xyz)
    lab = full.cls != 255
    assert len(full) == len(xyz) and lab.mean() > 0.9
    assert (full.cls[lab] == truth[lab]).mean() > 0.98
    assert 0 < len(edge) < 0.5 * len(xyz) and edge.voxel_size_m == 1.0
    assert full.frame == FRAME
    stats = yaml.safe_load((out / "fusion.yaml").read_text())
    assert stats["fusion"]["num_unlabelled"] == int((~lab).sum())
    assert stats["prune"]["kept_fraction"] == pytest.approx(len(edge) / len(xyz))
    las = laspy.read(str(out / "map.laz"))
    np.testing.assert_array_equal(np.asarray(las.classification), edge.cls.astype(int) + 1)
    assert las.header.parse_crs().to_epsg() == FRAME.utm_epsg()
    from lightsout.recording import read_entities

    ents = {e.lstrip("/") for e in read_entities(out / "map.rrd")}
    assert {"world/map/labelled", "world/map/edges"} <= set(ents)
    assert sum(e.startswith("world/mapping/") for e in ents) == len(vs)
    assert not (tmp_path / "map.partial").exists()
    with pytest.raises(FileExistsError):
        fuse_main({}, xyz, None, vs, FRAME, out)


def test_bad_model_dirs(tmp_path):
    with pytest.raises(ColmapModelError, match="not a COLMAP model"):
        read_views(tmp_path)
    cam = Camera("c", 64, 48, 50.0, 50.0, 31.5, 23.5)
    write_model(tmp_path / "m", [cam], [], [])
    with pytest.raises(ColmapModelError, match="no registered image"):
        read_views(tmp_path / "m")


def test_fuse_command_line_sets_the_class_height_rule(model, tmp_path):
    from lightsout.cli import main

    root, _, xyz = model
    common = ["fuse", "--reconstruction", str(root), "--labels", str(root / "labels"),
              f"--origin={FRAME.lat0},{FRAME.lon0},{FRAME.h0}", "--no-las"]  # fmt: skip
    assert (
        main([*common, "--terrain-rule", "--terrain-window", "30", "--out", str(tmp_path / "a")])
        == 0
    )
    stats = yaml.safe_load((tmp_path / "a" / "fusion.yaml").read_text())
    assert stats["conf"]["terrain"]["enabled"] and stats["conf"]["terrain"]["window_m"] == 30.0
    # true labels: the roof stands 10 m up, so next to none of its points count as on the ground
    assert stats["fusion"]["terrain"]["building_grounded_fraction"] < 0.1
    full = read_map(tmp_path / "a" / "labelled")
    roof = true_class(full.xyz) == 1
    assert (full.cls[roof] == 1).mean() > 0.9
    assert main([*common, "--no-terrain-rule", "--out", str(tmp_path / "b")]) == 0
    stats = yaml.safe_load((tmp_path / "b" / "fusion.yaml").read_text())
    assert not stats["conf"]["terrain"]["enabled"] and "terrain" not in stats["fusion"]
