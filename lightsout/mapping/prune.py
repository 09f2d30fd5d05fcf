"""Edge pruning: keep only the voxels of a labelled cloud that border another class.

Stage (C) of "Lights Out": "the labeled cloud is voxelized and voxels exhibiting class transitions
between neighboring cells are retained while large single-class regions are pruned" (the paper
keeps about 4 %; its City cloud went from 64M to 3M points).

A voxel's class is the majority class of its labelled points. A voxel is kept when a voxel within
``neighbourhood`` cells (the 6 face neighbours with ``connectivity: 6``; or the full cube of that
Chebyshev radius, the 26-neighbourhood for 1), or the voxel itself, holds a different class.
Unlabelled points (``IGNORE``) never make an edge and are dropped (counted). Voxels whose class
has fewer than ``min_support`` voxels among their 26 neighbours are label specks: they are
dropped and do not count as neighbours (counted in ``num_speck_voxels``).

What the kept fraction depends on: every class boundary keeps a band about one voxel deep on each
side, so the fraction is about ``2 * voxel * (boundary length per unit area) * k``, with
``k = max(|cos|, |sin|)`` of the boundary direction (0.71 to 1, mean 0.90) for 6-connectivity and
``|cos| + |sin|`` (1 to 1.41, mean 4/pi = 1.27) for 26, plus the neighbourhoods of label specks.
Hence the defaults:

* ``voxel_size_m: auto``: the cloud's point spacing (median distance of a labelled point to its
  nearest labelled neighbour, on up to 200k points). That is the thinnest band the cloud can
  resolve; a voxel of twice the spacing about doubles the kept fraction (on the tiny twin, 1 m
  voxels on the 0.5 m dense cloud keep 15-32 %, 0.5 m voxels 10-20 %, both 26-connected), and a
  voxel below it leaves surface voxels without neighbours. The voxel grid is centred on the
  cloud's minimum corner (``round``, not ``floor``), so a gridded cloud whose spacing equals the
  voxel puts each point at a voxel centre, never on a face.
* ``connectivity: 6``: a transition between face-adjacent cells; the 26-neighbourhood also keeps
  diagonal neighbours, which widens the band of oblique boundaries and the halo of every speck
  (1.6-1.75x the points on the tiny twin's maps). The price: a transition across a height step of
  a voxel or more (slopes, kerbs, the edge of a 2.5D surface) has no face neighbour, so 6 finds
  fewer true boundaries (within 1 m of a kept point, true labels on the tiny twin: 82-96 % of the
  true boundary points with 6, 91-99 % with 26); ``connectivity: 26`` is the choice where the
  kept fraction matters less than recall.
* ``min_support: 2``: a voxel takes part only if at least two of its 26 neighbours share its class.
  Isolated one- and two-voxel specks are segmentation noise, and each would otherwise keep its
  whole neighbourhood; blocks and the interior of lines one voxel wide have two or more.
* ``step_voxels: 0``: how far above and below a voxel its horizontal face neighbours are also
  looked for. A nadir camera sees a crown or a roof edge right beside the ground it overhangs,
  but in the 2.5D cloud the two lie a height step apart, with no face neighbour between them, so
  the 6- (or 26-) neighbourhood finds no transition there. Where the teacher's labels bleed from
  the crown onto the ground (the shadows ``terrain.py`` describes), the bled band makes a
  transition on the ground and hides the gap; once the class-height rule gives that band back
  to the ground, only ``step_voxels`` finds the crown's edge. A step of ``step_voxels * voxel``
  metres is reached (40 voxels at the default maps' 1 m voxels: the twin's tallest building),
  and the voxels on both sides of it are kept. Off in the profiles: measured (with 80) in
  docs/mapping.md, "Shadows".
* ``mode_filter_passes: 0``: passes of a majority (mode) filter over the voxel classes before the
  transition test, each voxel taking the class most frequent among itself and its 26 neighbours
  (its own class wins ties), and its points taking its new class. Fused teacher labels are ragged
  along boundaries, and a ragged boundary is longer, so it keeps a wider band than the true one;
  the filter straightens it. It also erases features narrower than about two voxels (an animal,
  a footpath of one voxel). See docs/mapping.md for what it does to the kept fraction, the
  labels' agreement with the truth and the night fixes.

Configuration (``default_conf``):
    voxel_size_m: voxel edge length in metres, or ``auto`` (the point spacing, see above).
    neighbourhood: radius in voxels of the neighbourhood searched for another class.
    connectivity: 6 (axis-aligned neighbours only) or 26 (full cube of the radius).
    min_support: same-class voxels among the 26 neighbours a voxel needs to take part (0 = off).
    step_voxels: vertical reach, in voxels, of the horizontal face neighbours (0 = off; above).
    mode_filter_passes: majority-filter passes over the voxel classes before the test (0 = off).
    output: ``points`` keeps the original points of kept voxels; ``voxels`` keeps one point per
        (kept voxel, class): the centroid of that class's points, with their mean colour.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from ..config import ConfigError, merge_conf
from ..taxonomy import CLASSES, IGNORE

logger = logging.getLogger(__name__)

default_conf = {
    "voxel_size_m": "auto",
    "neighbourhood": 1,
    "connectivity": 6,
    "min_support": 2,
    "step_voxels": 0,
    "mode_filter_passes": 0,
    "output": "points",
}

AUTO_SAMPLE = 200_000  # points sampled to estimate the spacing for ``voxel_size_m: auto``


class PruneError(ValueError):
    """Bad input to edge pruning."""


@dataclass
class PruneResult:
    """Pruned cloud.

    Attributes:
        xyz: (M, 3) float64 kept points (original points or voxel-class centroids).
        cls: (M,) uint8 classes.
        rgb: (M, 3) uint8 colours.
        keep: (N,) bool mask over the input (``output: points``), else None.
        stats: counts and the retained fraction.
    """

    xyz: np.ndarray
    cls: np.ndarray
    rgb: np.ndarray
    keep: np.ndarray | None
    stats: dict = field(default_factory=dict)


def _offsets(radius: int, connectivity: int, step: int = 0) -> np.ndarray:
    """Neighbour offsets (K, 3) in voxels: the cube of ``radius`` (6: its axes only), plus the
    horizontal face neighbours at every height within ``step`` voxels."""
    r = np.arange(-radius, radius + 1)
    off = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    off = off[np.any(off != 0, 1)]
    if connectivity == 6:
        off = off[(off != 0).sum(1) == 1]
    if step > 0:
        face = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])
        dz = np.arange(-step, step + 1)
        steps = np.column_stack([np.repeat(face, len(dz), 0), np.tile(dz, len(face))])
        off = np.unique(np.concatenate([off, steps]), axis=0)
    return off


def point_spacing(xyz: np.ndarray, max_points: int = AUTO_SAMPLE, seed: int = 0) -> float:
    """Median distance from a point to its nearest neighbour (on a seeded sample of the cloud).

    Args:
        xyz: (N, 3) points, N >= 2.
        max_points: sample size: the distances are to neighbours in the whole cloud.
        seed: sampling seed.

    Returns:
        The spacing in the units of ``xyz``.

    Raises:
        PruneError: fewer than two points, or all points coincide.
    """
    from scipy.spatial import cKDTree

    if len(xyz) < 2:
        raise PruneError("voxel_size_m: auto needs at least two labelled points")
    tree = cKDTree(xyz)
    sample = xyz
    if len(xyz) > max_points:
        sample = xyz[np.random.default_rng(seed).choice(len(xyz), max_points, replace=False)]
    d, _ = tree.query(sample, k=2)
    spacing = float(np.median(d[:, 1]))
    if not spacing > 0:
        raise PruneError(
            "voxel_size_m: auto: the median nearest-neighbour distance is 0 (duplicated points); "
            "give voxel_size_m explicitly"
        )
    return spacing


def voxel_majority(codes: np.ndarray, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Majority class per voxel (ties to the lower class id).

    Args:
        codes: (N,) int64 voxel codes of labelled points (one integer per voxel).
        cls: (N,) class ids < len(CLASSES).

    Returns:
        ``(voxels (V,) sorted unique codes, vclass (V,) uint8, inverse (N,) int64)``.
    """
    voxels, inverse = np.unique(codes, return_inverse=True)
    inverse = inverse.reshape(-1)
    k = len(CLASSES)
    counts = np.bincount(inverse * k + cls.astype(np.int64), minlength=len(voxels) * k)
    return voxels, counts.reshape(-1, k).argmax(1).astype(np.uint8), inverse


