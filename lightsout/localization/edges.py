"""Class-specific edge sets E_k from a class-id image (the paper's "thermal segmentation edges").

A pixel of class k is an edge pixel of E_k when one of its four neighbours holds a *different valid*
class. Borders with ``IGNORE`` (no label, outside the overlap) are not semantic edges and do not
count; neither does the image border. Two implementations give the same pixels:
``class_edges_kornia`` (kornia morphology, runs on the GPU) and ``class_edges`` (OpenCV, the CPU
fast path). Tests check that they agree.
"""

from __future__ import annotations

import logging

import numpy as np

from ..taxonomy import IGNORE, NUM_CLASSES, check_labels

logger = logging.getLogger(__name__)

_CROSS = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)


def _check(labels: np.ndarray) -> np.ndarray:
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"class map must be (H, W), got shape {labels.shape}")
    if labels.dtype != np.uint8:
        raise TypeError(f"class map must be uint8 class ids, got {labels.dtype}")
    return labels


def class_edges(
    labels: np.ndarray, confidence: np.ndarray | None = None, min_confidence: float = 0.0
) -> np.ndarray:
    """Edge pixels of each class (OpenCV implementation).

    Args:
        labels: (H, W) uint8 class ids, ``IGNORE`` = no label.
        confidence: optional (H, W) per-pixel confidence in [0, 1] (float) or 0..255 (uint8).
        min_confidence: edge pixels with a lower confidence are dropped (0 keeps all).

    Returns:
        (H, W) uint8: the class id at edge pixels, ``IGNORE`` elsewhere.
    """
    labels = _check(labels)
    check_labels(labels, "class map")
    # a pixel is an edge when one of its 4 neighbours holds another valid class (the border and
    # IGNORE neighbours do not count): compare the image with its four one-pixel shifts
    pad = np.pad(labels, 1, constant_values=IGNORE)
    valid = labels != IGNORE
    edge = np.zeros(labels.shape, bool)
    h, w = labels.shape
    for dv, du in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb = pad[dv : dv + h, du : du + w]
        edge |= (nb != labels) & (nb != IGNORE)
    out = np.where(edge & valid, labels, np.uint8(IGNORE)).astype(np.uint8)
    return _apply_confidence(out, confidence, min_confidence)


def class_edges_kornia(
    labels: np.ndarray, confidence: np.ndarray | None = None, min_confidence: float = 0.0
) -> np.ndarray:
    """Edge pixels of each class, with kornia's morphology (same contract as ``class_edges``)."""
    import kornia
    import torch

    labels = _check(labels)
    check_labels(labels, "class map")
    lab = torch.from_numpy(labels.astype(np.int64))
    valid = lab != IGNORE
    onehot = torch.stack([(lab == k) for k in range(NUM_CLASSES)]).float()  # (K, H, W)
    other = (valid[None] & (onehot == 0)).float()[:, None]  # (K, 1, H, W)
    kernel = torch.from_numpy(_CROSS.astype(np.float32))
    # border_value 0: pixels outside the image are not "another class"
    near_other = kornia.morphology.dilation(other, kernel, border_type="constant", border_value=0.0)
    is_edge = (onehot > 0) & (near_other[:, 0] > 0)  # (K, H, W), at most one class per pixel
    out = np.full(labels.shape, IGNORE, np.uint8)
    any_edge = is_edge.any(0).numpy()
    out[any_edge] = is_edge.float().argmax(0).numpy()[any_edge].astype(np.uint8)
    return _apply_confidence(out, confidence, min_confidence)


def _apply_confidence(
    edges: np.ndarray, confidence: np.ndarray | None, min_confidence: float
) -> np.ndarray:
    if confidence is None or min_confidence <= 0:
        return edges
    conf = np.asarray(confidence)
    if conf.shape != edges.shape:
        raise ValueError(
            f"confidence map shape {conf.shape} does not match the class map {edges.shape}"
        )
    conf = conf.astype(np.float32) / 255.0 if conf.dtype == np.uint8 else conf.astype(np.float32)
    out = edges.copy()
    out[conf < min_confidence] = IGNORE
    return out


def edge_pixels(edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge image -> (E, 2) float64 pixel coordinates (u, v) and (E,) int64 predicted classes."""
    v, u = np.nonzero(edges != IGNORE)
    return np.stack([u, v], -1).astype(np.float64), edges[v, u].astype(np.int64)
