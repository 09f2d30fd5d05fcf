"""Tests of the report's tracking section (lightsout.evaluation.report.tracking_section) and of
reading the track stage's outputs back (lightsout.evaluation.stage.read_tracking)."""

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from lightsout.evaluation.report import TRACK_LABELS, TrackingResult, tracking_section
from lightsout.evaluation.stage import read_tracking
from lightsout.flight import FRAME_COLUMNS, Flight, write_flight
from lightsout.geometry.camera import camera_preset
from lightsout.geometry.geodesy import LocalFrame
from lightsout.tracking import fuse_track
from lightsout.tracking.synthetic import constant_velocity_track, drifting_prior, simulate_fixes


def _md_table(lines: list[str], first_header: str) -> pd.DataFrame:
    """Parse the markdown table whose header starts with ``| first_header``."""
    block = next(ln for ln in lines if ln.lstrip("| ").startswith(first_header)).splitlines()
    cells = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in block]
    return pd.DataFrame(cells[2:], columns=cells[0])


def _comparison(rng: np.random.Generator) -> pd.DataFrame:
    rows = []
    for t in TRACK_LABELS:
        rows.append(
            {
                "track": t,
                "n_frames": 8,
                "coverage": rng.uniform(0.5, 1.0),
                "rmse_2d_m": rng.uniform(0.5, 40.0),
                "median_2d_m": rng.uniform(0.2, 30.0),
                "pct_gt_5m": rng.uniform(0, 100),
                "longest_excursion_frames": int(rng.integers(0, 8)),
                "longest_excursion_m": rng.uniform(0, 250),
            }
        )
    return pd.DataFrame(rows)


def _yaw_study() -> pd.DataFrame:
    rows = []
    for lv, (t_ms, y_ms) in ((0.0, (400.0, 3600.0)), (2.0, (500.0, 4600.0))):
        for search, ms, err in (("translation", t_ms, 1.0 + lv), ("yaw", y_ms, 0.5)):
            rows.append({
                "yaw_error_deg": lv, "search": search, "n_frames": 3, "n_ok": 3,
                "rmse_2d_m": err, "median_2d_m": 0.8 * err, "pct_gt_5m": 0.0,
                "yaw_residual_median_deg": np.nan if search == "translation" else 0.3,
                "time_ms_median": ms,
            })  # fmt: skip
    return pd.DataFrame(rows)


def test_tracking_table_holds_every_track_side_by_side(tmp_path):
    (tmp_path / "plots").mkdir()
    png = tmp_path / "in.png"
    cv2.imwrite(str(png), np.zeros((8, 8, 3), np.uint8))
    comp = _comparison(np.random.default_rng(0))
    tr = TrackingResult(
        comp,
        _yaw_study(),
        {"fused": png, "closed_loop": png},
        {"decision_counts": {"accepted": 5, "held": 1, "gated": 0},
         "search_radius_m": {"min": 10.0, "median": 20.0, "max": 61.6},
         "dead_reckoning_frames": 0},
    )  # fmt: skip
    lines, metrics, yaw, figures = tracking_section({"pier": tr}, tmp_path)
    table = _md_table(lines, "metric").set_index("metric")
    assert list(table.columns) == list(TRACK_LABELS.values())  # drift, fixes, fused, closed loop
    for _, r in comp.iterrows():
        col = table[TRACK_LABELS[r.track]]
        assert col["RMSE_2D (m)"] == f"{r.rmse_2d_m:.2f}"
        assert col["median (m)"] == f"{r.median_2d_m:.2f}"
        assert col["% > 5 m"] == f"{r.pct_gt_5m:.1f}"
        exc = col["longest excursion > 5 m (frames / m of track)"]
        assert exc == f"{r.longest_excursion_frames} / {r.longest_excursion_m:.1f}"
        assert metrics["pier"][r.track]["rmse_2d_m"] == pytest.approx(r.rmse_2d_m)
        assert metrics["pier"][r.track]["longest_excursion_m"] == pytest.approx(
            r.longest_excursion_m
        )
    assert any("held 1" in ln and "61.6" in ln for ln in lines)  # the closed loop's decisions
    # yaw study: one row per injected level, cost factor = yaw over translation time
    ys = _md_table(lines, "injected yaw (deg)")
    assert ys["injected yaw (deg)"].astype(float).tolist() == [0.0, 2.0]
    assert ys["cost factor (x)"].tolist() == ["9.0", "9.2"]
    assert yaw["pier"]["2deg"]["cost_factor"] == pytest.approx(4600.0 / 500.0)
    assert yaw["pier"]["2deg"]["translation_rmse_2d_m"] == pytest.approx(3.0)
    assert ys["translation only: RMSE_2D / median (m)"].tolist() == ["1.00 / 0.80", "3.00 / 2.40"]
    # the all-sites summary: RMSE / median of every track
    summ = _md_table(lines, "site").set_index("site")
    for _, r in comp.iterrows():
        assert summ.loc["pier", TRACK_LABELS[r.track]] == f"{r.rmse_2d_m:.2f} / {r.median_2d_m:.2f}"
    # figures copied next to the report and embedded
    assert figures == ["track_fused_pier.png", "track_closed_loop_pier.png"]
    for f in figures:
        assert (tmp_path / "plots" / f).exists()
        assert f"](plots/{f})" in "\n".join(lines)


