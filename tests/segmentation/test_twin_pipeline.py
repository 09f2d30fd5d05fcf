"""Stages A and B end to end on a tiny digital-twin site (generated once per test session)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest
import torch

from lightsout import taxonomy as tx
from lightsout.config import ConfigError
from lightsout.flight import read_flight
from lightsout.segmentation import aggregate, align, evaluate, infer, models, train

TINY = {
    "model": {"encoder": "mobilenet_v2", "input_size": 64},
    "batch_size": 4,
    "lr": 3e-3,
    "samples_per_epoch": 8,
    "epochs": 1,
    "bn_momentum": None,
}


@pytest.fixture(scope="session")
def site(tmp_path_factory):
    twin = pytest.importorskip("lightsout.twin")
    return twin.generate_site(
        tmp_path_factory.mktemp("seg_twin") / "site",
        preset="city",
        scale="tiny",
        seed=0,
        recording=False,
    )


@pytest.fixture(scope="session")
def stages(site, tmp_path_factory):
    work = tmp_path_factory.mktemp("seg_stages")
    agg = aggregate.main(
        {"tile_size": 128, "expected_sources": ["twin"], "val_fraction": 0.2},
        {"twin": site},
        work / "agg",
    )
    teacher = train.main(TINY, agg, work / "teacher")
    aligned = align.main({"crop_size": 512}, site / "flights/day_pairs", teacher, work / "aligned")
    student = train.main(
        {**TINY, "model": {**TINY["model"], "in_channels": 1}}, aligned, work / "student"
    )
    return {"work": work, "agg": agg, "teacher": teacher, "aligned": aligned, "student": student}


def test_aggregate_twin_tiles_are_truth(site, stages):
    fl = read_flight(site / "flights/day_mapping")
    man = pd.read_csv(stages["agg"] / "manifest.csv", dtype={"sample_id": str})
    cam = fl.cameras["rgb"]
    per_image = (cam.height // 128) * (cam.width // 128)
    summary = json.loads((stages["agg"] / "summary.json").read_text())["sources"]["twin"]
    assert summary["originals"] == len(fl.frames)
    assert summary["tiles"] + summary["dropped_tiles"] == len(fl.frames) * per_image
    row = man.iloc[0]
    fid = row.sample_id.removeprefix("day_mapping_")
    truth = cv2.imread(str(fl.truth_path("labels", "rgb", fid)), cv2.IMREAD_UNCHANGED)
    tile = cv2.imread(str(stages["agg"] / row.label), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(tile, truth[row.y0 : row.y0 + 128, row.x0 : row.x0 + 128])


def test_homography_aligns_true_labels(site, stages):
    """Warping the RGB camera's true labels with H_T<-R reproduces the thermal camera's labels."""
    fl = read_flight(site / "flights/day_pairs")
    hom = json.loads((stages["aligned"] / "homography.json").read_text())
    assert hom["n_inliers"] >= 0.9 * hom["n_points"] and hom["rmse_px"] < 1.0
    H = np.array(hom["H_T_from_R"])
    cam_t = fl.cameras["thermal"]
    agree = []
    for fid in fl.frames.frame_id:
        lab_r = cv2.imread(str(fl.truth_path("labels", "rgb", fid)), cv2.IMREAD_UNCHANGED)
        lab_t = cv2.imread(str(fl.truth_path("labels", "thermal", fid)), cv2.IMREAD_UNCHANGED)
        warped, valid = align.warp_rgb_to_thermal(lab_r, H, (cam_t.width, cam_t.height), 512)
        x0, y0, s = align.crop_box(cam_t.width, cam_t.height, 512)
        ref = lab_t[y0 : y0 + s, x0 : x0 + s]
        keep = valid & (ref != tx.IGNORE) & (warped != tx.IGNORE)
        assert keep.mean() > 0.5
        agree.append((warped[keep] == ref[keep]).mean())
    assert np.median(agree) > 0.9  # class boundaries differ by parallax and resampling only


def test_aligned_set(site, stages):
    fl = read_flight(site / "flights/day_pairs")
    man = aggregate.read_manifest(stages["aligned"])
    assert len(man) == len(fl.frames) and set(man.split) == {"train", "val"}
    cam_t = fl.cameras["thermal"]
    x0, y0, s = align.crop_box(cam_t.width, cam_t.height, 512)
    hom = json.loads((stages["aligned"] / "homography.json").read_text())
    summary = json.loads((stages["aligned"] / "summary.json").read_text())
    assert summary["skipped"] == 0 and summary["pseudo_label_vs_truth"]["pixels"] > 0
    for row in man.itertuples():
        th = cv2.imread(str(fl.image_path("thermal", row.tile_id)), cv2.IMREAD_GRAYSCALE)
        np.testing.assert_array_equal(
            cv2.imread(str(stages["aligned"] / row.image), cv2.IMREAD_UNCHANGED),
            th[y0 : y0 + s, x0 : x0 + s],
        )
        pseudo = cv2.imread(str(stages["aligned"] / row.label), cv2.IMREAD_UNCHANGED)
        tx.check_labels(pseudo)
        rgb = cv2.imread(str(fl.image_path("rgb", row.tile_id)))
        _, valid = align.warp_rgb_to_thermal(
            rgb, np.array(hom["H_T_from_R"]), (cam_t.width, cam_t.height), 512
        )
        assert ((pseudo == tx.IGNORE) == ~valid).all()  # ignore exactly outside the overlap


def test_unsure_teacher_pixels_become_ignore(site, stages, tmp_path):
    """``min_confidence`` blanks exactly the overlap pixels whose softmax maximum is below it."""
    # the tiny teacher is sure of nearly every pixel; its head scaled down spreads its softmax
    ckpt = torch.load(stages["teacher"], weights_only=True)
    for key in ("head.weight", "head.bias"):
        ckpt["model"][key] = ckpt["model"][key] * 0.05
    teacher = tmp_path / "soft_teacher.pt"
    torch.save(ckpt, teacher)
    model, _ = models.load_checkpoint(teacher)
    man = aggregate.read_manifest(stages["aligned"])
    conf = {}
    for row in man.itertuples():  # the teacher's softmax on the warped RGB, computed here
        rgb = cv2.cvtColor(
            cv2.imread(str(stages["aligned"] / "rgb" / f"{row.tile_id}.png")), cv2.COLOR_BGR2RGB
        )
        x = torch.from_numpy(rgb.transpose(2, 0, 1).copy())[None]
        with torch.no_grad(), models.autocast(torch.device("cpu")):  # as align runs it here
            logits = model(models.normalize(x))
        conf[row.tile_id] = torch.softmax(logits.float(), 1)[0].max(0).values.numpy()
    threshold = float(np.median(np.concatenate([c.ravel() for c in conf.values()])))
    assert 0 < threshold < 1
    full_dir = align.main({"crop_size": 512}, site / "flights/day_pairs", teacher, tmp_path / "all")
    out = align.main(
        {"crop_size": 512, "min_confidence": threshold},
        site / "flights/day_pairs",
        teacher,
        tmp_path / "sure",
    )
    n_unsure = n_valid = 0
    for row in man.itertuples():
        full = cv2.imread(str(full_dir / row.label), cv2.IMREAD_UNCHANGED)
        sure = cv2.imread(str(out / row.label), cv2.IMREAD_UNCHANGED)
        valid = full != tx.IGNORE
        # bf16 logits: allow disagreement only within a hair of the threshold
        clear = np.abs(conf[row.tile_id] - threshold) > 0.01
        unsure = valid & (conf[row.tile_id] < threshold)
        assert (sure[valid & ~unsure & clear] == full[valid & ~unsure & clear]).all()
        assert (sure[unsure & clear] == tx.IGNORE).all() and (sure[~valid] == tx.IGNORE).all()
        n_unsure += int(((sure == tx.IGNORE) & valid).sum())
        n_valid += int(valid.sum())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["low_confidence_fraction"] == pytest.approx(n_unsure / n_valid)
    assert 0.3 < summary["low_confidence_fraction"] < 0.7  # the median splits the overlap
    assert json.loads((full_dir / "summary.json").read_text())["low_confidence_fraction"] == 0
    with pytest.raises(ConfigError, match="min_confidence"):
        align.main({"min_confidence": 1.0}, site / "flights/day_pairs", teacher, tmp_path / "x")


def test_student_day_night_and_confusion(site, stages, tmp_path):
    night = site / "flights/night"
    out = evaluate.main({"crop_size": 512}, stages["student"], night, tmp_path / "night")
    m = json.loads((out / "metrics.json").read_text())
    n_night = len(read_flight(night).frames)
    assert m["source"]["frames"] == n_night and 0.0 <= m["mean"]["iou"] <= 1.0
    day = evaluate.main(
        {"reference": "truth"}, stages["student"], stages["aligned"], tmp_path / "day"
    )
    assert json.loads((day / "metrics.json").read_text())["pixels"] > 0
    sup = evaluate.main(
        {}, stages["student"], stages["aligned"], tmp_path / "sup"
    )  # pseudo-labels: C
    C = evaluate.read_confusion(sup / "confusion.json")
    np.testing.assert_allclose(C.sum(1), 1.0)
    seg = infer.main({}, stages["student"], night, tmp_path / "seg")
    idx = pd.read_csv(seg / "index.csv", dtype={"frame_id": str})
    assert len(idx) == n_night
    lab = cv2.imread(str(seg / idx.labels.iloc[0]), cv2.IMREAD_UNCHANGED)
    assert lab.shape == (
        read_flight(night).cameras["thermal"].height,
        read_flight(night).cameras["thermal"].width,
    )


def test_saved_pairs_reproduce_the_fit_and_the_recordings_hold_them(site, stages, tmp_path):
    """``correspondences.csv`` is what H was fitted to: its residuals are the fit's own figures."""
    from lightsout.recording import read_entities
    from lightsout.segmentation.recording import record_alignment, record_dataset

    d = stages["aligned"]
    hom = json.loads((d / "homography.json").read_text())
    uv_r, uv_t = align.read_correspondences(d / "correspondences.csv")
    assert (
        len(uv_r) == hom["n_points"] == hom["n_inliers"]
    )  # the twin's automatic pairs: no outlier
    err = np.linalg.norm(align.transfer(np.array(hom["H_T_from_R"]), uv_r) - uv_t, axis=1)
    assert np.median(err) == pytest.approx(hom["median_px"], abs=5e-3)  # the CSV keeps 3 decimals
    rrd = record_alignment(
        tmp_path / "align.rrd", {"city": d}, {"city": site / "flights/day_pairs"}
    )
    ents = read_entities(rrd)
    for e in (
        "thermal/points",
        "thermal/transferred",
        "rgb/points",
        "crop/pseudo_label",
        "crop/truth",
    ):
        assert f"/align/city/{e}" in ents, sorted(ents)
    ents = read_entities(record_dataset(tmp_path / "agg.rrd", stages["agg"]))
    assert {"/tiles/twin/image", "/tiles/twin/labels", "/classes/twin"} <= set(ents)


