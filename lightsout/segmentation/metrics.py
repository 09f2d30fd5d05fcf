"""Segmentation metrics as in the paper's Table III, and confusion matrices.

``confusion_matrix`` counts M[y, k] = #pixels with true class y predicted as k (ignore excluded).
From it, per class: precision = M[k,k] / sum_y M[y,k], recall = M[k,k] / sum_k M[y,k],
F1 = 2PR / (P + R), IoU = M[k,k] / (row + column - M[k,k]). ``mean`` is the macro mean over the
classes Table III averages (``taxonomy.TABLE_III_CLASSES``: all but Animal, which the paper
defines but does not score) that occur in the truth (support > 0); ``mean_all`` also counts Animal
where it occurs. The twin's rare animals cover a few dozen pixels of a validation set, so their IoU
is noise that would move an 8-class mean by up to 12 points. ``row_normalized`` gives
C[y, k] = P(predicted k | true y).
"""

from __future__ import annotations

import numpy as np
import torch

from .. import taxonomy as tx


def confusion_matrix(
    truth: np.ndarray | torch.Tensor,
    pred: np.ndarray | torch.Tensor,
    num_classes: int = tx.NUM_CLASSES,
) -> np.ndarray:
    """Pixel confusion counts.

    Args:
        truth: (...) integer class ids, ``IGNORE`` (255) excluded.
        pred: (...) integer predictions, same shape.
        num_classes: K.

    Returns:
        (K, K) int64, rows = truth, columns = prediction.

    Raises:
        ValueError: shapes differ, or a value outside 0..K-1 (other than ignore in ``truth``).
    """
    t = torch.as_tensor(truth).reshape(-1).long()
    p = torch.as_tensor(pred).reshape(-1).long()
    if t.shape != p.shape:
        raise ValueError(
            f"truth and prediction sizes differ: {tuple(truth.shape)} vs {tuple(pred.shape)}"
        )
    keep = t != tx.IGNORE
    t, p = t[keep], p[keep]
    if t.numel() and (t.min() < 0 or t.max() >= num_classes):
        raise ValueError(f"truth holds values outside 0..{num_classes - 1} and {tx.IGNORE}")
    if p.numel() and (p.min() < 0 or p.max() >= num_classes):
        raise ValueError(f"prediction holds values outside 0..{num_classes - 1}")
    return (
        torch.bincount(t * num_classes + p, minlength=num_classes**2)
        .reshape(num_classes, num_classes)
        .cpu()
        .numpy()
    )


def scores(
    cm: np.ndarray,
    class_names: tuple[str, ...] = tx.CLASS_NAMES,
    averaged: tuple[str, ...] = tx.TABLE_III_CLASSES,
) -> dict:
    """Per-class precision, recall, F1 and IoU (fractions) and their macro averages.

    Args:
        cm: (K, K) confusion counts from ``confusion_matrix``.
        averaged: the classes ``mean`` averages (those of them with truth); default Table III's.

    Returns:
        ``{"per_class": {name: {precision, recall, f1, iou, support, predicted}}, "mean": {...},
        "mean_all": {...}, "pixel_accuracy": float, "classes_averaged": [names]}``; a class without
        predictions has precision NaN (written as null), one without truth is left out of the means.
    """
    cm = np.asarray(cm, np.float64)
    tp = np.diag(cm)
    support, predicted = cm.sum(1), cm.sum(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        prec = np.where(predicted > 0, tp / predicted, np.nan)
        rec = np.where(support > 0, tp / support, np.nan)
        f1 = np.where((prec + rec) > 0, 2 * prec * rec / (prec + rec), 0.0)
        f1 = np.where(np.isnan(prec) | np.isnan(rec), np.where(support > 0, 0.0, np.nan), f1)
        union = support + predicted - tp
        iou = np.where(union > 0, tp / union, np.nan)
    present_any = support > 0
    present = present_any & np.isin(np.array(class_names), np.array(averaged))
    per_class = {
        n: {
            "precision": _f(prec[k]),
            "recall": _f(rec[k]),
            "f1": _f(f1[k]),
            "iou": _f(iou[k]),
            "support": int(support[k]),
            "predicted": int(predicted[k]),
        }
        for k, n in enumerate(class_names)
    }

    def macro(sel: np.ndarray) -> dict:
        if not sel.any():
            return {"precision": None, "recall": None, "f1": None, "iou": None}
        p_mean = np.nan_to_num(prec[sel], nan=0.0)  # a present class never predicted scores 0
        return {
            "precision": _f(p_mean.mean()),
            "recall": _f(rec[sel].mean()),
            "f1": _f(f1[sel].mean()),
            "iou": _f(iou[sel].mean()),
        }

    total = cm.sum()
    return {
        "per_class": per_class,
        "mean": macro(present),
        "mean_all": macro(present_any),
        "pixel_accuracy": _f(tp.sum() / total) if total else None,
        "classes_averaged": [n for k, n in enumerate(class_names) if present[k]],
        "pixels": int(total),
    }


def row_normalized(cm: np.ndarray) -> np.ndarray:
    """C[y, k] = P(predicted k | true y); rows without truth become the identity row (no evidence).

    Args:
        cm: (K, K) counts. Returns: (K, K) float64, every row sums to 1.
    """
    cm = np.asarray(cm, np.float64)
    rows = cm.sum(1, keepdims=True)
    out = np.divide(cm, rows, out=np.zeros_like(cm), where=rows > 0)
    empty = rows[:, 0] == 0
    out[empty] = np.eye(cm.shape[0])[empty]
    return out


def format_table(result: dict, title: str = "") -> str:
    """A Table-III-like text table (percent) of ``scores`` output."""
    lines = [title] if title else []
    lines.append(f"{'class':<16}{'prec':>7}{'rec':>7}{'F1':>7}{'IoU':>7}{'pixels%':>9}")
    total = max(1, result["pixels"])
    for name, s in result["per_class"].items():
        pct = lambda v: "   n/a" if v is None else f"{100 * v:6.1f}"  # noqa: E731
        lines.append(
            f"{name:<16} {pct(s['precision'])} {pct(s['recall'])} {pct(s['f1'])} {pct(s['iou'])}"
            f"{100 * s['support'] / total:9.1f}"
        )
    m = result["mean"]
    pct = lambda v: "   n/a" if v is None else f"{100 * v:6.1f}"  # noqa: E731
    lines.append(
        f"{'average*':<16} {pct(m['precision'])} {pct(m['recall'])} {pct(m['f1'])} {pct(m['iou'])}"
    )
    lines.append(
        "* over the classes Table III averages that occur: " + ", ".join(result["classes_averaged"])
    )
    return "\n".join(lines)


def _f(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)