def test_tracking_section_says_what_did_not_run(tmp_path):
    (tmp_path / "plots").mkdir()
    comp = _comparison(np.random.default_rng(1))
    comp = comp[comp.track.isin(["drift_only", "fixes_only", "fused"])]
    lines, metrics, yaw, figures = tracking_section({"city": TrackingResult(comp)}, tmp_path)
    text = "\n".join(lines)
    assert "Closed loop: not run" in text and "Yaw-injection study: not run" in text
    assert _md_table(lines, "site").loc[0, TRACK_LABELS["closed_loop"]] == "not run"
    assert set(metrics["city"]) == {"drift_only", "fixes_only", "fused"}
    assert yaw == {} and figures == []
    bad = TrackingResult(comp, _yaw_study().query("search == 'yaw'"))
    with pytest.raises(ValueError, match="translation/yaw"):
        tracking_section({"city": bad}, tmp_path)


def _flight(tmp_path, n=40):
    rng = np.random.default_rng(0)
    truth = constant_velocity_track(n, speed_mps=6.0)
    prior = drifting_prior(truth, rng, heading_bias_deg=3.0, rw_per_m=0.01)

    def table(xy):
        t = pd.DataFrame({c: 0.0 for c in FRAME_COLUMNS}, index=range(n))
        t["frame_id"], t["time_s"] = xy.frame_id.to_numpy(), xy.time_s.to_numpy()
        t["x_m"], t["y_m"] = xy.x_m.to_numpy(), xy.y_m.to_numpy()
        t["z_m"] = t["height_m"] = 120.0
        t["gimbal_pitch_deg"] = -90.0
        t["position_source"] = "vio"
        return t

    fl = Flight(
        tmp_path / "night", "synthetic_night", "night", LocalFrame(-27.47, 153.02, 10.0),
        {"thermal": camera_preset("h20t_thermal")}, {}, table(prior), table(truth),
    )  # fmt: skip
    write_flight(fl)
    fixes = simulate_fixes(truth, rng, sigma_m=1.5, outlier_rate=0.1)
    fixes.drop(columns=["is_outlier"]).to_csv(tmp_path / "fixes.csv", index=False)
    return fl.root, tmp_path / "fixes.csv"


