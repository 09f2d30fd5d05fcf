"""A real site from DJI folders (``lightsout.ingest.site``), rehearsed on a tiny twin written as DJI.

``export_site`` writes what the twin's aircraft recorded into EXIF/XMP (onboard attitude, RTK by
day, GNSS at night); ingesting the three folders back must give those positions and attitudes and
the twin's intrinsics, a night flight whose truth is that GNSS and whose prior drifts, and no
truth layer the real path cannot have. The later stages' helpers must take the site's clicked
pairs and leave it out of label-based scoring.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import pytest
import yaml

from lightsout.flight import has_truth_layer, read_flight
from lightsout.ingest import ingest
from lightsout.ingest.dji_export import export_site, ingest_site_conf
from lightsout.ingest.ingest_flight import IngestError
from lightsout.ingest.site import ingest_site
from lightsout.segmentation.align import (
    correspondences_from_depth,
    fit_homography,
    read_correspondences,
    transfer,
)
from lightsout.segmentation.stage import correspondences_for


@pytest.fixture(scope="module")
def twin(tiny_site):
    return tiny_site  # the session's tiny city site (tests/conftest.py)


@pytest.fixture(scope="module")
def dji(twin, tmp_path_factory):
    return export_site(twin, tmp_path_factory.mktemp("dji") / "city")


@pytest.fixture(scope="module")
def real(dji, tmp_path_factory):
    return ingest_site(ingest_site_conf(dji), tmp_path_factory.mktemp("real") / "realcity")


def test_flights_come_back_as_the_twin_flew_them(twin, real):
    for name in ("day_mapping", "day_pairs", "night"):
        t, r = read_flight(twin / "flights" / name), read_flight(real / "flights" / name)
        # what the aircraft recorded: the twin's onboard frames (attitude; RTK positions by
        # day), but at night its GNSS position, which the twin takes as the truth
        truth = t.frames.reset_index(drop=True)
        xyz_true = (t.truth if name == "night" else t.frames)[["x_m", "y_m", "z_m"]].to_numpy()
        # a real night flight's truth is its GNSS; day flights keep GNSS/RTK in frames.csv
        got = (r.truth if name == "night" else r.frames).reset_index(drop=True)
        assert len(got) == len(truth)
        np.testing.assert_allclose(got[["x_m", "y_m", "z_m"]].to_numpy(), xyz_true, atol=2e-3)
        for cam in r.cameras:
            # the boresight came with the calibration file: the cameras' own poses agree
            R, C = r.camera_pose(cam, got)
            ref = truth.assign(x_m=xyz_true[:, 0], y_m=xyz_true[:, 1], z_m=xyz_true[:, 2])
            R_t, C_t = t.camera_pose(cam, ref)
            np.testing.assert_allclose(R, R_t, atol=1e-6)
            np.testing.assert_allclose(C, C_t, atol=3e-3)
            a, b = r.cameras[cam], t.cameras[cam]
            assert (a.width, a.height) == (b.width, b.height)
            np.testing.assert_allclose([a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy])
            np.testing.assert_allclose(a.dist, b.dist)
            assert not has_truth_layer(r.root, "labels", cam)
            assert not has_truth_layer(r.root, "depth", cam)
    night = read_flight(real / "flights" / "night")
    assert set(night.frames.position_source) == {"vio"}
    drift = np.hypot(
        *(night.frames[["x_m", "y_m"]].to_numpy() - night.truth[["x_m", "y_m"]].to_numpy()).T
    )
    assert drift[-1] > 0.5  # the prior is not the truth
    meta = yaml.safe_load((real / "site.yaml").read_text())
    assert meta["source"] == "real"
    assert meta["flights"]["night"]["frames"] == len(night.frames)


def test_without_the_boresight_ingest_takes_identity_mountings(twin, tmp_path):
    dji = export_site(twin, tmp_path / "dji", boresight=False)
    fl = ingest({**ingest_site_conf(dji)["ingest"], "kind": "night"}, dji / "night", tmp_path / "n")
    t = read_flight(twin / "flights" / "night")
    assert not np.allclose(t.mountings["thermal"].R_gimbal_from_cam, np.eye(3))  # the twin has one
    np.testing.assert_array_equal(read_flight(fl).mountings["thermal"].R_gimbal_from_cam, np.eye(3))
    assert "not calibrated" in read_flight(fl).meta["mounting_note"]


def test_clicked_pairs_give_the_twins_homography(twin, real):
    pairs = read_flight(twin / "flights" / "day_pairs")
    H_true = fit_homography(*correspondences_from_depth(pairs)).H_T_from_R
    H = fit_homography(*read_correspondences(real / "correspondences.csv")).H_T_from_R
    cam = pairs.cameras["rgb"]
    grid = np.stack(np.meshgrid(np.linspace(0, cam.width, 9), np.linspace(0, cam.height, 9)), -1)
    err = np.linalg.norm(
        transfer(H, grid.reshape(-1, 2)) - transfer(H_true, grid.reshape(-1, 2)), axis=1
    )
    assert np.median(err) < 1.0  # 40 clicks at 0.5 px noise


def test_align_takes_the_sites_pairs_and_refuses_a_site_without(twin, real, tmp_path):
    real_pairs = real / "flights" / "day_pairs"
    assert correspondences_for(real_pairs, {}) == str(real / "correspondences.csv")
    assert correspondences_for(twin / "flights" / "day_pairs", {}) is None  # automatic: depth
    other = tmp_path / "clicks.csv"
    shutil.copy(real / "correspondences.csv", other)
    assert correspondences_for(real_pairs, {"realcity": str(other)}) == str(other)
    bare = tmp_path / "bare"
    shutil.copytree(real, bare)
    (bare / "correspondences.csv").unlink()
    with pytest.raises(ValueError, match=r"ingest.sites.bare.correspondences"):
        correspondences_for(bare / "flights" / "day_pairs", {})
    with pytest.raises(ValueError, match="does not exist"):
        correspondences_for(real_pairs, {"realcity": str(tmp_path / "missing.csv")})


def test_aggregate_leaves_the_real_site_out_and_says_so(twin, real, tmp_path):
    from lightsout.segmentation import aggregate

    conf = {"tile_size": 128, "expected_sources": ["twin"], "max_images_per_source": 6}
    out = aggregate.main(conf, {"twin": [str(twin), str(real)]}, tmp_path / "agg")
    summary = json.loads((out / "summary.json").read_text())
    twin_src = summary["sources"]["twin"]
    assert list(twin_src["skipped_folders"]) == [str(real)]
    man = pd.read_csv(out / "manifest.csv")
    assert len(man) > 0 and man.origin.str.startswith(str(twin)).all()
    with pytest.raises(RuntimeError, match="no source yielded a tile.*no folder holds true labels"):
        aggregate.main(conf, {"twin": [str(real)]}, tmp_path / "agg_real_only")


def test_bad_sites_are_refused_and_leave_nothing(dji, real, tmp_path):
    conf = ingest_site_conf(dji)
    before = sorted(p.name for p in real.iterdir())
    for change, match in (
        ({"night": None}, "needs night"),
        ({"pairs": str(tmp_path / "nowhere")}, "pairs folder .* does not exist"),
        ({"correspondences": None}, "needs correspondences"),
        ({"origin": [44.0, -76.0]}, r"origin must be \[lat, lon, h\]"),
    ):
        with pytest.raises(IngestError, match=match):
            ingest_site({**conf, **change}, real)
    few = tmp_path / "few.csv"
    pd.read_csv(dji / "correspondences.csv").iloc[:3].to_csv(few, index=False)
    with pytest.raises(IngestError, match="3 pairs, a homography needs at least 4"):
        ingest_site({**conf, "correspondences": str(few)}, real)
    empty = tmp_path / "empty_night"
    empty.mkdir()
    with pytest.raises(IngestError):  # ingest finds no image: fails after two flights were written
        ingest_site({**conf, "night": str(empty)}, real)
    assert sorted(p.name for p in real.iterdir()) == before  # the earlier site is intact
    assert not real.with_name(real.name + ".partial").exists()


def test_export_refuses_a_folder_that_is_not_a_twin_site(real, tmp_path):
    with pytest.raises(FileNotFoundError, match="not a twin site"):
        export_site(real, tmp_path / "x")
