"""Closed-loop localisation (search centred on the filter) and the joint yaw search, on a synthetic
scene ray-cast by ``lightsout.localization.synthetic`` (an independent renderer)."""

import math

import numpy as np
import pandas as pd
import pytest

from lightsout.geometry import R_enu_from_cv_dji, camera_preset
from lightsout.localization.search import FrameInput, Localizer
from lightsout.localization.synthetic import edge_map, make_scene, render_labels
from lightsout.tracking.closed_loop import fixes_table, open_loop, run_closed_loop
from lightsout.tracking.yaw import rot_z, rotate_frame_yaw, yaw_search

HEIGHT = 100.0


@pytest.fixture(scope="module")
def world():
    s = make_scene(160.0, 0.25, 60, 6, seed=1)
    return s, edge_map(s), camera_preset("h20t_thermal").scaled(0.25)  # 160 x 128


def _lawnmower():
    """Three east-west lines 40 m apart, a frame every 20 m (18 frames, 380 m flown)."""
    xs = np.arange(30.0, 131.0, 20.0)
    pts = [(x, 40.0) for x in xs] + [(x, 80.0) for x in xs[::-1]] + [(x, 120.0) for x in xs]
    yaw = [90.0] * len(xs) + [270.0] * len(xs) + [90.0] * len(xs)
    return np.array(pts), yaw


def _flight(world, drift_per_m=0.15):
    """Frames with true class maps, and an onboard prior whose error grows by ``drift_per_m`` per
    metre flown in one fixed direction (systematic VIO drift): 57 m at the end of the flight."""
    s, _, cam = world
    truth, yaw = _lawnmower()
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(truth, axis=0), axis=1))]
    prior = truth + drift_per_m * along[:, None] * np.array([0.8, 0.6])
    ids = [f"{k:03d}" for k in range(len(truth))]
    frames = []
    for k, (x, y) in enumerate(truth):
        R = R_enu_from_cv_dji(yaw[k], -90.0, 0.0)
        C = np.array([x, y, HEIGHT])
        frames.append(FrameInput(ids[k], render_labels(s, cam, R, C), cam, R, HEIGHT, prior[k]))
    table = pd.DataFrame(
        {
            "frame_id": ids,
            "time_s": 4.0 * np.arange(len(ids)),
            "x_m": prior[:, 0],
            "y_m": prior[:, 1],
        }
    )
    return frames, table, truth


def test_closed_loop_follows_a_track_the_fixed_prior_search_loses(world):
    _, smap, _ = world
    frames, prior, truth = _flight(world)
    drift = np.linalg.norm(prior[["x_m", "y_m"]].to_numpy() - truth, axis=1)
    assert drift.max() > 50.0, "the prior must drift far beyond the paper's r = 30 m"
    loc = Localizer(smap, None, {})
    # the filter is told the odometry drifts 15 % of distance flown (it does, systematically)
    cl = run_closed_loop(loc, frames, prior, {"filter": {"drift_per_m": 0.15}})
    err = np.hypot(cl.x_m - truth[:, 0], cl.y_m - truth[:, 1])
    assert err.max() < 1.0, err.round(2).tolist()
    assert (cl.decision == "accepted").all()
    # the searches were centred on the prediction, not on the prior, and sized by the filter
    pred_err = np.hypot(cl.pred_x_m - truth[:, 0], cl.pred_y_m - truth[:, 1])
    assert np.all(pred_err[1:] < cl.search_radius_m[1:])
    assert np.all(cl.search_radius_m.between(10.0, 80.0))
    fx = fixes_table(cl)
    assert list(fx.columns[:3]) == ["frame_id", "time_s", "status"] and (fx.status == "ok").all()
    # open loop (the paper's fixed r = 30 m about the drifting prior) on frames where the truth lies
    # outside that square: every fix is wrong by metres
    far = np.flatnonzero(np.max(np.abs(prior[["x_m", "y_m"]].to_numpy() - truth), axis=1) > 35.0)
    assert len(far) >= 3
    ol = open_loop(loc, [frames[k] for k in far[-3:]], search_radius_m=30.0)
    e_ol = np.hypot(ol.x_m - truth[far[-3:], 0], ol.y_m - truth[far[-3:], 1])
    assert np.all(~np.isfinite(e_ol) | (e_ol > 5.0)), e_ol