def test_read_tracking_reads_the_track_stage_back(tmp_path):
    flight_dir, fixes_csv = _flight(tmp_path)
    root = tmp_path / "data"
    out = fuse_track.main({}, fixes_csv, flight_dir, root / "track" / "city")
    tr = read_tracking(out, root)
    ref = pd.read_csv(out / "comparison.csv")
    assert (
        tr.comparison.track.tolist()
        == ref.track.tolist()
        == ["drift_only", "fixes_only", "fused", "fused_smoothed"]
    )
    np.testing.assert_allclose(tr.comparison.rmse_2d_m, ref.rmse_2d_m, atol=1e-4)
    assert tr.yaw_study is None and tr.closed_loop is None
    assert tr.figures == {"fused": out / "trajectory.png"}
    assert (
        tr.consistency["verdict"]
        == json.loads((out / "metrics.json").read_text())["consistency"]["verdict"]
    )
    with pytest.raises(FileNotFoundError, match="'track' stage"):
        read_tracking(root / "track" / "vic", root)


def test_evo_ape_matches_an_independent_rmse(tmp_path):
    pytest.importorskip("evo", reason="evo is not installed")
    from lightsout.evaluation.report import evo_ape_rmse, write_tum

    rng = np.random.default_rng(0)
    t = np.arange(20, dtype=float)
    truth = np.column_stack([rng.uniform(0, 100, (20, 2)), np.full(20, 150.0)])
    est = truth + np.column_stack([rng.normal(0, 2.0, (20, 2)), np.zeros(20)])
    est[[3, 11]] = np.nan  # frames without a fix are left out of the TUM file, not zero-filled
    a = write_tum(tmp_path / "truth.tum", t, truth)
    b = write_tum(tmp_path / "est.tum", t, est)
    ok = np.isfinite(est[:, 0])
    expected = np.sqrt(np.mean(np.sum((est[ok, :2] - truth[ok, :2]) ** 2, axis=1)))
    assert evo_ape_rmse(a, b) == pytest.approx(expected, rel=1e-4)


def test_adaptation_section_puts_each_pass_in_its_column():
    from lightsout.adapt.summary import AdaptationResult, adaptation_section

    rng = np.random.default_rng(3)
    first, second = _comparison(rng), _comparison(rng)
    seg = {
        "trained_on_frames": {"vic": 41, "west": 0}, "frames_used": 37, "frames_in_flight": 60,
        "map_labels_miou": 0.612, "night_miou_day_student": 0.155, "night_miou_adapted": 0.402,
    }  # fmt: skip
    lines, metrics = adaptation_section({"pier": AdaptationResult(seg, first, second)})
    table = _md_table(lines, "site").set_index("site")
    f, s = first.set_index("track"), second.set_index("track")
    row = table.loc["pier"]
    assert row["student trained on (frames)"] == "vic (41), west (0)"
    assert row["own frames labelled by the map"] == "37 / 60"
    assert row["night mIoU %: day -> adapted"] == "15.5 -> 40.2"
    assert row["closed loop RMSE / median (m)"] == (
        f"{f.rmse_2d_m.closed_loop:.2f} / {f.median_2d_m.closed_loop:.2f} -> "
        f"{s.rmse_2d_m.closed_loop:.2f} / {s.median_2d_m.closed_loop:.2f}"
    )
    m = metrics["pier"]
    assert m["fixes_rmse_2d_m_first"] == pytest.approx(f.rmse_2d_m.fixes_only)
    assert m["fixes_median_2d_m_adapted"] == pytest.approx(s.median_2d_m.fixes_only)
    assert m["closed_loop_pct_gt_5m_adapted"] == pytest.approx(s.pct_gt_5m.closed_loop)
    # a second pass without a closed loop reports n/a, not the first pass's figure
    lines, metrics = adaptation_section(
        {"pier": AdaptationResult(seg, first, second[second.track != "closed_loop"])}
    )
    assert np.isnan(metrics["pier"]["closed_loop_rmse_2d_m_adapted"])
    assert "-> n/a / n/a" in _md_table(lines, "site").iloc[0]["closed loop RMSE / median (m)"]
