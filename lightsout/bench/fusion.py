"""``lightsout bench fusion``: label-fusion throughput and peak memory on a synthetic city-sized cloud.

A flat synthetic "town" of ``--points`` points (random ground with roof blocks, seeded) is labelled
from ``--views`` nadir views of a lawnmower flight (``--width`` x ``--height`` label images).
Prints point-view projections per second (pairs actually projected after tile culling, and all
N x V pairs) and the process's peak resident memory. Figures are printed, never asserted.
"""

from __future__ import annotations

import argparse
import logging
import os
import resource
import time

import numpy as np

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--points", type=float, default=64e6, help="number of points (default 64e6)"
    )
    parser.add_argument("--views", type=int, default=200, help="number of views (default 200)")
    parser.add_argument("--extent", type=float, default=2000.0, help="site side in metres")
    parser.add_argument("--height", type=float, default=120.0, help="flight height in metres")
    parser.add_argument("--width-px", type=int, default=1024)
    parser.add_argument("--height-px", type=int, default=768)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)


def run(args: argparse.Namespace) -> int:
    from ..geometry.camera import camera_from_fov
    from ..geometry.rotations import R_enu_from_cv_dji
    from ..mapping.fusion import LabelledView, fuse_labels

    n, E = int(args.points), float(args.extent)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    xyz = np.empty((n, 3), np.float64)
    xyz[:, :2] = rng.uniform(-E / 2, E / 2, (n, 2))
    # roofs: 20 m blocks, every third block raised 8 m
    blk = np.floor(xyz[:, :2] / 20.0).astype(np.int64)
    roof = ((blk[:, 0] * 7 + blk[:, 1] * 13) % 3) == 0
    xyz[:, 2] = np.where(roof, 8.0, 0.0) + rng.normal(0, 0.05, n)
    del blk, roof
    cam = camera_from_fov("bench", args.width_px, args.height_px, 82.9, "rgb")
    side = int(np.ceil(np.sqrt(args.views)))
    g = np.linspace(-E / 2 * 0.9, E / 2 * 0.9, side)
    views = []
    lab_rng = np.random.default_rng(args.seed + 1)
    labels = lab_rng.integers(0, 8, (args.height_px // 16, args.width_px // 16), dtype=np.uint8)
    labels = np.kron(labels, np.ones((16, 16), np.uint8))
    for i in range(args.views):
        C = np.array([g[i % side], g[i // side % side], args.height])
        views.append(LabelledView(f"v{i}", cam, R_enu_from_cv_dji(0.0, -90.0, 0.0), C, labels))
    logger.info(
        "bench fusion: %d points, %d views made in %.1f s", n, len(views), time.perf_counter() - t0
    )
    # as the map step runs it (fuse.default_conf): no per-point vote table returned
    res = fuse_labels(xyz, views, {"num_threads": args.threads, "keep_votes": False})
    peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    s = res.stats
    print(f"points: {n:,}  views: {len(views)}  label image: {args.width_px}x{args.height_px}")
    print(
        f"fusion time: {s['seconds']:.2f} s total ({s['cpu_seconds']:.2f} CPU s), "
        f"{s['view_seconds']:.2f} s in the per-view loop, {s['setup_seconds']:.2f} s before it "
        f"(tile index, float32 copy, vote table), {s['final_seconds']:.2f} s after it (majority)"
    )
    print(f"threads: {args.threads}")
    print(f"point-view projections (after tile culling): {s['projections']:,}")
    print(f"projections per second (per-view loop): {s['projections_per_s'] / 1e6:.1f} M/s")
    print(
        f"projections per CPU second (per-view loop, {s['view_cpu_seconds']:.2f} CPU s): "
        f"{s['projections_per_cpu_s'] / 1e6:.1f} M/s"
    )
    print(f"projections per second (total time): {s['projections'] / s['seconds'] / 1e6:.1f} M/s")
    print(
        f"projections per CPU second (total, {s['cpu_seconds']:.2f} CPU s): "
        f"{s['projections'] / max(s['cpu_seconds'], 1e-9) / 1e6:.1f} M/s"
    )
    print(
        f"all N x V candidate pairs per second (total time): {n * len(views) / s['seconds'] / 1e6:.1f} M/s"
    )
    cpu = resource.getrusage(resource.RUSAGE_SELF)
    print(
        f"process CPU time: {cpu.ru_utime + cpu.ru_stime:.1f} s (host load: {os.getloadavg()[0]:.1f})"
    )
    print(f"labelled: {s['num_labelled']:,}  unlabelled: {s['num_unlabelled']:,}")
    print(f"peak resident memory: {peak_gib:.2f} GiB")
    return 0
