"""Semantic label fusion: project map points into segmented views, z-buffer, majority vote.

Stage (C) of "Lights Out": each 3D point is projected into the segmented daytime RGB images that
see it; occlusions are handled by a z-buffer (only points at the nearest depth of their pixel vote);
the per-view labels are fused by majority vote. Points no view labels stay unlabelled
(``taxonomy.IGNORE``) and are counted, never guessed.

Scaling: the cloud is sorted once into square XY tiles and stored as float32, one row per axis,
so a view only projects the points whose tiles fall inside its ground footprint (its frustum cut
by the cloud's height range), as contiguous slices, in chunks of ``chunk_points`` candidates;
memory stays at the cloud plus one view's candidates. Per chunk: float32 projection (numpy), the
in-image test and compaction (``flatnonzero``), the nearest depth per z-buffer cell by one
scatter-min (torch ``scatter_reduce_``), then the points within the depth tolerance add one vote to
a (class, point) counter by a plain fancy-index increment: a point votes at most once per view, so
the indices are unique and no ``ufunc.at`` is needed. The final majority is a running maximum over
the class rows. Tests check this path against a per-point reference with a dict z-buffer
(``tests/mapping/test_fusion_reference.py``).

Configuration (``default_conf``):
    chunk_points: candidate points projected per chunk (bounds the per-chunk scratch memory).
    depth_tolerance_m, depth_tolerance_rel: a point votes if its depth is within
        ``depth_tolerance_m + depth_tolerance_rel * depth`` of the z-buffer's nearest depth at its
        pixel (same surface, several points per pixel); farther points are occluded.
    zbuffer_downscale: the z-buffer is built on a grid this many times coarser than the label
        image, so a cloud sparser than the image's pixels still occludes what lies behind it.
    zbuffer_dilate: each point also occludes the z-buffer cells within this radius (a min-filter),
        so holes between sparse points do not let hidden points through (0 = off).
    tile_size_m: the XY tile size of the spatial index used to cull points outside a view.
    near_m: points closer to the camera than this are ignored.
    num_threads: torch CPU threads while fusing (0 = leave torch's setting; only the z-buffer's
        scatter and min-filter run in torch). One is the default: per-view tensors are small, and
        OpenMP threads on a loaded machine cost far more than they give (measured 50x slower per
        op with 2 threads on a busy 2-core host).
    keep_votes: return the (N, 8) vote counts (32 bytes per point); off in the map step.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..config import merge_conf
from ..geometry.camera import Camera
from ..taxonomy import CLASSES, IGNORE
from ..threads import torch_threads

logger = logging.getLogger(__name__)

NUM_CLASSES = len(CLASSES)

default_conf = {
    "chunk_points": 4_000_000,
    "depth_tolerance_m": 0.3,
    "depth_tolerance_rel": 0.005,
    "zbuffer_downscale": 2,
    "zbuffer_dilate": 1,
    "tile_size_m": 25.0,
    "near_m": 0.5,
    "num_threads": 1,
    "keep_votes": True,
}


class FusionError(ValueError):
    """Bad input to label fusion: the message names the view or array at fault."""


@dataclass
class LabelledView:
    """A segmented image with its pose.

    Attributes:
        name: identifier used in messages (e.g. the frame id).
        camera: the image's camera model (may be at a different resolution than ``labels``, if the
            aspect ratio matches; it is rescaled).
        R_world_from_cam: (3, 3) rotation, cv camera axes to world (ENU).
        centre: (3,) camera centre in the world frame.
        labels: (H, W) uint8 class ids (``IGNORE`` = no label), or a path to such a PNG.
    """

    name: str
    camera: Camera
    R_world_from_cam: np.ndarray
    centre: np.ndarray
    labels: np.ndarray | Path

    def load_labels(self) -> np.ndarray:
        if isinstance(self.labels, np.ndarray):
            lab = self.labels
        else:
            import cv2

            lab = cv2.imread(str(self.labels), cv2.IMREAD_UNCHANGED)
            if lab is None:
                raise FusionError(f"view {self.name}: cannot read label image {self.labels}")
        if lab.ndim != 2 or lab.dtype != np.uint8:
            raise FusionError(
                f"view {self.name}: labels must be (H, W) uint8 class ids, got {lab.shape} {lab.dtype}"
            )
        bad = (lab >= NUM_CLASSES) & (lab != IGNORE)
        if bad.any():
            raise FusionError(
                f"view {self.name}: {int(bad.sum())} label pixels hold ids outside the taxonomy "
                f"(0..{NUM_CLASSES - 1}, {IGNORE} = ignore), e.g. {int(lab[bad][0])}; "
                "map the segmentation's classes with lightsout.taxonomy first"
            )
        return lab


@dataclass
class FusionResult:
    """Fused labels.

    Attributes:
        cls: (N,) uint8 majority class per point (``IGNORE`` where no view labelled it).
        votes: (N, NUM_CLASSES) int32 per-class vote counts (None with ``keep_votes: False``).
        num_visible: (N,) int32 number of views in which the point passed the z-buffer.
        stats: counts and throughput (YAML-serialisable).
    """

    cls: np.ndarray
    votes: np.ndarray | None
    num_visible: np.ndarray
    stats: dict = field(default_factory=dict)


class _TileIndex:
    """Points sorted into XY tiles so that a view's candidates are a few contiguous slices."""

    _CHUNK = 8_000_000

    def __init__(self, xyz: np.ndarray, tile_size_m: float):
        # per-column reductions: numpy reduces an (N, 3) array along axis 0 far slower
        self.lo = np.array([xyz[:, k].min() for k in range(3)])
        self.hi = np.array([xyz[:, k].max() for k in range(3)])
        self.origin = self.lo.copy()
        self.ts = float(tile_size_m)
        # the largest tile index is that of the largest coordinate (floor is monotone)
        self.ntx = int(np.floor((self.hi[0] - self.origin[0]) / self.ts)) + 1
        self.nty = int(np.floor((self.hi[1] - self.origin[1]) / self.ts)) + 1
        ntiles = self.ntx * self.nty
        # numpy radix-sorts 16-bit keys: O(N) for big clouds
        dtype = np.uint16 if ntiles < 2**16 else (np.int32 if ntiles < 2**31 else np.int64)
        key = np.empty(len(xyz), dtype)
        for a in range(0, len(xyz), self._CHUNK):  # chunked: no (N, 2) int64 temporaries
            b = a + self._CHUNK
            # truncation is the floor here: coordinates minus the minimum are >= 0
            tx = ((xyz[a:b, 0] - self.origin[0]) / self.ts).astype(np.int64)
            ty = ((xyz[a:b, 1] - self.origin[1]) / self.ts).astype(np.int64)
            key[a:b] = ty * self.ntx + tx
        self.order = np.argsort(key, kind="stable")
        self.starts = np.zeros(ntiles + 1, np.int64)
        np.cumsum(np.bincount(key, minlength=ntiles), out=self.starts[1:])

    def candidates(
        self, xmin: float, xmax: float, ymin: float, ymax: float
    ) -> list[tuple[int, int]]:
        """``[start, end)`` ranges (into the sorted order) of the points whose tile overlaps the box."""
        tx0 = max(int(np.floor((xmin - self.origin[0]) / self.ts)), 0)
        tx1 = min(int(np.floor((xmax - self.origin[0]) / self.ts)), self.ntx - 1)
        ty0 = max(int(np.floor((ymin - self.origin[1]) / self.ts)), 0)
        ty1 = min(int(np.floor((ymax - self.origin[1]) / self.ts)), self.nty - 1)
        if tx1 < tx0 or ty1 < ty0:
            return []
        rows = np.arange(ty0, ty1 + 1) * self.ntx
        a, b = self.starts[rows + tx0], self.starts[rows + tx1 + 1]
        if tx0 == 0 and tx1 == self.ntx - 1:  # whole rows: one contiguous range
            return [(int(a[0]), int(b[-1]))] if b[-1] > a[0] else []
        return [(int(s), int(e)) for s, e in zip(a, b, strict=True) if e > s]


