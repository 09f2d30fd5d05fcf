"""The night supervision set: which frames it takes, the labels it writes, and what it refuses."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from lightsout.adapt import night_set
from lightsout.adapt.stage import check_folds, merge_sets
from lightsout.config import ConfigError
from lightsout.flight import read_flight
from lightsout.segmentation.aggregate import read_manifest
from lightsout.semantic_map import SemanticMap, write_map
from lightsout.taxonomy import IGNORE


def test_select_frames_takes_only_confident_taken_fixes():
    track = pd.DataFrame({
        "frame_id": ["0", "1", "2", "3", "4", "5"],
        "x_m": [0.0, 1, 2, 3, np.nan, 5], "y_m": [0.0] * 6,
        "sigma_m": [0.5, 0.5, 3.0, 0.9, 0.5, 1.0],
        "decision": ["accepted", "gated", "accepted", "confirmed", "accepted", "reacquired"],
    })  # fmt: skip
    used, reasons = night_set.select_frames(track, max_sigma_m=1.5)
    assert used.frame_id.tolist() == ["0", "3", "5"]
    assert reasons == {"fix_not_taken": 1, "fix_reverted": 0, "sigma_above_max": 2}


def test_select_frames_drops_the_fix_a_revert_undid():
    """``reverted`` at frame 3 undoes the latest fix taken before it (frame 1, not the gated 2)."""
    track = pd.DataFrame({
        "frame_id": ["0", "1", "2", "3", "4"], "x_m": [0.0] * 5, "y_m": [0.0] * 5,
        "sigma_m": [0.5] * 5,
        "decision": ["accepted", "accepted", "gated", "reverted", "accepted"],
    })  # fmt: skip
    used, reasons = night_set.select_frames(track, max_sigma_m=1.5)
    assert used.frame_id.tolist() == ["0", "3", "4"]
    assert reasons == {"fix_not_taken": 1, "fix_reverted": 1, "sigma_above_max": 0}


def test_select_frames_reads_how_many_fixes_a_revert_undid():
    """A track's ``n_undone`` column: the revert at frame 3 undid frames 1 and 2 (depth 2)."""
    track = pd.DataFrame({
        "frame_id": ["0", "1", "2", "3"], "x_m": [0.0] * 4, "y_m": [0.0] * 4,
        "sigma_m": [0.5] * 4, "decision": ["accepted", "accepted", "accepted", "reverted"],
        "n_undone": [0, 0, 0, 2],
    })  # fmt: skip
    used, reasons = night_set.select_frames(track, max_sigma_m=1.5)
    assert used.frame_id.tolist() == ["0", "3"]
    assert reasons == {"fix_not_taken": 0, "fix_reverted": 2, "sigma_above_max": 0}


@pytest.fixture(scope="module")
def oracle_map(tiny_site, tmp_path_factory):
    """The twin's true top surface as a labelled map (what a perfect fusion would give)."""
    from lightsout.twin import sample_surface_points

    fl = read_flight(tiny_site / "flights" / "night")
    xyz, cls = sample_surface_points(tiny_site, spacing_m=0.5)
    return write_map(SemanticMap(xyz, cls, fl.frame), tmp_path_factory.mktemp("oracle") / "map")


def _track(fl, shift_m=0.0, sigma=0.8, decision="accepted"):
    t = fl.truth[["frame_id", "x_m", "y_m"]].copy()
    t["x_m"] += shift_m
    t["sigma_m"], t["decision"] = sigma, decision
    return t


def test_labels_at_the_tracked_pose_match_the_truth(tiny_site, oracle_map, tmp_path):
    flight = tiny_site / "flights" / "night"
    fl = read_flight(flight)
    for name, shift in (("on", 0.0), ("off", 8.0)):
        _track(fl, shift).to_csv(tmp_path / f"{name}.csv", index=False)
        night_set.main(
            {"cell_m": 0.5}, flight, oracle_map, tmp_path / name, track_csv=tmp_path / f"{name}.csv"
        )
    on = json.loads((tmp_path / "on" / "summary.json").read_text())
    off = json.loads((tmp_path / "off" / "summary.json").read_text())
    assert on["frames_used"] == len(fl.frames)
    assert on["labels_vs_truth"]["mean"]["iou"] > off["labels_vs_truth"]["mean"]["iou"] + 0.1
    man = read_manifest(tmp_path / "on")  # the aligned set's layout: the trainer reads it
    assert set(man.split) == {"train", "val"}
    fid = man.sample_id.iloc[0]
    img = cv2.imread(str(tmp_path / "on" / man.image.iloc[0]), cv2.IMREAD_UNCHANGED)
    src = cv2.imread(str(fl.image_path("thermal", fid)), cv2.IMREAD_GRAYSCALE)
    np.testing.assert_array_equal(img, src)
    lab = cv2.imread(str(tmp_path / "on" / man.label.iloc[0]), cv2.IMREAD_UNCHANGED)
    truth = cv2.imread(str(fl.truth_path("labels", "thermal", fid)), cv2.IMREAD_UNCHANGED)
    keep = (lab != IGNORE) & (truth != IGNORE)
    assert np.mean(lab[keep] == truth[keep]) > 0.9