def test_merged_aligned_folder_resolves_every_path(site, stages, tmp_path):
    # the align stage merges the flights' folders: every path column, the RGB crops the student
    # distils from among them, must resolve under the merged folder
    from lightsout.segmentation import stage

    out = tmp_path / "aligned"
    stage.align_flights(
        {"crop_size": 512}, [str(site / "flights/day_pairs")], stages["teacher"], out
    )
    man = aggregate.read_manifest(out)
    for col in ("image", "label", "truth", "rgb"):
        assert all((out / p).is_file() for p in man[col]), col
    assert man.rgb.str.contains("/rgb/").all()


def test_student_soft_labels_are_the_teachers_pseudo_labels(site, stages, tmp_path):
    # the soft labels come from the teacher on the saved RGB crop: their argmax is the align
    # stage's pseudo-label, taken from the same teacher on the warped frame, wherever it labelled
    man = aggregate.read_manifest(stages["aligned"])
    fl = read_flight(site / "flights/day_pairs")
    hom = json.loads((stages["aligned"] / "homography.json").read_text())
    cam_t = fl.cameras["thermal"]
    ds = train.TileDataset(stages["aligned"], "train", 1, 64, True)
    soft = train.teacher_soft_labels(ds, stages["teacher"], torch.device("cpu"))
    for i, row in enumerate(ds.table.itertuples()):
        warped, _ = align.warp_rgb_to_thermal(
            cv2.imread(str(fl.image_path("rgb", row.tile_id))),
            np.array(hom["H_T_from_R"]),
            (cam_t.width, cam_t.height),
            512,
        )
        np.testing.assert_array_equal(cv2.imread(str(stages["aligned"] / row.rgb)), warped)
        pseudo = cv2.imread(str(stages["aligned"] / row.label), cv2.IMREAD_UNCHANGED)
        keep = pseudo != tx.IGNORE
        assert (soft[i].argmax(2)[keep] == pseudo[keep]).mean() > 0.99  # but quantised near-ties
    assert len(man[man.split == "train"]) == len(soft)
    conf = {
        **TINY,
        "model": {**TINY["model"], "in_channels": 1},
        "distill": {"teacher": str(stages["teacher"])},
    }
    best = train.main(conf, stages["aligned"], tmp_path / "student_kd")
    hist = json.loads((best.parent / "history.json").read_text())
    assert np.isfinite(hist[0]["kd_loss"]) and hist[0]["kd_loss"] > 0
