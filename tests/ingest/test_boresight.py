"""The RGB-thermal boresight fitted to clicked pixel pairs (``lightsout.ingest.boresight``).

References: the twin's own thermal mounting (``lightsout.twin.generate.THERMAL_MOUNTING``, which
its renders were made with) for pairs found from its true depth, and for synthetic pairs a
rotation drawn here, applied to rays of the H20T presets (with their distortion).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import yaml

from lightsout.flight import FlightFormatError, read_flight, set_mounting
from lightsout.geometry.camera import camera_preset
from lightsout.geometry.rotations import small_rotation
from lightsout.ingest.boresight import BoresightError, fit_boresight, rays
from lightsout.ingest.dji_export import export_site, ingest_site_conf
from lightsout.ingest.ingest_flight import IngestError
from lightsout.ingest.site import ingest_site
from lightsout.segmentation.align import correspondences_from_depth
from lightsout.twin.generate import THERMAL_MOUNTING


def angle_deg(A: np.ndarray, B: np.ndarray) -> float:
    """The angle of the rotation taking B to A."""
    return float(np.degrees(np.arccos(np.clip((np.trace(A.T @ B) - 1) / 2, -1.0, 1.0))))


def axis_deg(A: np.ndarray, B: np.ndarray) -> float:
    """The angle between the optical axes (cv z) of two camera rotations: what shifts a nadir
    footprint on the ground; the roll about the axis matters only towards the image edges."""
    return float(np.degrees(np.arccos(np.clip(A[:, 2] @ B[:, 2], -1.0, 1.0))))


@pytest.fixture(scope="module")
def pairs(tiny_site):
    return read_flight(tiny_site / "flights" / "day_pairs")


def synthetic_clicks(R_rgb_from_thermal, n=60, noise_px=0.5, seed=0):
    """Thermal pixels spread over the image, carried into the H20T wide camera by a rotation."""
    rng = np.random.default_rng(seed)
    ct = camera_preset("h20t_thermal")
    cr = camera_preset("h20t_wide")
    uv_t = rng.uniform([20, 20], [ct.width - 20, ct.height - 20], (n, 2))
    uv_r, ok = cr.project((R_rgb_from_thermal @ rays(ct, uv_t).T).T)
    assert ok.all()
    return uv_r + rng.normal(0, noise_px, uv_r.shape), uv_t + rng.normal(0, noise_px, uv_t.shape)


def test_the_twins_pairs_give_the_twins_mounting(pairs):
    R_true = pairs.mountings["thermal"].R_gimbal_from_cam
    np.testing.assert_allclose(R_true, THERMAL_MOUNTING.R_gimbal_from_cam)
    size = angle_deg(R_true, np.eye(3))  # 0.37 deg
    uv_r, uv_t = correspondences_from_depth(pairs)
    rng = np.random.default_rng(1)
    for noise in (0.0, 0.5):  # pixels on both clicks
        fit = fit_boresight(
            uv_r + rng.normal(0, noise, uv_r.shape),
            uv_t + rng.normal(0, noise, uv_t.shape),
            pairs.cameras["rgb"],
            pairs.cameras["thermal"],
        )
        # the 4 cm baseline's parallax (ignored by the fit) is 0.01-0.05 deg at 43-170 m
        assert angle_deg(fit.R_rgb_from_thermal, R_true) < 0.07
        assert angle_deg(fit.R_rgb_from_thermal, R_true) < 0.2 * size
        assert fit.n_inliers >= 0.95 * len(uv_r)
        assert np.isclose(fit.angle_deg, angle_deg(fit.R_rgb_from_thermal, np.eye(3)), atol=1e-6)
        np.testing.assert_allclose(
            small_rotation(*fit.rotvec_deg), fit.R_rgb_from_thermal, atol=1e-9
        )


def test_a_drawn_rotation_comes_back_through_outliers_and_distortion():
    R = small_rotation(0.8, -0.5, 1.2)
    uv_r, uv_t = synthetic_clicks(R, n=60, noise_px=0.5)
    assert camera_preset("h20t_wide").has_distortion
    bad = np.arange(0, 60, 3)  # a third of the clicks land anywhere
    uv_t[bad] = np.random.default_rng(2).uniform([0, 0], [640, 512], (len(bad), 2))
    fit = fit_boresight(uv_r, uv_t, camera_preset("h20t_wide"), camera_preset("h20t_thermal"))
    assert angle_deg(fit.R_rgb_from_thermal, R) < 0.02
    assert not fit.inliers[bad].any() and fit.inliers.sum() == 40
    assert fit.residual_median_px < 1.0
    again = fit_boresight(uv_r, uv_t, camera_preset("h20t_wide"), camera_preset("h20t_thermal"))
    np.testing.assert_array_equal(again.R_rgb_from_thermal, fit.R_rgb_from_thermal)


def test_clicks_that_give_no_boresight_are_refused():
    cr, ct = camera_preset("h20t_wide"), camera_preset("h20t_thermal")
    uv_r, uv_t = synthetic_clicks(small_rotation(0.3, -0.2, 0.1))
    with pytest.raises(BoresightError, match="at least 4"):
        fit_boresight(uv_r[:3], uv_t[:3], cr, ct)
    nan = uv_t.copy()
    nan[5, 0] = np.nan
    with pytest.raises(BoresightError, match="1 of 60 pixel pairs are not finite"):
        fit_boresight(uv_r, nan, cr, ct)
    wrong_focal = replace(cr, fx=cr.fx * 1.1, fy=cr.fy * 1.1)
    with pytest.raises(BoresightError, match="intrinsics"):
        fit_boresight(uv_r, uv_t, wrong_focal, ct)
    shuffled = uv_t[np.random.default_rng(0).permutation(len(uv_t))]
    with pytest.raises(BoresightError, match="agree on one rotation"):
        fit_boresight(uv_r, shuffled, cr, ct)
    crooked = synthetic_clicks(small_rotation(0.0, 8.0, 0.0))
    with pytest.raises(BoresightError, match="crookedly"):
        fit_boresight(*crooked, cr, ct)


def test_set_mounting_rewrites_one_camera(pairs, tmp_path):
    import shutil

    shutil.copytree(pairs.root, tmp_path / "f", ignore=shutil.ignore_patterns("images", "truth"))
    m = replace(THERMAL_MOUNTING, R_gimbal_from_cam=small_rotation(1.0, 0.0, 0.0))
    set_mounting(tmp_path / "f", "thermal", m, "a test")
    back = read_flight(tmp_path / "f")
    np.testing.assert_allclose(back.mountings["thermal"].R_gimbal_from_cam, m.R_gimbal_from_cam)
    np.testing.assert_allclose(back.mountings["thermal"].t_gimbal_from_cam, [0.04, 0.0, 0.0])
    np.testing.assert_array_equal(back.mountings["rgb"].R_gimbal_from_cam, np.eye(3))
    assert back.meta["mounting_note"] == "a test"
    assert back.frames.equals(pairs.frames)
    with pytest.raises(FlightFormatError, match="no camera 'zoom'"):
        set_mounting(tmp_path / "f", "zoom", m, "x")


@pytest.fixture(scope="module")
def uncalibrated(tiny_site, tmp_path_factory):
    """The tiny twin written as DJI folders whose calibration file has no mountings."""
    return export_site(tiny_site, tmp_path_factory.mktemp("dji_nb") / "city", boresight=False)


def test_an_uncalibrated_site_takes_its_boresight_from_the_clicks(
    tiny_site, uncalibrated, tmp_path
):
    R_true = read_flight(tiny_site / "flights" / "night").mountings["thermal"].R_gimbal_from_cam
    site = ingest_site(ingest_site_conf(uncalibrated), tmp_path / "auto", recording=False)
    meta = yaml.safe_load((site / "site.yaml").read_text())
    assert meta["boresight"]["source"] == "clicks"
    assert meta["boresight"]["n_pairs"] == 40
    for name in ("day_pairs", "night"):
        fl = read_flight(site / "flights" / name)
        R = fl.mountings["thermal"].R_gimbal_from_cam
        # identity would be 0.37 deg off. 40 clicks at 0.5 px, and at the tiny scale one RGB
        # pixel is 0.17 deg: the roll about the axis is the loosest part (0.13 deg here)
        assert axis_deg(R, R_true) < 0.07 and angle_deg(R, R_true) < 0.2
        assert "fitted to" in fl.meta["mounting_note"]
    off = ingest_site(
        {**ingest_site_conf(uncalibrated), "boresight": "off"}, tmp_path / "off", recording=False
    )
    night = read_flight(off / "flights" / "night")
    np.testing.assert_array_equal(night.mountings["thermal"].R_gimbal_from_cam, np.eye(3))
    assert yaml.safe_load((off / "site.yaml").read_text())["boresight"]["source"].startswith(
        "identity"
    )


def test_a_calibrated_site_keeps_its_file_and_can_be_checked_against_the_clicks(
    tiny_site, tmp_path
):
    dji = export_site(tiny_site, tmp_path / "dji")  # calibration.yaml with the mountings
    R_true = read_flight(tiny_site / "flights" / "night").mountings["thermal"].R_gimbal_from_cam
    auto = ingest_site(ingest_site_conf(dji), tmp_path / "auto", recording=False)
    assert yaml.safe_load((auto / "site.yaml").read_text())["boresight"] == {
        "source": "calibration file"
    }
    R = read_flight(auto / "flights" / "night").mountings["thermal"].R_gimbal_from_cam
    np.testing.assert_allclose(R, R_true, atol=1e-9)
    clicks = ingest_site(
        {**ingest_site_conf(dji), "boresight": "clicks"}, tmp_path / "clicks", recording=False
    )
    b = yaml.safe_load((clicks / "site.yaml").read_text())["boresight"]
    assert b["source"] == "clicks" and b["vs_calibration_file_deg"] < 0.2
    with pytest.raises(IngestError, match="boresight must be one of"):
        ingest_site({**ingest_site_conf(dji), "boresight": "yes"}, tmp_path / "bad")
    tight = {
        **ingest_site_conf(dji),
        "boresight": "clicks",
        "boresight_fit": {"max_angle_deg": 0.1},
    }
    with pytest.raises(IngestError, match="no boresight: .*crookedly.*boresight: off"):
        ingest_site(tight, tmp_path / "tight", recording=False)
    assert not (tmp_path / "tight").exists() and not (tmp_path / "tight.partial").exists()


def test_the_command_writes_a_calibration_that_ingest_takes(uncalibrated, tmp_path, capsys):
    from lightsout.cli import main
    from lightsout.ingest import ingest

    pairs_dir = ingest(
        {**ingest_site_conf(uncalibrated)["ingest"], "kind": "pairs"},
        uncalibrated / "pairs",
        tmp_path / "pairs",
    )
    cal = tmp_path / "cal.yaml"
    clicks = uncalibrated / "correspondences.csv"
    assert main(["boresight", str(pairs_dir), str(clicks), "--out", str(cal)]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)["boresight"]
    assert printed["n_pairs"] == 40 and 0.2 < printed["angle_deg"] < 0.6  # the twin's: 0.37
    night = ingest(
        {**ingest_site_conf(uncalibrated)["ingest"], "kind": "night", "calibration": str(cal)},
        uncalibrated / "night",
        tmp_path / "night",
    )
    R = read_flight(night).mountings["thermal"].R_gimbal_from_cam
    np.testing.assert_allclose(R, printed["R_rgb_from_thermal"], atol=1e-9)
    assert "from the calibration file" in read_flight(night).meta["mounting_note"]
    with pytest.raises(SystemExit, match="no camera 'zoom'"):
        main(["boresight", str(pairs_dir), str(clicks), "--thermal-camera", "zoom"])
