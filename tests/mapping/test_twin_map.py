"""Integration on the tiny digital-twin site (``tiny_site``, shared in tests/conftest.py): reconstruct (known poses), densify, fuse, prune.

The twin gives the true labelled surface (``sample_surface_points``), so accuracy and label
agreement are measured against an independent truth.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from lightsout.mapping.colmap_io import model_points, read_views
from lightsout.mapping.densify import main as densify_main
from lightsout.mapping.evaluate import (
    cameras_vs_truth,
    cloud_accuracy,
    height_accuracy,
    label_agreement,
)
from lightsout.mapping.fuse import main as fuse_main
from lightsout.mapping.fuse import views_from_flight
from lightsout.mapping.import_cloud import read_cloud
from lightsout.mapping.reconstruction import ImageSet, default_conf, image_set_from_flight, main
from lightsout.semantic_map import read_map

twin = pytest.importorskip("lightsout.twin")


@pytest.fixture(scope="session")
def tiny_site(tmp_path_factory):
    return twin.generate_site(
        tmp_path_factory.mktemp("twin") / "site", preset="city", scale="tiny", seed=0
    )


def _first_images(flight, k: int = 21) -> ImageSet:
    """The first ``k`` images of a flight: the first lines of the lawnmower keep SfM small."""
    full = image_set_from_flight(flight)
    k = min(k, len(full.names))
    return ImageSet(
        full.image_dir, full.names[:k], full.positions[:k], full.axes[:k], full.frame,
        full.camera, full.frame_ids[:k], full.R_world_from_cam[:k], full.position_sources[:k],
    )  # fmt: skip


@pytest.fixture(scope="session")
def tiny_map(tiny_site, tmp_path_factory):
    root = tmp_path_factory.mktemp("twin_map")
    flight = tiny_site / "flights" / "day_mapping"
    ims = _first_images(flight)
    conf = {**default_conf, "pose_source": "priors", "max_num_features": 4000}
    rec = main(conf, ims, root / "rec")
    dense = densify_main({"cell_m": 1.0}, rec, flight)
    return tiny_site, flight, rec, dense, root


@pytest.mark.slow
def test_twin_reconstruction_and_dense_accuracy(tiny_map):
    site, _, rec, dense, _ = tiny_map
    rep = yaml.safe_load((rec / "report.yaml").read_text())
    assert rep["num_registered_images"] == rep["num_input_images"]
    assert rep["mean_reprojection_error_px"] < 1.0
    txyz, _ = twin.sample_surface_points(site, spacing_m=0.5)
    sparse, _ = model_points(rec / "sparse")
    acc_sparse = cloud_accuracy(sparse, txyz)
    assert acc_sparse["median_m"] < 0.5, acc_sparse
    assert dense.exists() and (rec / "dense.yaml").exists()


@pytest.mark.slow
def test_incremental_sfm_is_reproducible(tiny_site, tmp_path):
    """Two runs of the default incremental SfM on the same images give the same map, bit for bit.

    With two threads pycolmap's runs differ (points and centres), and with them every figure the
    pipeline computes downstream; the default (one matching and one mapping thread) must not.
    """
    ims = _first_images(tiny_site / "flights" / "day_mapping")
    runs = []
    for r in range(2):
        rec = main({"max_num_features": 4000}, ims, tmp_path / f"rec{r}")
        xyz, _ = model_points(rec / "sparse")
        centres = np.array([v.centre for v in read_views(rec / "sparse")])
        runs.append((xyz, centres, yaml.safe_load((rec / "report.yaml").read_text())))
    (xyz0, c0, rep0), (xyz1, c1, rep1) = runs
    assert rep0["num_registered_images"] >= 0.9 * len(ims.names)
    assert len(xyz0) > 500
    np.testing.assert_array_equal(xyz0, xyz1)
    np.testing.assert_array_equal(c0, c1)
    # and the map is georeferenced: the SfM centres sit on the flight's RTK positions
    assert rep0["centre_residual_rmse_m"] < 0.5, rep0["centre_residual_rmse_m"]
    # the mapper held every camera to its RTK position (the twin's RTK errs by 1-1.5 cm), so
    # against the *true* poses the cameras are within a few centimetres and a tenth of a degree
    assert rep0["position_priors"]["num_images"] == len(ims.names)
    acc = cameras_vs_truth(tiny_site / "flights" / "day_mapping", tmp_path / "rec0")
    assert acc["num_cameras"] == rep0["num_registered_images"]
    assert acc["horizontal_rmse_m"] < 0.05 and acc["vertical_rmse_m"] < 0.05, acc
    assert acc["rotation_max_deg"] < 0.1, acc
    # the report says where the time went, step by step
    steps = rep0["seconds"]
    assert list(steps) == ["import", "extract", "match", "map", "georeference", "write", "total"]
    assert all(v >= 0 for v in steps.values()) and steps["map"] > 0
    assert steps["total"] == pytest.approx(
        sum(v for k, v in steps.items() if k != "total"), abs=0.05
    )


@pytest.mark.slow
def test_twin_fused_labels_agree_with_truth(tiny_map, tmp_path):
    site, flight, rec, dense, _ = tiny_map
    o = yaml.safe_load((rec / "report.yaml").read_text())["origin"]
    from lightsout.geometry.geodesy import LocalFrame

    frame = LocalFrame(o["lat0"], o["lon0"], o["h0"])
    xyz, rgb, _ = read_cloud(dense, frame, "local_enu")
    txyz, tcls = twin.sample_surface_points(site, spacing_m=0.5)
    acc = cloud_accuracy(xyz, txyz)
    assert acc["median_m"] < 0.5, acc
    heights = height_accuracy(xyz, twin.surface_height_at(site, xyz[:, :2]))
    assert heights["median_m"] < 0.3 and abs(heights["bias_m"]) < 0.1, heights
    # completeness over the part of the site the used images cover (the dense cloud's XY box)
    lo, hi = xyz[:, :2].min(0), xyz[:, :2].max(0)
    inside = np.all((txyz[:, :2] >= lo) & (txyz[:, :2] <= hi), axis=1)
    cover = cloud_accuracy(xyz, txyz[inside], completeness_tol_m=1.0)
    assert cover["completeness"] > 0.3, cover
    views, missing = views_from_flight(flight, "rgb")
    assert missing == 0
    out = fuse_main({"prune": {"voxel_size_m": 1.0}}, xyz, rgb, views, frame, tmp_path / "map")
    full, edge = read_map(out / "labelled"), read_map(out / "map")
    agree = label_agreement(full.xyz, full.cls, txyz, tcls, max_dist_m=0.5)
    assert agree["agreement"] > 0.85, agree
    assert 0 < len(edge) < 0.6 * len(full)
    assert np.isin(np.unique(edge.cls), np.arange(8)).all()


def test_height_error_is_exact_where_the_sample_distance_is_not(tiny_site):
    """A cloud with the true heights on a grid half a sample off the true samples: its height
    error is zero, while its distance to the nearest true sample is about half the diagonal
    spacing (the floor and phase dependence ``height_accuracy`` removes); a constant 0.3 m
    offset reads as 0.3 m of error and bias."""
    txyz, _ = twin.sample_surface_points(tiny_site, spacing_m=0.25)
    # a 0.5 m grid 0.125 m off the samples' grid in x and y
    phase = txyz[0, :2] % 0.25 + 0.125
    X, Y = np.meshgrid(
        np.arange(-100.0, 100.0, 0.5) + phase[0], np.arange(-100.0, 100.0, 0.5) + phase[1]
    )
    xy = np.column_stack([X.ravel(), Y.ravel()])
    z = twin.surface_height_at(tiny_site, xy)
    assert not np.isnan(z).any()
    cloud = np.column_stack([xy, z])
    exact = height_accuracy(cloud, z)
    assert exact["median_m"] == 0.0 and exact["p90_m"] == 0.0 and exact["bias_m"] == 0.0
    assert exact["share_within_20cm"] == 1.0
    # on flat ground the nearest sample is sqrt(2) * 0.125 m away
    assert cloud_accuracy(cloud, txyz)["median_m"] == pytest.approx(0.125 * np.sqrt(2), abs=0.01)
    raised = height_accuracy(cloud + [0.0, 0.0, 0.3], z)
    assert raised["median_m"] == pytest.approx(0.3) and raised["bias_m"] == pytest.approx(0.3)
    assert raised["share_within_20cm"] == 0.0


def test_height_accuracy_bad_input():
    xyz = np.zeros((3, 3))
    with pytest.raises(ValueError, match="3 points but 2"):
        height_accuracy(xyz, np.zeros(2))
    with pytest.raises(ValueError, match="no point"):
        height_accuracy(xyz, np.full(3, np.nan))
    # points off the surface are left out, and counted
    out = height_accuracy(xyz, np.array([0.5, np.nan, -0.5]))
    assert out["num_points"] == 2 and out["median_m"] == 0.5 and out["bias_m"] == 0.0