def test_rejected_fixes_widen_the_radius_up_to_the_cap_and_say_dead_reckoning(world):
    _, smap, _ = world
    frames, prior, truth = _flight(world)
    # frames 3.. have no class map: bad_input, never usable, so nothing shrinks the covariance
    frames = frames[:3] + [FrameInput(f.frame_id, None, f.camera, f.R_enu_from_cam, f.height_m,
                                      f.prior_xy) for f in frames[3:]]  # fmt: skip
    seen, covs = [], []

    class Spy(Localizer):
        def localize(self, fr):
            seen.append(fr.search_radius_m)
            covs.append(fr.prior_cov)
            return super().localize(fr)

    conf = {"filter": {"drift_per_m": 0.03, "radius_max_m": 60.0}}
    cl = run_closed_loop(Spy(smap, None, {}), frames, prior, conf)
    np.testing.assert_allclose(seen, cl.search_radius_m.to_numpy())  # what the localiser was given
    # and the prediction's covariance: the initial one, then where no fix was taken (frames 3..)
    # the track's covariance after the frame is the prediction's
    np.testing.assert_allclose(covs[0], 10.0**2 * np.eye(2))
    P = cl[["cov_xx", "cov_xy", "cov_xy", "cov_yy"]].to_numpy().reshape(-1, 2, 2)
    np.testing.assert_allclose(np.array(covs[3:]), P[3:], rtol=1e-12)
    r = cl.search_radius_m.to_numpy()[3:]
    assert (cl.decision.iloc[3:] == "skipped_status").all()
    assert np.all(np.diff(r) >= -1e-9), "the radius must not shrink while fixes are rejected"
    assert r.max() == pytest.approx(60.0) and np.all(r <= 60.0 + 1e-9)
    st = cl.track_status.to_numpy()
    assert st[3] == "coasting" and (st[3 + 5 :] == "dead_reckoning").all()
    assert np.all(np.diff(cl.sigma_m.to_numpy()[3:]) > 0), "the covariance must keep growing"


@pytest.fixture(scope="module")
def oblique(world):
    """An oblique frame (gimbal pitch -60 deg), where a yaw error biases a translation-only fix."""
    s, smap, cam = world
    R = R_enu_from_cv_dji(90.0, -60.0, 0.0)
    C = np.array([45.0, 80.0, 80.0])
    return render_labels(s, cam, R, C), R, C, Localizer(smap, None, {"search_radius_m": 10.0})