def view_footprint(
    camera: Camera, R_world_from_cam: np.ndarray, centre: np.ndarray, zmin: float, zmax: float
) -> tuple[float, float, float, float] | None:
    """XY bounding box of a view's frustum between the heights ``zmin`` and ``zmax``.

    Args:
        camera: the view's camera.
        R_world_from_cam: (3, 3) rotation.
        centre: (3,) camera centre.
        zmin, zmax: the cloud's height range (world z).

    Returns:
        ``(xmin, xmax, ymin, ymax)``, or None when the footprint is unbounded (a border ray does
        not point down, or the camera is inside the height range): then every point is a candidate.
    """
    w, h = camera.width, camera.height
    border = np.array(
        [[u, v] for u in np.linspace(-0.5, w - 0.5, 5) for v in (-0.5, h - 0.5)]
        + [[u, v] for u in (-0.5, w - 0.5) for v in np.linspace(-0.5, h - 0.5, 5)]
    )
    xy = camera.undistort_pixels(border)
    d = np.concatenate([xy, np.ones((len(xy), 1))], 1) @ np.asarray(R_world_from_cam).T
    if centre[2] <= zmax or np.any(d[:, 2] > -1e-3):
        return None
    pts = []
    for z in (zmin, zmax):
        t = (z - centre[2]) / d[:, 2]
        pts.append(centre[None, :2] + t[:, None] * d[:, :2])
    pts = np.concatenate(pts)
    return (
        float(pts[:, 0].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].min()),
        float(pts[:, 1].max()),
    )


