"""SfM + georeferencing on real geotagged photos (caliterra fixture) and bad-input refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from lightsout.mapping.colmap_io import read_views
from lightsout.mapping.reconstruction import (
    ReconstructionError,
    confs,
    image_set_from_photos,
    main,
    read_exif_gps,
)

FIXTURES = Path(__file__).resolve().parents[2] / ".." / "shared" / "fixtures"
CALITERRA = FIXTURES / "rgb" / "caliterra"


@pytest.mark.slow
@pytest.mark.fixtures
@pytest.mark.skipif(not CALITERRA.exists(), reason=f"real photo fixture absent ({CALITERRA})")
def test_caliterra_reconstructs_and_georeferences(tmp_path):
    images = image_set_from_photos(CALITERRA)
    assert np.isfinite(images.positions).all() and len(images.names) == 15
    out = main(confs["consumer_gps"], images, tmp_path / "rec")
    rep = yaml.safe_load((out / "report.yaml").read_text())
    assert rep["num_registered_images"] >= 12
    assert rep["mean_reprojection_error_px"] < 1.5
    # consumer GPS: metres horizontally; the fit must still explain most photos within a few metres
    assert rep["georeference"]["num_inliers"] >= 10
    assert rep["centre_residual_horizontal_rmse_m"] < 10.0
    views = read_views(out / "sparse")
    axes = np.array([v.R_world_from_cam[:, 2] for v in views])
    # nadir photos: after georeferencing the optical axes point down (no roll/pitch flip)
    assert np.all(axes[:, 2] < -0.9)
    # the georeferenced centres follow the GPS track (independent of the fit's own residual stats)
    C = {Path(v.name).stem: v.centre for v in views}
    ids = [Path(n).stem for n in images.names]
    d = [
        np.linalg.norm(C[i][:2] - p[:2])
        for i, p in zip(ids, images.positions, strict=True)
        if i in C
    ]
    assert np.median(d) < 8.0
    assert not (tmp_path / "rec.partial").exists()


@pytest.mark.fixtures
@pytest.mark.skipif(not CALITERRA.exists(), reason=f"real photo fixture absent ({CALITERRA})")
def test_exif_gps_reader():
    lat, lon, alt = read_exif_gps(CALITERRA / "IMG_9354.jpg")
    # Dripping Springs, TX (README); altitude 317.3 m as written in the EXIF
    assert 30.0 < lat < 30.3 and -98.3 < lon < -97.9 and alt == pytest.approx(317.3)


def test_too_few_images(tmp_path):
    import cv2

    for i in range(2):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.zeros((32, 32, 3), np.uint8))
    from lightsout.geometry.geodesy import LocalFrame
    from lightsout.mapping.reconstruction import ImageSet

    ims = ImageSet(tmp_path, ["0.png", "1.png"], np.zeros((2, 3)), None, LocalFrame(0, 0, 0))
    with pytest.raises(ReconstructionError, match="at least 3"):
        main({}, ims, tmp_path / "out")


def test_textureless_images_register_nothing(tmp_path):
    import cv2

    from lightsout.geometry.geodesy import LocalFrame
    from lightsout.mapping.reconstruction import ImageSet

    names = []
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((64, 64, 3), 120, np.uint8))
        names.append(f"{i}.png")
    ims = ImageSet(tmp_path, names, np.arange(12.0).reshape(4, 3), None, LocalFrame(0, 0, 0))
    with pytest.raises(ReconstructionError, match="no model|registered"):
        main({}, ims, tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("std", [[-0.02, 0.02, 0.03], [0.02, float("nan"), 0.03], "cm", [0.1, 0.2]])
def test_bad_prior_std_fails_before_any_work(tmp_path, std):
    from lightsout.geometry.geodesy import LocalFrame
    from lightsout.mapping.reconstruction import ImageSet

    names = [f"{i}.png" for i in range(3)]  # never read: the check comes first
    ims = ImageSet(tmp_path, names, np.zeros((3, 3)), None, LocalFrame(0, 0, 0))
    with pytest.raises(ReconstructionError, match="prior_position_std_m.rtk"):
        main({"prior_position_std_m": {"rtk": std}}, ims, tmp_path / "out")
    assert not (tmp_path / "out").exists() and not (tmp_path / "out.partial").exists()


def test_camera_accuracy_hand_worked():
    from lightsout.mapping.evaluate import camera_accuracy

    def rot_z(a):
        c, s = np.cos(a), np.sin(a)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    R_true = np.stack([np.eye(3), rot_z(np.radians(30.0))])
    C_true = np.array([[0.0, 0.0, 100.0], [10.0, 0.0, 100.0]])
    # camera 0: 3-4-5 m off horizontally, 1 m up, turned 10 degrees about its optical axis;
    # camera 1: exact
    R_est = np.stack([np.eye(3) @ rot_z(np.radians(10.0)), R_true[1]])
    C_est = C_true + [[3.0, 4.0, 1.0], [0.0, 0.0, 0.0]]
    acc = camera_accuracy(R_est, C_est, R_true, C_true)
    assert acc["num_cameras"] == 2
    assert acc["horizontal_max_m"] == pytest.approx(5.0)
    assert acc["horizontal_rmse_m"] == pytest.approx(np.sqrt(25.0 / 2))
    assert acc["horizontal_median_m"] == pytest.approx(2.5)
    assert acc["vertical_rmse_m"] == pytest.approx(np.sqrt(0.5))
    assert acc["rotation_max_deg"] == pytest.approx(10.0)
    assert acc["rotation_median_deg"] == pytest.approx(5.0)


def test_first_octave_minus_one_finds_the_finer_features(tmp_path):
    """SIFT's octave -1 runs on the image doubled: it finds features at scales octave 0 cannot
    (keypoint scale below about 1.6 px, the base blur of octave 0) and more of them."""
    import cv2
    import pycolmap

    from lightsout.geometry.geodesy import LocalFrame
    from lightsout.mapping.reconstruction import ImageSet, default_conf, extract_features

    rng = np.random.default_rng(0)
    noise = rng.random((256, 320)).astype(np.float32)
    img = sum(cv2.GaussianBlur(noise, (0, 0), s) * s for s in (0.7, 1.5, 3.0))
    img = (255 * (img - img.min()) / np.ptp(img)).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    ims = ImageSet(tmp_path, ["a.png"], np.zeros((1, 3)), None, LocalFrame(0, 0, 0))
    scales = {}
    for octave in (-1, 0):
        db = tmp_path / f"db{octave}.db"
        extract_features(db, ims, {**default_conf, "sift_first_octave": octave})
        with pycolmap.Database.open(str(db)) as d:
            kp = d.read_keypoints(d.read_all_images()[0].image_id)
        # COLMAP's keypoints are affine frames (x, y, a11, a12, a21, a22): scale = sqrt|det|
        scales[octave] = np.sqrt(np.abs(kp[:, 2] * kp[:, 5] - kp[:, 3] * kp[:, 4]))
    assert len(scales[-1]) > len(scales[0]) > 50
    assert scales[0].min() > 1.5 > scales[-1].min()