def test_rotate_frame_yaw_is_a_rotation_about_up(oblique, world):
    lab, R, C, _ = oblique
    fr = FrameInput("f", lab, world[2], R, C[2], C[:2], np.array([0.3, 0.1]))
    g = rotate_frame_yaw(fr, 90.0)
    # rotating by 90 deg about up maps the east axis onto north
    np.testing.assert_allclose(rot_z(90.0) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(g.R_enu_from_cam[2], R[2], atol=1e-12)  # up components unchanged
    np.testing.assert_allclose(g.centre_offset_xy, [-0.1, 0.3], atol=1e-12)
    assert (
        rotate_frame_yaw(FrameInput("f", lab, world[2], None, 80.0, C[:2]), 3.0).R_enu_from_cam
        is None
    )


def test_yaw_search_recovers_an_injected_yaw_error(oblique, world):
    lab, R, C, loc = oblique
    believed = rot_z(3.0) @ R  # the onboard attitude is 3 deg off in heading
    fr = FrameInput("f", lab, world[2], believed, C[2], C[:2] + np.array([4.0, -3.0]))
    plain = loc.localize(fr)
    y = yaw_search(loc, fr)
    assert y.yaw_deg == pytest.approx(-3.0, abs=0.5)
    e_plain = float(np.linalg.norm(plain.xy - C[:2]))
    e_yaw = float(np.linalg.norm(y.result.xy - C[:2]))
    # a translation-only fix takes on the bias of the yaw error: about the footprint centroid's
    # distance from nadir times the chord of 3 deg (80 m tan 30 deg * 0.052 = 2.4 m)
    assert e_plain > 1.0
    assert e_yaw < 0.5 * e_plain and e_yaw < 0.5
    assert y.result.loss <= plain.loss + 1e-9
    assert len(y.offsets_deg) == len(set(y.offsets_deg)) == 9  # 5 + 2 + 2 attitudes searched


def test_yaw_search_keeps_bad_input_status(oblique, world):
    lab, R, C, loc = oblique
    y = yaw_search(loc, FrameInput("f", None, world[2], R, C[2], C[:2]))
    assert y.result.status == "bad_input" and y.yaw_deg == 0.0
    assert y.offsets_deg == [0.0] and all(math.isinf(v) for v in y.losses)
    with pytest.raises(ValueError, match="step > 0"):
        yaw_search(loc, FrameInput("f", lab, world[2], R, C[2], C[:2]), {"levels": [[1.0, 0.0]]})


def test_closed_loop_rejects_frames_out_of_step(world):
    _, smap, _ = world
    frames, prior, _ = _flight(world)
    with pytest.raises(ValueError, match="out of step"):
        run_closed_loop(Localizer(smap, None, {}), frames[1:4], prior)


def test_stage_runs_the_closed_loop_and_the_yaw_study(world, tmp_path):
    """``fuse_track.main`` on a flight folder written to disk: map, true class maps, prior, truth."""
    import json

    import cv2

    from lightsout.flight import FRAME_COLUMNS, Flight, Mounting, write_flight
    from lightsout.geometry.geodesy import LocalFrame
    from lightsout.semantic_map import write_map
    from lightsout.tracking import fuse_track
    from lightsout.tracking.synthetic import simulate_fixes

    s, smap, cam = world
    frames, prior, truth = _flight(world)
    k = 12  # the first 12 frames: 220 m flown, prior 33 m off at the end
    frames, prior, truth = frames[:k], prior.iloc[:k], truth[:k]

    def table(xy):
        t = pd.DataFrame({c: 0.0 for c in FRAME_COLUMNS}, index=range(k))
        t["frame_id"], t["time_s"] = prior.frame_id.to_numpy(), prior.time_s.to_numpy()
        t["x_m"], t["y_m"] = xy[:, 0], xy[:, 1]
        t["z_m"] = t["height_m"] = HEIGHT
        t["gimbal_yaw_deg"] = [90.0] * 6 + [270.0] * 6
        t["gimbal_pitch_deg"] = -90.0
        t["position_source"] = "vio"
        return t

    fl = Flight(
        tmp_path / "night", "synthetic_night", "night", LocalFrame(47.0, 8.0, 400.0),
        {"thermal": cam}, {"thermal": Mounting()}, table(prior[["x_m", "y_m"]].to_numpy()),
        table(truth),
    )  # fmt: skip
    write_flight(fl)
    lab_dir = tmp_path / "night" / "truth" / "labels" / "thermal"
    lab_dir.mkdir(parents=True, exist_ok=True)
    for f in frames:
        cv2.imwrite(str(lab_dir / f"{f.frame_id}.png"), f.labels)
    write_map(smap, tmp_path / "map")
    tt = pd.DataFrame({"frame_id": prior.frame_id, "time_s": prior.time_s,
                       "x_m": truth[:, 0], "y_m": truth[:, 1]})  # fmt: skip
    fixes = simulate_fixes(tt, np.random.default_rng(0), sigma_m=1.0, outlier_rate=0.0)
    fixes.drop(columns=["is_outlier"]).to_csv(tmp_path / "fixes.csv", index=False)
    conf = {
        "filter": {"drift_per_m": 0.15},
        "closed_loop": {"enabled": True},
        "yaw_study": {"levels_deg": [2.0], "max_frames": 1},
        "write_rrd": True,
    }
    with pytest.raises(ValueError, match="map_dir"):
        fuse_track.main(conf, tmp_path / "fixes.csv", fl.root, tmp_path / "t")
    out = fuse_track.main(
        conf, tmp_path / "fixes.csv", fl.root, tmp_path / "t", map_dir=tmp_path / "map"
    )
    for name in ("closed_loop.csv", "trajectory_closed_loop.png", "yaw_study.csv"):
        assert (out / name).stat().st_size > 0, name
    m = json.loads((out / "metrics.json").read_text())
    rows = {r["track"]: r for r in m["comparison"]}
    assert rows["closed_loop"]["rmse_2d_m"] < 1.0 < rows["drift_only"]["rmse_2d_m"]
    assert rows["closed_loop_fixes"]["coverage"] == 1.0
    assert m["closed_loop"]["search_radius_m"]["max"] <= 80.0
    # the after-flight smoothing of the closed loop, scored from the written columns
    cl_csv = pd.read_csv(out / "closed_loop.csv")
    e = np.hypot(cl_csv.smooth_x_m - truth[:, 0], cl_csv.smooth_y_m - truth[:, 1])
    assert rows["closed_loop_smoothed"]["rmse_2d_m"] == pytest.approx(
        np.sqrt(np.mean(e**2)), abs=1e-5
    )
    assert rows["closed_loop_smoothed"]["rmse_2d_m"] < 1.0
    ys = pd.read_csv(out / "yaw_study.csv")
    assert sorted(ys.search) == ["translation", "yaw"] and (ys.n_frames == 1).all()
    # the recording holds the closed-loop track next to the fused one, at stable paths
    from lightsout.recording import read_entities

    ents = read_entities(out / "track.rrd")
    assert "AnnotationContext:context" in ents.get("/", set())
    for track in ("fused", "closed_loop"):
        e = f"/world/trajectory/{track}"
        assert "LineStrips3D:strips" in ents.get(e, set()), (e, sorted(ents))
        assert "Points3D:positions" in ents.get(f"{e}/position", set()), e
        for child in ("covariance", "search"):
            assert "LineStrips3D:strips" in ents.get(f"{e}/{child}", set()), (e, child)
    assert "Points3D:positions" in ents.get("/world/trajectory/closed_loop/fixes", set())
    assert "/world/trajectory/fused/fixes" not in ents  # the batch fusion searched nothing
    smoothed = "/world/trajectory/closed_loop_smoothed"
    assert "LineStrips3D:strips" in ents.get(smoothed, set())
    assert "Points3D:positions" in ents.get(f"{smoothed}/positions", set())
