"""realcheck: box coverage and lift against hand-made masks, the twin's AGC, and a run on the fixtures."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pandas as pd
import pytest

from lightsout.config import ConfigError
from lightsout.ingest.real_thermal import Box, read_voc_boxes
from lightsout.segmentation import realcheck
from lightsout.segmentation.realcheck import (
    FrameError,
    agc_stretch,
    box_stats,
    boxes_from_labels,
    coverage_summary,
    read_thermal_input,
)
from lightsout.taxonomy import IMPERVIOUS, VEHICLE

from .helpers import FIXTURES


class TestBoxStats:
    def test_hand_made_boxes(self):
        cm = np.full((40, 60), IMPERVIOUS, np.uint8)
        cm[0:10, 0:10] = VEHICLE  # box a: fully vehicle
        cm[20:30, 20:25] = VEHICLE  # box b (20..29 x 20..29): left half vehicle
        cm[35:37, 50:52] = VEHICLE  # 4 vehicle pixels outside every box
        boxes = [
            Box("Car", 0, 0, 9, 9),
            Box("Car", 20, 20, 29, 29),
            Box("Car", 55, 30, 70, 45),  # clipped to x 55..59, y 30..39: 5 x 10 px, no vehicle
            Box("Car", 100, 100, 110, 110),  # wholly outside
            Box("Person", 40, 0, 44, 4),
        ]
        rows, rates = box_stats(cm, boxes, ["Car"])
        cov = [r["vehicle_coverage"] for r in rows]
        assert cov[:3] == [1.0, 0.5, 0.0] and np.isnan(cov[3])
        assert [r["area_px"] for r in rows] == [100, 100, 50, 0, 25]
        assert rows[0]["majority_class"] == "vehicle" and rows[2]["majority_class"] == "impervious"
        assert rates["pixels_in_vehicle_boxes"] == 250
        assert rates["vehicle_in_vehicle_boxes"] == 150
        assert rates["pixels_outside_boxes"] == 40 * 60 - 275
        assert rates["vehicle_outside_boxes"] == 4
        assert realcheck._lift(rates) == pytest.approx((150 / 250) / (4 / (2400 - 275)))

    def test_summary_thresholds_and_nan(self):
        s = coverage_summary(np.array([0.0, 0.2, 0.25, 0.6, 1.0, np.nan]), [0.25, 0.5])
        assert s["n_boxes"] == 5
        assert s["covered_at_0.25"] == pytest.approx(3 / 5)
        assert s["covered_at_0.5"] == pytest.approx(2 / 5)
        assert s["mean"] == pytest.approx(2.05 / 5) and s["median"] == pytest.approx(0.25)
        assert coverage_summary(np.array([]), [0.5])["covered_at_0.5"] is None

    def test_boxes_from_labels(self):
        lab = np.full((30, 30), IMPERVIOUS, np.uint8)
        lab[2:6, 3:10] = VEHICLE
        lab[20:25, 20:22] = VEHICLE
        lab[25, 22] = VEHICLE  # diagonal neighbour: the same component under 8-connectivity
        lab[15, 15] = VEHICLE  # a 1 px speck, dropped
        boxes = boxes_from_labels(lab, VEHICLE, "Car", min_area_px=5)
        assert sorted((b.xmin, b.ymin, b.xmax, b.ymax) for b in boxes) == [
            (3, 2, 9, 5),
            (20, 20, 22, 25),
        ]
        rows, _ = box_stats(lab, boxes, ["Car"])
        assert rows[0]["vehicle_coverage"] == 1.0


class TestAgc:
    def test_removes_gain_and_offset(self):
        x = np.random.default_rng(0).normal(0, 1, (50, 60)).astype(np.float32)
        a = agc_stretch(x, (1.0, 99.0))
        b = agc_stretch(3.7 * x + 18000.0, (1.0, 99.0))  # raw counts of the same scene
        assert np.abs(a.astype(int) - b.astype(int)).max() <= 1
        assert np.mean(a == 0) == pytest.approx(0.01, abs=0.002)
        assert np.mean(a == 255) == pytest.approx(0.01, abs=0.002)

    def test_monotonic_ramp(self):
        ramp = np.arange(1000, dtype=np.float32).reshape(20, 50)
        out = agc_stretch(ramp, (1.0, 99.0)).ravel()
        assert np.all(np.diff(out.astype(int)) >= 0) and out[0] == 0 and out[-1] == 255


def _fake_predictor(monkeypatch):
    """The model is replaced by a rule: hot pixels (> 128) are vehicle, the rest impervious."""
    monkeypatch.setattr(
        "lightsout.segmentation.models.load_checkpoint",
        lambda path, device: (None, {"model": {"in_channels": 1, "input_size": 64}}),
    )

    def predict(model, img, cin, device):
        cls = np.where(img > 128, VEHICLE, IMPERVIOUS).astype(np.uint8)
        return cls, np.ones(img.shape, np.float32)

    monkeypatch.setattr("lightsout.segmentation.align.predict", predict)


VOC = """<annotation><object><name>Car</name><bndbox><xmin>10</xmin><ymin>10</ymin><xmax>29</xmax>
<ymax>29</ymax></bndbox></object><object><name>Car</name><bndbox><xmin>40</xmin><ymin>10</ymin>
<xmax>59</xmax><ymax>29</ymax></bndbox></object><object><name>Person</name><bndbox><xmin>2</xmin>
<ymin>40</ymin><xmax>5</xmax><ymax>43</ymax></bndbox></object></annotation>"""


class TestMain:
    def _folder(self, tmp_path):
        d = tmp_path / "img"
        d.mkdir(parents=True)
        img = np.full((48, 64), 60, np.uint8)
        img[10:30, 10:30] = 220  # car 1 hot all over
        img[10:30, 40:50] = 220  # car 2 hot on its left half
        cv2.imwrite(str(d / "a.png"), img)
        (d / "a.xml").write_text(VOC)
        cv2.imwrite(str(d / "b.png"), np.full((48, 64), 30, np.uint8))  # no boxes, no hot pixels
        (d / "notes.txt").write_text("not an image")
        return d

    @pytest.mark.parametrize("scale", [1.0, 0.5])
    def test_known_answers(self, tmp_path, monkeypatch, scale):
        import torch

        _fake_predictor(monkeypatch)
        threads = torch.get_num_threads()
        out = realcheck.main({"scale": scale}, "x.pt", self._folder(tmp_path), tmp_path / "out")
        # its num_threads (1 by default) is its own: the caller's setting comes back (it used to
        # leak, and the next module's training ran on one thread)
        assert torch.get_num_threads() == threads
        m = json.loads((out / "metrics.json").read_text())
        assert m["n_ok"] == 2 and m["n_failed"] == 0 and m["not_images"] == ["notes.txt"]
        vb = m["vehicle_boxes"]
        assert vb["n_boxes"] == 2
        assert vb["covered_at_0.25"] == 1.0 and vb["covered_at_0.5"] == 1.0
        assert vb["mean"] == pytest.approx(0.75, abs=0.03)  # 1 and 0.5 (resampling blurs edges)
        assert m["vehicle_rate_outside_boxes"] == 0.0 and m["vehicle_lift"] is None
        assert m["person_boxes_vs_animal"]["covered_at_0.5"] == 0.0
        lab = cv2.imread(str(out / "labels" / "a.png"), cv2.IMREAD_UNCHANGED)
        assert lab.shape == (48, 64)  # measured at the image's own size whatever the scale
        total_vehicle = (20 * 20 + 20 * 10) / (2 * 48 * 64)
        assert m["class_distribution"]["vehicle"] == pytest.approx(total_vehicle, rel=0.05)
        boxes = pd.read_csv(out / "boxes.csv")
        assert list(boxes.name) == ["Car", "Car", "Person"]
        assert (out / "sheet.png").exists()
        with pytest.raises(FileExistsError):
            realcheck.main({}, "x.pt", self._folder(tmp_path / "again"), out)

    def test_raw_mode_fails_per_frame_with_reason(self, tmp_path, monkeypatch):
        _fake_predictor(monkeypatch)
        out = realcheck.main({"input": "raw_agc"}, "x.pt", self._folder(tmp_path), tmp_path / "o")
        m = json.loads((out / "metrics.json").read_text())
        assert m["n_ok"] == 0 and m["n_failed"] == 2
        assert all("not a JPEG" in f["reason"] for f in m["failures"])

    def test_bad_config_and_rgb_model(self, tmp_path, monkeypatch):
        _fake_predictor(monkeypatch)
        d = self._folder(tmp_path)
        with pytest.raises(ValueError, match="input"):
            realcheck.main({"input": "palette"}, "x.pt", d, tmp_path / "o1")
        with pytest.raises(ConfigError, match="gamma"):
            realcheck.main({"gamma": 2}, "x.pt", d, tmp_path / "o2")
        monkeypatch.setattr(
            "lightsout.segmentation.models.load_checkpoint",
            lambda path, device: (None, {"model": {"in_channels": 3}}),
        )
        with pytest.raises(ValueError, match="not a student"):
            realcheck.main({}, "x.pt", d, tmp_path / "o3")


def _fixture(*parts):
    p = FIXTURES.joinpath("thermal", *parts)
    if not p.is_dir():
        pytest.skip(f"{p} is absent (shared fixtures not mounted)")
    return p


class TestFixtures:
    def test_hituav_boxes_and_frames(self, tmp_path, monkeypatch):
        d = _fixture("night_hituav")
        _fake_predictor(monkeypatch)
        out = realcheck.main({}, "x.pt", d, tmp_path / "o")
        m = json.loads((out / "metrics.json").read_text())
        n_car = sum(b.name == "Car" for x in d.glob("*.xml") for b in read_voc_boxes(x))
        n_person = sum(b.name == "Person" for x in d.glob("*.xml") for b in read_voc_boxes(x))
        assert m["n_ok"] == len(list(d.glob("*.jpg"))) and m["n_failed"] == 0
        assert m["vehicle_boxes"]["n_boxes"] == n_car > 0
        assert m["person_boxes_vs_animal"]["n_boxes"] == n_person > 0
        per = pd.read_csv(out / "per_image.csv")
        assert set(zip(per.width, per.height, strict=True)) == {(640, 512)}

    def test_raw_counts_of_rjpegs(self):
        d = _fixture("m2ea_guangzhou")
        for p in sorted(d.glob("*.JPG")):
            raw = read_thermal_input(p, "raw_agc", (1.0, 99.0))
            shown = read_thermal_input(p, "display", (1.0, 99.0))
            assert raw.shape == shown.shape == (512, 640)
            assert 0.005 < np.mean(raw == 255) < 0.03  # stretched like the twin
        with pytest.raises(FrameError, match="no DJI raw"):
            read_thermal_input(next(_fixture("night_hituav").glob("*.jpg")), "raw_agc", (1.0, 99.0))
