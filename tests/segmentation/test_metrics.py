"""Table-III metrics and confusion matrices against hand-computed references."""

from __future__ import annotations

import numpy as np
import pytest

from lightsout import taxonomy as tx
from lightsout.segmentation import metrics


class TestConfusion:
    def test_hand_example(self):
        truth = np.array([[1, 1, 1, 2], [2, 2, 255, 4]])
        pred = np.array([[1, 1, 2, 2], [2, 4, 7, 4]])
        cm = metrics.confusion_matrix(truth, pred)
        assert cm.shape == (8, 8) and cm.sum() == 7  # the ignore pixel is not counted
        assert cm[1, 1] == 2 and cm[1, 2] == 1 and cm[2, 2] == 2 and cm[2, 4] == 1 and cm[4, 4] == 1

    def test_matches_loop_reference(self):
        rng = np.random.default_rng(0)
        t = rng.integers(0, 8, 500)
        t[rng.random(500) < 0.1] = tx.IGNORE
        p = rng.integers(0, 8, 500)
        ref = np.zeros((8, 8), int)
        for a, b in zip(t, p, strict=True):
            if a != tx.IGNORE:
                ref[a, b] += 1
        np.testing.assert_array_equal(metrics.confusion_matrix(t, p), ref)

    def test_bad_input(self):
        with pytest.raises(ValueError, match="sizes differ"):
            metrics.confusion_matrix(np.zeros(3, int), np.zeros(4, int))
        with pytest.raises(ValueError, match="prediction"):
            metrics.confusion_matrix(np.zeros(3, int), np.array([0, 1, 9]))
        with pytest.raises(ValueError, match="truth"):
            metrics.confusion_matrix(np.array([0, 12, 1]), np.zeros(3, int))


class TestScores:
    def test_hand_computed(self):
        # class 1: tp 2, fn 1, fp 0 -> P 1, R 2/3, F1 0.8, IoU 2/3
        # class 2: tp 2, fn 1 (->4), fp 1 (1->2) -> P 2/3, R 2/3, F1 2/3, IoU 0.5
        # class 4: tp 1, fn 0, fp 1 -> P 0.5, R 1, F1 2/3, IoU 0.5
        truth = np.array([1, 1, 1, 2, 2, 2, 4])
        pred = np.array([1, 1, 2, 2, 2, 4, 4])
        s = metrics.scores(metrics.confusion_matrix(truth, pred))
        pc = s["per_class"]
        assert pc["building"]["precision"] == pytest.approx(1.0)
        assert pc["building"]["recall"] == pytest.approx(2 / 3)
        assert pc["building"]["f1"] == pytest.approx(0.8)
        assert pc["building"]["iou"] == pytest.approx(2 / 3)
        assert pc["impervious"]["iou"] == pytest.approx(0.5) and pc["impervious"][
            "f1"
        ] == pytest.approx(2 / 3)
        assert pc["tree"]["precision"] == pytest.approx(0.5) and pc["tree"][
            "recall"
        ] == pytest.approx(1.0)
        assert s["classes_averaged"] == ["building", "impervious", "tree"]
        assert s["mean"]["iou"] == pytest.approx((2 / 3 + 0.5 + 0.5) / 3)
        assert s["pixel_accuracy"] == pytest.approx(5 / 7)
        assert pc["water"]["iou"] is None and pc["water"]["support"] == 0

    def test_perfect(self):
        t = np.arange(8).repeat(3)
        s = metrics.scores(metrics.confusion_matrix(t, t))
        assert s["mean"] == {"precision": 1.0, "recall": 1.0, "f1": 1.0, "iou": 1.0}

    def test_animal_reported_but_not_averaged(self):
        # Table III averages seven classes; a rare Animal with IoU 0 would pull an 8-class mean down
        truth = np.array([0, 1, 1, 2, 2])
        pred = np.array([1, 1, 1, 2, 2])
        s = metrics.scores(metrics.confusion_matrix(truth, pred))
        assert s["per_class"]["animal"]["iou"] == 0.0 and s["per_class"]["animal"]["support"] == 1
        assert s["classes_averaged"] == ["building", "impervious"]
        assert s["mean"]["iou"] == pytest.approx((2 / 3 + 1.0) / 2)
        assert s["mean_all"]["iou"] == pytest.approx((0.0 + 2 / 3 + 1.0) / 3)
        assert "animal" not in metrics.format_table(s).splitlines()[-1]

    def test_present_class_never_predicted_counts_zero(self):
        s = metrics.scores(metrics.confusion_matrix(np.array([1, 6]), np.array([1, 1])))
        assert (
            s["per_class"]["water"]["recall"] == 0.0
            and s["per_class"]["water"]["precision"] is None
        )
        assert s["mean"]["precision"] == pytest.approx((0.5 + 0.0) / 2)

    def test_row_normalized(self):
        cm = np.zeros((8, 8))
        cm[1, 1], cm[1, 2], cm[2, 2] = 3, 1, 5
        C = metrics.row_normalized(cm)
        np.testing.assert_allclose(C.sum(1), 1.0)
        assert C[1, 1] == pytest.approx(0.75) and C[1, 2] == pytest.approx(0.25) and C[6, 6] == 1.0

    def test_table_text(self):
        s = metrics.scores(metrics.confusion_matrix(np.array([1, 2]), np.array([1, 2])))
        text = metrics.format_table(s, "t")
        assert "building" in text and "average" in text and "100.0" in text