def mode_filter(vclass: np.ndarray, neighbours: list[np.ndarray]) -> np.ndarray:
    """One pass of a majority filter over voxel classes.

    Args:
        vclass: (V,) uint8 class per voxel.
        neighbours: per offset, the (V,) index of each voxel's neighbour there (-1 = empty).

    Returns:
        (V,) uint8: the class most frequent among each voxel and its neighbours; where several
        classes tie, the voxel keeps its own if it is one of them, else the lowest id of them.
    """
    k = len(CLASSES)
    rows = np.arange(len(vclass))
    counts = np.zeros((len(vclass), k), np.int32)
    counts[rows, vclass] = 1
    for nb in neighbours:
        has = nb >= 0  # one neighbour per row and offset: no repeated index in the update
        counts[rows[has], vclass[nb[has]]] += 1
    out = counts.argmax(1).astype(np.uint8)
    keep_own = counts[rows, vclass] == counts[rows, out]
    return np.where(keep_own, vclass, out).astype(np.uint8)


def prune_to_class_edges(
    xyz: np.ndarray, cls: np.ndarray, rgb: np.ndarray | None = None, conf: dict | None = None
) -> PruneResult:
    """Keep the points (or voxels) of a labelled cloud that lie on a class transition.

    Args:
        xyz: (N, 3) float points.
        cls: (N,) uint8 classes (``IGNORE`` = unlabelled).
        rgb: (N, 3) uint8 colours, optional.
        conf: overrides of ``default_conf``.

    Returns:
        A ``PruneResult`` with stats ``num_input``, ``num_unlabelled_dropped``, ``num_voxels``,
        ``num_edge_voxels``, ``num_kept`` and ``kept_fraction`` (kept / input).

    Raises:
        PruneError: empty, mis-shaped or non-finite input, or no labelled point.
    """
    conf = merge_conf(default_conf, conf, "prune")
    if conf["connectivity"] not in (6, 26):
        raise ConfigError(f"prune.connectivity must be 6 or 26, got {conf['connectivity']}")
    if conf["output"] not in ("points", "voxels"):
        raise ConfigError(f"prune.output must be 'points' or 'voxels', got {conf['output']!r}")
    auto = conf["voxel_size_m"] == "auto"
    if not auto and not (
        isinstance(conf["voxel_size_m"], (int, float)) and conf["voxel_size_m"] > 0
    ):
        raise ConfigError(f"prune.voxel_size_m must be > 0 or 'auto', got {conf['voxel_size_m']!r}")
    for key, low in (
        ("neighbourhood", 1), ("min_support", 0), ("step_voxels", 0), ("mode_filter_passes", 0)
    ):  # fmt: skip
        if not isinstance(conf[key], int) or isinstance(conf[key], bool) or conf[key] < low:
            raise ConfigError(f"prune.{key} must be an integer >= {low}, got {conf[key]!r}")
    xyz = np.asarray(xyz, np.float64)
    cls = np.asarray(cls, np.uint8)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or cls.shape != (len(xyz),):
        raise PruneError(f"xyz must be (N, 3) and cls (N,), got {xyz.shape} and {cls.shape}")
    if len(xyz) == 0:
        raise PruneError("the labelled cloud is empty: nothing to prune")
    if not np.isfinite(xyz).all():
        raise PruneError(f"{int((~np.isfinite(xyz).all(1)).sum())} points are not finite")
    rgb = np.zeros((len(xyz), 3), np.uint8) if rgb is None else np.asarray(rgb, np.uint8)
    labelled = cls != IGNORE
    if not labelled.any():
        raise PruneError("no point is labelled: run label fusion with views that see the cloud")
    li = np.nonzero(labelled)[0]
    r = int(conf["neighbourhood"])
    voxel = point_spacing(xyz[li]) if auto else float(conf["voxel_size_m"])
    # voxel keys, shifted by the radius (and 1 for the support test) so that neighbours never go
    # negative, hashed into one int64; the grid is centred on the minimum corner (see module doc)
    pad = max(r, 1, int(conf["step_voxels"]))
    keys = np.floor((xyz[li] - xyz[li].min(0)) / voxel + 0.5).astype(np.int64) + pad
    span = keys.max(0) + pad + 1
    if float(span[0]) * float(span[1]) * float(span[2]) > 2**62:
        raise PruneError(f"voxel grid {span.tolist()} too large for voxel {voxel} m")

    def code(k: np.ndarray) -> np.ndarray:
        return (k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2]

    voxels, vclass, inverse = voxel_majority(code(keys), cls[li])
    vk = np.stack(
        [voxels // (span[1] * span[2]), (voxels // span[2]) % span[1], voxels % span[2]], 1
    )

    def neighbour(off: np.ndarray) -> np.ndarray:
        """(V,) index of the voxel at ``off`` from each voxel, -1 where it is empty."""
        nc = code(vk + off)
        pos = np.clip(np.searchsorted(voxels, nc), 0, len(voxels) - 1)
        return np.where(voxels[pos] == nc, pos, -1)

    passes, m = int(conf["mode_filter_passes"]), int(conf["min_support"])
    # the 26 neighbours' indices: held (26 int64 per voxel) only for the mode filter's passes,
    # and reused by the speck test; without passes they are looked up one offset at a time
    cube = [neighbour(off) for off in _offsets(1, 26)] if passes else None
    relabelled = np.zeros(len(voxels), bool)
    if passes:
        raw = vclass
        for _ in range(passes):
            vclass = mode_filter(vclass, cube)
        relabelled = vclass != raw
        cls = cls.copy()
        cls[li] = vclass[inverse]  # the points follow their voxel's filtered class
    supported = np.ones(len(voxels), bool)
    if m > 0:
        same = np.zeros(len(voxels), np.int32)
        for nb in cube if cube is not None else (neighbour(o) for o in _offsets(1, 26)):
            same += (nb >= 0) & (vclass[nb] == vclass)
        supported = same >= m
    # a voxel whose own points disagree is an edge too
    edge = np.zeros(len(voxels), bool)
    edge[inverse[cls[li] != vclass[inverse]]] = True
    for off in _offsets(r, int(conf["connectivity"]), int(conf["step_voxels"])):
        nb = neighbour(off)
        edge |= (nb >= 0) & supported[nb] & (vclass[nb] != vclass)
    edge &= supported
    stats = {
        "num_input": int(len(xyz)),
        "num_unlabelled_dropped": int((~labelled).sum()),
        "num_voxels": int(len(voxels)),
        "num_edge_voxels": int(edge.sum()),
        "num_speck_voxels": int((~supported).sum()),
        "num_relabelled_voxels": int(relabelled.sum()),
        "voxel_size_m": voxel,
        "voxel_size_auto": bool(auto),
        "neighbourhood": r,
        "connectivity": int(conf["connectivity"]),
        "min_support": m,
        "step_voxels": int(conf["step_voxels"]),
        "mode_filter_passes": passes,
        "output": conf["output"],
    }
    if conf["output"] == "points":
        keep = np.zeros(len(xyz), bool)
        keep[li[edge[inverse]]] = True
        out = PruneResult(xyz[keep], cls[keep], rgb[keep], keep, stats)
    else:
        sel = edge[inverse]
        vi, c = inverse[sel], cls[li][sel].astype(np.int64)
        pair = vi * len(CLASSES) + c
        upair, pinv = np.unique(pair, return_inverse=True)
        cnt = np.bincount(pinv).astype(np.float64)
        pts = xyz[li][sel]
        cen = np.stack([np.bincount(pinv, pts[:, k]) for k in range(3)], 1) / cnt[:, None]
        col = rgb[li][sel].astype(np.float64)
        mcol = np.stack([np.bincount(pinv, col[:, k]) for k in range(3)], 1) / cnt[:, None]
        out = PruneResult(
            cen,
            (upair % len(CLASSES)).astype(np.uint8),
            np.round(mcol).astype(np.uint8),
            None,
            stats,
        )
    stats["num_kept"] = int(len(out.xyz))
    stats["kept_fraction"] = float(len(out.xyz) / len(xyz))
    logger.info(
        "edge pruning (voxel %.3g m%s, radius %d, %d-conn., support %d): kept %d of %d points "
        "(%.2f%%), %d unlabelled dropped, %d speck voxels",
        voxel, " (auto)" if auto else "", r, conf["connectivity"], m, stats["num_kept"], len(xyz),
        100 * stats["kept_fraction"], stats["num_unlabelled_dropped"], stats["num_speck_voxels"],
    )  # fmt: skip
    return out