def _camera_for_labels(view: LabelledView, lab: np.ndarray) -> Camera:
    cam = view.camera
    h, w = lab.shape
    if (w, h) == (cam.width, cam.height):
        return cam
    f = w / cam.width
    scaled = cam.scaled(f)
    if (scaled.width, scaled.height) != (w, h):
        raise FusionError(
            f"view {view.name}: label image is {w}x{h} but the camera is {cam.width}x{cam.height} "
            "(not the same aspect ratio); segment at the camera's resolution or a uniform scale of it"
        )
    return scaled


def fuse_labels(
    xyz: np.ndarray, views: list[LabelledView], conf: dict | None = None, progress: bool = True
) -> FusionResult:
    """Fuse per-view segmentation labels into a point cloud by z-buffered majority vote.

    Args:
        xyz: (N, 3) float points in the world frame of the views' poses.
        views: segmented views with poses (``LabelledView``).
        conf: overrides of ``default_conf``.
        progress: log progress every few views.

    Returns:
        A ``FusionResult``: per-point class (IGNORE = unlabelled), votes, visibility counts, and
        stats (``num_points``, ``num_views``, ``num_labelled``, ``num_unlabelled``,
        ``num_visible_points``, ``projections`` (point-view pairs projected after culling),
        ``projections_per_s`` (wall time of the per-view loop), ``projections_per_cpu_s`` (its
        process CPU time: the figure on a machine shared with other jobs), ``view_seconds``,
        ``view_cpu_seconds``, ``seconds`` and ``cpu_seconds`` (total wall and CPU time, with the
        spatial index, the float32 copy and the final vote), ``setup_seconds`` (index, copy and
        vote table, before the loop) and ``final_seconds`` (majority and reordering, after it)).

    Raises:
        FusionError: empty or non-finite cloud, no views, a view with a bad pose or label image.
    """
    conf = merge_conf(default_conf, conf, "fusion")
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise FusionError(f"xyz must be (N, 3), got {xyz.shape}")
    if len(xyz) == 0:
        raise FusionError("the point cloud is empty: nothing to label (check the reconstruction)")
    if not np.isfinite(xyz).all():  # the per-row test only when needed: it is slow on (N, 3)
        bad = ~np.isfinite(xyz).all(1)
        raise FusionError(
            f"{int(bad.sum())} of {len(xyz)} points are not finite; clean the cloud first"
        )
    if not views:
        raise FusionError("no segmented views given: cannot label the cloud")
    n = len(xyz)
    t0, c0 = time.perf_counter(), time.process_time()
    with torch_threads(conf["num_threads"]):
        index = _TileIndex(xyz, conf["tile_size_m"])
        # float32 coordinates relative to the cloud's minimum corner (< 0.1 mm rounding over
        # 5 km), in tile order and one row per axis, so a view's candidates are contiguous rows
        ref = index.origin.copy()
        pts32 = np.empty((3, n), np.float32)
        step = 1_000_000
        for a in range(0, n, step):  # chunked: no float64 copy of the whole cloud
            rows = xyz.take(index.order[a : a + step], 0)  # one random pass over the cloud
            for k in range(3):
                np.subtract(rows[:, k], ref[k], out=pts32[k, a : a + step], casting="same_kind")
        # one row of votes per class, plus a last row counting the passes on IGNORE pixels: a
        # point's column sum is the number of views in which it passed the z-buffer
        # uint16 while no count can overflow: half the memory traffic of the random increments
        counts = np.zeros((NUM_CLASSES + 1, n), np.uint16 if len(views) < 2**16 else np.int32)
        counts.fill(0)  # touch the pages now, not in the per-view loop's first increments
        projections = 0
        t_views, c_views = time.perf_counter(), time.process_time()
        setup_seconds = t_views - t0
        for i, view in enumerate(views):
            projections += _fuse_view(view, pts32, ref, index, counts, conf)
            if progress and (i + 1) % max(1, len(views) // 10) == 0:
                logger.info("fusion: %d/%d views, %.3g projections", i + 1, len(views), projections)
        view_seconds = time.perf_counter() - t_views
        view_cpu_seconds = time.process_time() - c_views
        del pts32
        t_final = time.perf_counter()
        # majority per point, one class row at a time (a strict > keeps the first maximum, so
        # ties go to the lower class id); faster than an argmax over the class axis
        best = counts[0].copy()  # (the counts are non-negative: uint16 or int32)
        cls_sorted = np.zeros(n, np.uint8)
        for k in range(1, NUM_CLASSES):
            more = counts[k] > best
            cls_sorted += more * np.uint8(k) - more * cls_sorted  # = k where more (mod 256)
            np.maximum(best, counts[k], out=best)
        unlabelled = best == 0
        cls_sorted[unlabelled] = IGNORE
        num_labelled = int(n - np.count_nonzero(unlabelled))
        del best, unlabelled
        cls = np.empty(n, np.uint8)
        cls[index.order] = cls_sorted
        vis_np = np.empty(n, np.int32)
        vis_np[index.order] = counts.sum(0, dtype=np.int32)
        if conf["keep_votes"]:
            votes_np = np.empty((n, NUM_CLASSES), np.int32)
            votes_np[index.order] = counts[:NUM_CLASSES].T
        else:
            votes_np = None
        del counts
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    final_seconds = time.perf_counter() - t_final
    stats = {
        "num_points": int(n),
        "num_views": len(views),
        "num_labelled": num_labelled,
        "num_unlabelled": int(n - num_labelled),
        "num_visible_points": int((vis_np > 0).sum()),
        "projections": int(projections),
        "seconds": round(dt, 3),
        "cpu_seconds": round(dc, 3),
        "setup_seconds": round(setup_seconds, 3),
        "final_seconds": round(final_seconds, 3),
        "view_seconds": round(view_seconds, 3),
        "view_cpu_seconds": round(view_cpu_seconds, 3),
        "projections_per_s": float(projections / max(view_seconds, 1e-9)),
        "projections_per_cpu_s": float(projections / max(view_cpu_seconds, 1e-9)),
    }
    logger.info(
        "fused %d views into %d points: %d labelled, %d unlabelled (no view labelled them)",
        len(views), n, stats["num_labelled"], stats["num_unlabelled"],
    )  # fmt: skip
    return FusionResult(cls, votes_np, vis_np, stats)


def _fuse_view(
    view: LabelledView,
    pts: np.ndarray,
    ref: np.ndarray,
    index: _TileIndex,
    counts: np.ndarray,
    conf: dict,
) -> int:
    """Project one view's candidate points, z-buffer them and add their votes. Returns #projected.

    ``pts`` is (3, N) float32 in tile order; ``counts`` (NUM_CLASSES + 1, N) int32 (the last
    row counts passes on IGNORE pixels). Element-wise work is numpy float32 (its comparisons and
    ``flatnonzero`` are an order of magnitude faster than torch's on the CPU); the z-buffer's
    scatter-min is torch's ``scatter_reduce_`` (faster than ``np.minimum.at``).
    """
    R = np.asarray(view.R_world_from_cam, np.float64)
    C = np.asarray(view.centre, np.float64).reshape(-1)
    if R.shape != (3, 3) or C.shape != (3,) or not (np.isfinite(R).all() and np.isfinite(C).all()):
        raise FusionError(
            f"view {view.name}: pose must be a finite (3, 3) rotation and (3,) centre"
        )
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-5):
        raise FusionError(f"view {view.name}: R_world_from_cam is not a rotation")
    lab = view.load_labels()
    cam = _camera_for_labels(view, lab)
    n_all = pts.shape[1]
    fp = view_footprint(cam, R, C, float(index.lo[2]), float(index.hi[2]))
    ranges = [(0, n_all)] if fp is None else index.candidates(*fp)
    chunk = int(conf["chunk_points"])
    # chunks of whole ranges (split when a range alone is larger than a chunk)
    pieces = [(a, min(a + chunk, e)) for s0, e in ranges for a in range(s0, e, chunk)]
    ncand = sum(e - a for a, e in pieces)
    if ncand == 0:
        return 0
    W, H = cam.width, cam.height
    s = int(conf["zbuffer_downscale"])
    Wc, Hc = (W + s - 1) // s, (H + s - 1) // s
    # float32 pose as python floats (numpy keeps float32 arithmetic with them)
    Rf = [[float(x) for x in row] for row in R.astype(np.float32)]
    Cf = [float(x) for x in (C - ref).astype(np.float32)]
    fx, fy, cx, cy = float(cam.fx), float(cam.fy), float(cam.cx), float(cam.cy)
    k1, k2, p1, p2, k3 = cam.dist
    near = float(conf["near_m"])
    zbuf = torch.full((Hc * Wc,), float("inf"))
    # coarse z-buffer cell of a pixel, by lookup (integer division is slow): row + column part
    cell_u = np.arange(W, dtype=np.intp) // s
    cell_v = (np.arange(H, dtype=np.intp) // s) * Wc
    # vote row per pixel: class id, or NUM_CLASSES for IGNORE (255); uint8 stays in cache
    lab_row = np.minimum(lab.reshape(-1), NUM_CLASSES)
    # group the ranges into chunks of about ``chunk`` points: slices are copied, not gathered
    groups, cur, size = [], [], 0
    for a, e in pieces:
        if cur and size + (e - a) > chunk:
            groups.append(cur)
            cur, size = [], 0
        cur.append((a, e))
        size += e - a
    if cur:
        groups.append(cur)
    parts = []
    # pass 1: project every candidate, z-buffer the nearest depth per (coarse) cell
    for grp in groups:
        if len(grp) == 1:
            X = pts[:, grp[0][0] : grp[0][1]]
        else:
            X = np.concatenate([pts[:, a:e] for a, e in grp], 1)
        d0, d1, d2 = X[0] - Cf[0], X[1] - Cf[1], X[2] - Cf[2]
        # cv camera coordinates R^T (x - C), one row of R^T at a time
        xc = d0 * Rf[0][0] + d1 * Rf[1][0] + d2 * Rf[2][0]
        yc = d0 * Rf[0][1] + d1 * Rf[1][1] + d2 * Rf[2][1]
        z = d0 * Rf[0][2] + d1 * Rf[1][2] + d2 * Rf[2][2]
        del d0, d1, d2
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            x = np.divide(xc, z, out=xc)
            y = np.divide(yc, z, out=yc)
            if cam.has_distortion:
                r2 = x * x + y * y
                radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                x, y = (
                    x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                    y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
                )
            u = x * fx
            u += cx
            u += 0.5  # floor(u) is the pixel
            v = y * fy
            v += cy
            v += 0.5
            # floor(u) in [0, W) <=> u in [0, W) (NaN fails every test)
            inside = (z > near) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        pos = np.flatnonzero(inside)  # candidates in the image, ascending
        ui = u.take(pos).astype(np.intp)  # truncation is the floor: u >= 0
        vi = v.take(pos).astype(np.intp)
        zk = z.take(pos)
        coarse = cell_v.take(vi)
        coarse += cell_u.take(ui)
        vi *= W
        vi += ui
        row = lab_row.take(vi)
        zbuf.scatter_reduce_(0, torch.from_numpy(coarse), torch.from_numpy(zk), reduce="amin")
        parts.append((grp, pos, coarse, zk, row))
    r = int(conf["zbuffer_dilate"])
    if r > 0:
        # splat: a point occludes the cells around its own, closing holes between sparse points
        # (a separable (2r+1)^2 min filter)
        zb = torch.nn.functional.pad(zbuf.view(Hc, Wc), (r, r, r, r), value=float("inf"))
        rowmin = zb[:, 0:Wc]
        for k in range(1, 2 * r + 1):
            rowmin = torch.minimum(rowmin, zb[:, k : k + Wc])
        colmin = rowmin[0:Hc]
        for k in range(1, 2 * r + 1):
            colmin = torch.minimum(colmin, rowmin[k : k + Hc])
        zbuf = colmin.reshape(-1)
    zbuf_np = zbuf.numpy()
    flat = counts.reshape(-1)
    tol_m, tol_rel = float(conf["depth_tolerance_m"]), float(conf["depth_tolerance_rel"])
    # pass 2: points within the depth tolerance of their cell's nearest depth vote
    for grp, pos, coarse, zk, row in parts:
        tol = tol_rel * zk
        tol += tol_m
        near_z = zbuf_np.take(coarse)
        near_z += tol
        sel = np.flatnonzero(zk <= near_z)
        if len(sel) == 0:
            continue
        p = pos.take(sel)  # chunk position of each voter
        if len(grp) == 1:
            p += grp[0][0]
        else:  # chunk position -> point id: add the offset of the range the position falls in
            first, last = np.array(grp, np.int64).T
            ends = np.cumsum(last - first)
            shift = first - (ends - (last - first))  # range start - its first chunk position
            p += shift.take(np.searchsorted(ends, p, side="right"))
        rk = row.take(sel).astype(np.intp)
        rk *= n_all
        p += rk
        # a point votes at most once per view, so the indices are unique: no ufunc.at needed
        flat[p] += 1
    return ncand
