"""Integration on a tiny twin site: its night flight written as DJI R-JPEGs, ingested back.

The twin's truth poses go into EXIF/XMP exactly as a DJI aircraft would write them (heights above
MSL with a known geoid undulation, absolute gimbal angles); ingestion must give back the twin's
positions, camera poses and intrinsics, and the real-thermal measurements must score the twin's
own labels as perfect.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from ingest_helpers import make_dji_jpeg

from lightsout.flight import read_flight
from lightsout.ingest import ingest
from lightsout.ingest.footprint import footprint_table
from lightsout.ingest.ingest_flight import read_raw_thermal
from lightsout.ingest.real_thermal import main as measure
from lightsout.ingest.real_thermal import reference_distribution
from lightsout.taxonomy import IMPERVIOUS, LOW_VEGETATION, PERVIOUS, VEHICLE, WATER

N_GEOID = -34.0  # h = H_msl + N


GROUND = [IMPERVIOUS, PERVIOUS, LOW_VEGETATION, WATER]


@pytest.fixture(scope="session")
def twin_site(tiny_site):
    return tiny_site  # the session's tiny city site (tests/conftest.py)


@pytest.fixture(scope="session")
def dji_night(twin_site, tmp_path_factory):
    """The twin night flight as a folder of DJI-like thermal R-JPEGs (from the truth poses)."""
    fl = read_flight(twin_site / "flights" / "night")
    take_off_z = yaml.safe_load((twin_site / "site.yaml").read_text())["take_off_z_m"]
    src = tmp_path_factory.mktemp("dji_night")
    raws = {}
    for k, r in fl.truth.reset_index(drop=True).iterrows():
        img = cv2.imread(str(fl.image_path("thermal", r.frame_id)), cv2.IMREAD_GRAYSCALE)
        raw = img.astype(np.uint16) * 16 + 15000
        raws[f"DJI_{k:04d}"] = raw
        make_dji_jpeg(
            src / f"DJI_{k:04d}_T.JPG", r.lat, r.lon, r.alt_m - N_GEOID, r.z_m - take_off_z,
            gimbal=(r.gimbal_yaw_deg, r.gimbal_pitch_deg, r.gimbal_roll_deg),
            size=(img.shape[1], img.shape[0]), raw=raw, image=img,
            when=f"2024:05:01 22:30:{int(r.time_s):02d}", aircraft_yaw=r.aircraft_yaw_deg,
        )  # fmt: skip
    return fl, src, raws


def test_ingested_poses_match_twin_truth(dji_night, tmp_path):
    twin, src, raws = dji_night
    o = twin.frame
    conf = {"origin": [o.lat0, o.lon0, o.h0], "geoid_undulation_m": N_GEOID}
    fl = read_flight(ingest(conf, src, tmp_path / "f"))
    truth = twin.truth.reset_index(drop=True)
    assert fl.kind == "night" and len(fl.frames) == len(truth)
    np.testing.assert_allclose(
        fl.frames[["x_m", "y_m", "z_m"]].to_numpy(),
        truth[["x_m", "y_m", "z_m"]].to_numpy(),
        atol=2e-3,
    )
    R, C = fl.camera_pose("thermal")
    R_t, _ = twin.camera_pose("thermal", truth)
    # DJI metadata has no boresight: compare gimbal frames (the twin's mounting taken off)
    R_t = R_t @ twin.mountings["thermal"].R_gimbal_from_cam.T
    np.testing.assert_allclose(R, R_t, atol=1e-6)  # XMP carries 6 decimals of a degree
    # ZH20T thermal preset scaled to the twin's image size is the twin's camera
    cam, cam_t = fl.cameras["thermal"], twin.cameras["thermal"]
    assert (cam.width, cam.height) == (cam_t.width, cam_t.height)
    np.testing.assert_allclose([cam.fx, cam.cx, cam.cy], [cam_t.fx, cam_t.cx, cam_t.cy], rtol=1e-9)
    for k, fid in enumerate(fl.frames.frame_id):
        np.testing.assert_array_equal(
            read_raw_thermal(fl.root, fl.frames.raw_thermal[k]), raws[fid]
        )
    s = json.loads((fl.root / "summary.json").read_text())
    assert s["n_rejected"] == 0 and s["n_raw_thermal"] == len(truth)


def test_footprint_range_against_twin_depth(dji_night, tmp_path):
    twin, src, _ = dji_night
    fl = read_flight(ingest({"geoid_undulation_m": N_GEOID}, src, tmp_path / "f"))
    t = footprint_table(fl, "thermal")
    truth = twin.truth.reset_index(drop=True)
    for k, row in t.iterrows():
        from lightsout.flight import read_depth_png

        fid = truth.frame_id[k]
        d = read_depth_png(twin.truth_path("depth", "thermal", fid))
        lab = cv2.imread(str(twin.truth_path("labels", "thermal", fid)), cv2.IMREAD_UNCHANGED)
        # the ground about the principal point (a roof or a crown there is not the take-off plane)
        h, w = d.shape
        win = (slice(h // 2 - h // 8, h // 2 + h // 8), slice(w // 2 - w // 8, w // 2 + w // 8))
        ground = np.isin(lab[win], GROUND) & np.isfinite(d[win])
        assert ground.sum() > 0.1 * ground.size
        depth_c = float(np.median(d[win][ground]))
        # flat take-off plane vs the twin's terrain: agree to the site's relief (< 10 %)
        assert row.range_principal_m == pytest.approx(depth_c, rel=0.1)


def test_twin_labels_score_perfectly(twin_site, tmp_path):
    fl = read_flight(twin_site / "flights" / "night")
    imgs = tmp_path / "img"
    imgs.mkdir()
    label_dir = twin_site / "flights" / "night" / "truth" / "labels" / "thermal"
    n_boxes = 0
    for fid in fl.frames.frame_id:
        img = cv2.imread(str(fl.image_path("thermal", fid)), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(imgs / f"{fid}.png"), img)
        lab = cv2.imread(str(label_dir / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
        n, cc, stats, _ = cv2.connectedComponentsWithStats((lab == VEHICLE).astype(np.uint8))
        objs = ""
        for x, y, w, h, area in stats[1:]:
            if area >= 4 and area == w * h:  # solid boxes only: a box wholly of vehicle pixels
                objs += (
                    f"<object><name>Car</name><bndbox><xmin>{x}</xmin><ymin>{y}</ymin>"
                    f"<xmax>{x + w - 1}</xmax><ymax>{y + h - 1}</ymax></bndbox></object>"
                )
                n_boxes += 1
        (imgs / f"{fid}.xml").write_text(f"<annotation>{objs}</annotation>")
    ref = reference_distribution(label_dir)
    m = json.loads(
        (measure({}, imgs, label_dir, tmp_path / "m", reference=ref) / "metrics.json").read_text()
    )
    assert m["total_variation_to_reference"] == pytest.approx(0.0, abs=1e-12)
    assert m["n_vehicle_boxes"] == n_boxes
    if n_boxes:
        assert m["vehicle_boxes_covered"] == 1.0