def test_unusable_tracks_are_refused_with_reasons(tiny_site, oracle_map, tmp_path):
    flight = tiny_site / "flights" / "night"
    fl = read_flight(flight)
    _track(fl, sigma=5.0).to_csv(tmp_path / "loose.csv", index=False)
    with pytest.raises(ValueError, match="sigma_above_max"):
        night_set.main({}, flight, oracle_map, tmp_path / "a", track_csv=tmp_path / "loose.csv")
    assert not (tmp_path / "a").exists() and not (tmp_path / "a.partial").exists()
    bad = _track(fl)
    bad.loc[0, "frame_id"] = "nope"
    bad.to_csv(tmp_path / "bad.csv", index=False)
    with pytest.raises(ValueError, match="not in"):
        night_set.main({}, flight, oracle_map, tmp_path / "b", track_csv=tmp_path / "bad.csv")
    with pytest.raises(FileNotFoundError, match="closed-loop track"):
        night_set.main({}, flight, oracle_map, tmp_path / "c", track_csv=tmp_path / "none.csv")
    with pytest.raises(ConfigError, match="pose_source"):
        night_set.main({"pose_source": "gps"}, flight, oracle_map, tmp_path / "d")
    with pytest.raises(ConfigError, match="needs the closed-loop track"):
        night_set.main({}, flight, oracle_map, tmp_path / "e")


def test_truth_poses_and_merging(tiny_site, oracle_map, tmp_path):
    flight = tiny_site / "flights" / "night"
    s = night_set.main({"pose_source": "truth"}, flight, oracle_map, tmp_path / "sets" / "a")
    assert s["frames_used"] == s["frames_in_flight"] and s["not_selected"] == {}
    night_set.main({"pose_source": "truth"}, flight, oracle_map, tmp_path / "sets" / "b")
    d = merge_sets(
        {"a": tmp_path / "sets" / "a", "b": tmp_path / "sets" / "b"}, tmp_path / "f" / "0" / "d"
    )
    man = read_manifest(d)  # checks that every referenced file exists
    assert len(man) == 2 * s["frames_used"] and man.tile_id.is_unique


def test_folds_must_partition_the_sites():
    assert check_folds([["a", "c"], ["b"]], ["a", "b", "c"]) == [["a", "c"], ["b"]]
    for folds, msg in (
        ([["a", "b", "c"]], "at least two"),
        ([["a"], []], "at least two"),
        ([["a"], ["b"]], "in none \\['c'\\]"),
        ([["a", "b"], ["b", "c"]], "in two folds \\['b'\\]"),
        ([["a", "x"], ["b", "c"]], "unknown \\['x'\\]"),
    ):
        with pytest.raises(ConfigError, match=msg):
            check_folds(folds, ["a", "b", "c"])


def test_a_frame_with_nan_attitude_is_dropped_with_its_reason(tiny_site, oracle_map, tmp_path):
    import shutil

    flight = tmp_path / "night"
    shutil.copytree(tiny_site / "flights" / "night", flight)
    frames = pd.read_csv(flight / "frames.csv", dtype={"frame_id": str})
    frames.loc[2, "gimbal_pitch_deg"] = np.nan
    frames.to_csv(flight / "frames.csv", index=False)
    s = night_set.main({"pose_source": "truth"}, flight, oracle_map, tmp_path / "set")
    fid = frames.frame_id[2]
    assert {"frame_id": fid, "reason": "non-finite attitude or height"} in s["dropped"]
    assert s["frames_used"] == len(frames) - 1
    assert not (tmp_path / "set" / "images" / f"{fid}.png").exists()


def test_an_unknown_training_key_fails_before_any_work(tmp_path):
    from lightsout.adapt.stage import adapt_students

    with pytest.raises(ConfigError, match="nope"):
        adapt_students({"train": {"nope": 1}}, {"a": {}, "b": {}}, [["a"], ["b"]], "x.pt", tmp_path)
    assert not any(tmp_path.iterdir())
