"""adapt_students end to end on the tiny twin: held-out folds, per-site students, scores, recording."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pandas as pd
import torch

from lightsout.adapt import night_set, stage
from lightsout.flight import read_flight
from lightsout.recording import read_entities
from lightsout.segmentation import train
from lightsout.semantic_map import SemanticMap, write_map

TINY = {
    "model": {"encoder": "mobilenet_v2", "input_size": 64, "in_channels": 1},
    "batch_size": 4,
    "samples_per_epoch": 8,
    "epochs": 1,
    "precision": "fp32",
}


def test_each_site_gets_a_student_that_never_saw_it(tiny_site, tmp_path):
    from lightsout.twin import sample_surface_points

    night = tiny_site / "flights" / "night"
    fl = read_flight(night)
    xyz, cls = sample_surface_points(tiny_site, spacing_m=0.5)
    labelled = write_map(SemanticMap(xyz, cls, fl.frame), tmp_path / "labelled")
    # two "sites" sharing the tiny flight; b's track has one frame too uncertain to use
    sites = {}
    for name, loose in (("a", []), ("b", [0])):
        flight = tmp_path / name / "night"
        shutil.copytree(night, flight)
        t = fl.truth[["frame_id", "x_m", "y_m"]].copy()
        t["sigma_m"], t["decision"] = 0.8, "accepted"
        t.loc[loose, "sigma_m"] = 9.0
        t.to_csv(tmp_path / name / "closed_loop.csv", index=False)
        sites[name] = {
            "flight": flight,
            "labelled_map": labelled,
            "track": tmp_path / name / "closed_loop.csv",
        }
    # a day student stand-in: one epoch on a night set, enough to have weights to start from
    night_set.main({"pose_source": "truth"}, night, labelled, tmp_path / "seed_set")
    student = train.main(TINY, tmp_path / "seed_set", tmp_path / "student", preset="cpu")
    m = stage.adapt_students(
        {"train": {"epochs": 1, "samples_per_epoch": 8, "batch_size": 4, "precision": "fp32"}},
        sites,
        [["a"], ["b"]],
        student,
        tmp_path / "out",
    )
    out = tmp_path / "out"
    n = len(fl.frames)
    assert m["sites"]["a"]["trained_on"] == ["b"] and m["sites"]["b"]["trained_on"] == ["a"]
    assert m["sites"]["a"]["frames_used"] == n and m["sites"]["b"]["frames_used"] == n - 1
    assert m["sites"]["a"]["trained_on_frames"] == {"b": n - 1}
    for k, other in ((0, "b"), (1, "a")):  # fold k's student learned only from the other site
        man = pd.read_csv(out / "folds" / str(k) / "data" / "manifest.csv", dtype=str)
        assert man.tile_id.str.startswith(f"{other}_").all() and len(man) > 0
    for site, k in (("a", 0), ("b", 1)):
        a = torch.load(out / "students" / site / "best.pt", weights_only=True)["model"]
        b = torch.load(out / "folds" / str(k) / "train" / "best.pt", weights_only=True)["model"]
        assert all(torch.equal(a[key], b[key]) for key in a)
        C = np.asarray(
            json.loads((out / "students" / site / "confusion.json").read_text())["matrix"]
        )
        np.testing.assert_allclose(C.sum(1), 1.0, atol=1e-6)
        s = m["sites"][site]
        assert 0.0 <= s["night_miou_day_student"] <= 1.0 and 0.0 <= s["night_miou_adapted"] <= 1.0
        assert s["map_labels_pixel_accuracy"] > 0.9  # the oracle map at the true poses
    assert not (tmp_path / "out.partial").exists()
    ents = read_entities(out / "adapt.rrd")
    assert any(e.startswith("/samples/a_") for e in ents) and any(
        e.startswith("/curves") for e in ents
    )
