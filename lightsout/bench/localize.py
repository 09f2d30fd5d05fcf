"""``lightsout bench localize``: fast path vs reference on the same frames, in one process.

Builds a seeded synthetic scene and pruned edge map (``lightsout.localization.synthetic``; about 3M
points at the default size), ray-casts true class maps for random near-nadir poses, and localises
each frame from a prior up to ``--prior-offset-m`` away with the fast path and, on the first
``--reference-frames`` frames, with the reference implementation. Prints per-frame latency (median,
p90), the speed-up, agreement (fraction within 0.1 m of the reference's estimate, largest
difference), errors against truth, peak memory and the hardware, then the same as one JSON line.

``--miss-frames N`` also measures how often the coarse-to-fine search misses the optimum of an
exhaustive search over the whole region at the final spacing (at ``--miss-camera-scale``, because
the exhaustive search is ~100x the work).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import resource
import time

import numpy as np
import torch

from ..geometry import R_enu_from_cv_dji, camera_preset
from ..localization.loss import FastLoss
from ..localization.search import FrameInput, Localizer, grid_around
from ..localization.synthetic import edge_map, make_scene, render_labels

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=20, help="frames for the fast path")
    parser.add_argument(
        "--reference-frames", type=int, default=3, help="of those, frames also run by the reference"
    )
    parser.add_argument(
        "--size-m",
        type=float,
        default=1500.0,
        help="side of the synthetic site (1500 m ~ 3M points)",
    )
    parser.add_argument(
        "--camera-scale",
        type=float,
        default=1.0,
        help="thermal camera resolution factor (1 = 640x512)",
    )
    parser.add_argument("--height-m", type=float, default=150.0, help="flight height above ground")
    parser.add_argument("--radius-m", type=float, default=30.0, help="search radius r")
    parser.add_argument(
        "--prior-offset-m", type=float, default=20.0, help="prior error, uniform in [-x, x]^2"
    )
    parser.add_argument("--matching", choices=["confusion", "hard"], default="confusion")
    parser.add_argument("--device", default="cpu", help="torch device of the fast path (cpu, cuda)")
    parser.add_argument(
        "--miss-frames", type=int, default=0, help="frames for the coarse-to-fine miss rate"
    )
    parser.add_argument("--miss-camera-scale", type=float, default=0.25)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--conf", action="append", default=[], metavar="KEY=VALUE",
                        help="override of the fast path's localize config (dotted keys, YAML values, "
                             "e.g. splat_tol=0.5); the reference keeps the defaults; repeatable")  # fmt: skip
    parser.add_argument(
        "--profile", action="store_true", help="print the fast path's 20 costliest functions (CPU)"
    )


def _confusion(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    C = 0.8 * np.eye(8) + 0.2 * rng.dirichlet(np.full(8, 0.5), 8)
    return C / C.sum(1, keepdims=True)


def _frames(scene, camera, n, args, rng):
    ext = np.array(scene.extent_m)
    out = []
    for i in range(n):
        C = np.r_[rng.uniform(0.15, 0.85, 2) * ext, args.height_m]
        R = R_enu_from_cv_dji(rng.uniform(-180, 180), -90 + rng.uniform(-3, 3), rng.uniform(-3, 3))
        labels = render_labels(scene, camera, R, C)
        prior = C[:2] + rng.uniform(-args.prior_offset_m, args.prior_offset_m, 2)
        out.append((FrameInput(f"{i:04d}", labels, camera, R, C[2], prior), C[:2]))
    return out


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return (
        {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)), "n": len(a)}
        if len(a)
        else {}
    )


def _hardware(device: str) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(
                (ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu
            )
    except OSError:
        pass
    hw = f"{cpu}, {os.cpu_count()} logical cores, torch {torch.__version__}"
    if device.startswith("cuda") and torch.cuda.is_available():
        hw += f", GPU {torch.cuda.get_device_name()}"
    return hw


def bench_scene(size_m: float, seed: int):
    """The benchmark's seeded synthetic site and its pruned semantic map (1500 m: 3.2M points)."""
    k = (size_m / 160.0) ** 2
    scene = make_scene(size_m, 0.25, int(60 * k), int(6 * k), seed=seed)
    return scene, edge_map(scene, band=2, jitter=0.4, seed=seed)


def run(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    scene, smap = bench_scene(args.size_m, args.seed)
    camera = (
        camera_preset("h20t_thermal").scaled(args.camera_scale)
        if args.camera_scale != 1
        else camera_preset("h20t_thermal")
    )
    frames = _frames(scene, camera, args.frames, args, rng)
    logger.info(
        "scene %.0f m, %d map points, %d frames %dx%d, built in %.1f s",
        args.size_m,
        len(smap),
        len(frames),
        camera.width,
        camera.height,
        time.perf_counter() - t0,
    )
    C = _confusion(args.seed)
    base = {"search_radius_m": args.radius_m, "loss": {"matching": args.matching}}
    from ..config import merge_conf
    from ..localization.cli import parse_overrides
    from ..localization.search import default_conf

    fast_conf = merge_conf(default_conf, {**base, "device": args.device}, "localize")
    fast = Localizer(smap, C, merge_conf(fast_conf, parse_overrides(args.conf), "localize"))
    ref = Localizer(smap, C, {**base, "backend": "reference"})
    fast.localize(frames[0][0])  # warm-up (imports, allocator)
    if args.device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    res_f, res_r = [], []
    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile(time.process_time)
        prof.enable()
    for fr, _ in frames:
        res_f.append(fast.localize(fr))
    if prof is not None:
        import pstats

        prof.disable()
        print(f"fast path profile, CPU seconds over {len(frames)} frames:")  # noqa: T201
        pstats.Stats(prof).sort_stats("cumulative").print_stats(20)
    logger.info(
        "fast path: %d frames, median %.0f ms", len(res_f), np.median([r.time_ms for r in res_f])
    )
    for i, (fr, _) in enumerate(frames[: args.reference_frames]):
        res_r.append(ref.localize(fr))
        logger.info(
            "reference frame %d/%d: %.0f ms", i + 1, args.reference_frames, res_r[-1].time_ms
        )
    truth = np.array([c for _, c in frames])
    est_f = np.array([r.xy for r in res_f])
    err_f = np.linalg.norm(est_f - truth, axis=1)
    ms_f = [r.time_ms for r in res_f]
    ms_r = [r.time_ms for r in res_r]
    nr = len(res_r)
    diff = (
        np.linalg.norm(np.array([r.xy for r in res_r]).reshape(-1, 2) - est_f[:nr], axis=1)
        if nr
        else np.zeros(0)
    )
    out = {
        "map_points": len(smap),
        "image": f"{camera.width}x{camera.height}",
        "height_m": args.height_m,
        "radius_m": args.radius_m,
        "spacings_m": fast.conf["spacings_m"],
        "matching": args.matching,
        "fast": _stats(ms_f),
        "reference": _stats(ms_r),
        "speedup_median": float(np.median(ms_r) / np.median(ms_f[:nr])) if nr else None,
        "within_0.1m_of_reference": float(np.mean(diff <= 0.1)) if nr else None,
        "max_diff_to_reference_m": float(np.nan_to_num(diff, nan=np.inf).max()) if nr else None,
        "reference_frames": nr,
        "fast_error_median_m": float(np.nanmedian(err_f)),
        "fast_error_max_m": float(np.nanmax(err_f)),
        "fast_within_0.25m_of_truth": float(np.mean(err_f <= 0.25)),
        "statuses": {
            s: sum(r.status == s for r in res_f) for s in sorted({r.status for r in res_f})
        },
        "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "device": args.device,
        "torch_threads_fast_path": fast.conf["torch_threads"],
        "fast_conf_overrides": parse_overrides(args.conf),
        "hardware": _hardware(args.device),
    }
    if args.device.startswith("cuda") and torch.cuda.is_available():
        out["peak_cuda_mib"] = torch.cuda.max_memory_allocated() / 2**20
    if args.miss_frames:
        out.update(_miss_rate(scene, smap, C, base, args, rng))
    lines = [
        f"map {out['map_points']} points, frames {out['image']} at {args.height_m:.0f} m, r = {args.radius_m} m, spacings {out['spacings_m']} m, {args.matching} matching",
        f"fast      ({args.device}): median {out['fast']['median_ms']:.1f} ms, p90 {out['fast']['p90_ms']:.1f} ms over {len(ms_f)} frames",
    ]
    if nr:
        lines += [
            f"reference (cpu):  median {out['reference']['median_ms']:.1f} ms, p90 {out['reference']['p90_ms']:.1f} ms over {nr} frames",
            f"speed-up {out['speedup_median']:.1f}x; within 0.1 m of the reference on {out['within_0.1m_of_reference']:.0%} of {nr} frames, largest difference {out['max_diff_to_reference_m']:.3f} m",
        ]
    lines += [
        f"fast error vs truth: median {out['fast_error_median_m']:.3f} m, max {out['fast_error_max_m']:.3f} m, within 0.25 m on {out['fast_within_0.25m_of_truth']:.0%}; statuses {out['statuses']}",
        f"peak RSS {out['peak_rss_mib']:.0f} MiB"
        + (f", peak CUDA {out['peak_cuda_mib']:.0f} MiB" if "peak_cuda_mib" in out else ""),
        f"hardware: {out['hardware']}",
    ]
    if args.miss_frames:
        lines.append(
            f"coarse-to-fine vs exhaustive search at {out['miss_spacing_m']} m over {out['miss_frames']} frames ({out['miss_image']}): missed (farther than the 8 neighbours of the exhaustive optimum) {out['miss_rate']:.0%}, exactly equal {out['miss_exact_fraction']:.0%}, mean |diff| {out['miss_mean_diff_m']:.3f} m"
        )
    for ln in lines:
        print(ln)  # noqa: T201 - a benchmark's job is to print its figures
    print(json.dumps(out))  # noqa: T201
    return 0


def _miss_rate(scene, smap, C, base, args, rng) -> dict:
    """Coarse-to-fine result vs the argmin of an exhaustive grid at the final spacing."""
    camera = camera_preset("h20t_thermal").scaled(args.miss_camera_scale)
    frames = _frames(scene, camera, args.miss_frames, args, rng)
    loc = Localizer(smap, C, {**base, "subgrid": False})
    spacing = loc.conf["spacings_m"][-1]
    diffs = []
    for fr, _ in frames:
        res = loc.localize(fr)
        R_cw = fr.R_enu_from_cam.T
        C0 = np.r_[fr.prior_xy, fr.height_m]
        from ..localization.search import footprint_box

        lo, hi = footprint_box(camera, fr.R_enu_from_cam, C0, loc.index.zmin, loc.index.zmax)
        region = loc.index.query_box(lo - args.radius_m, hi + args.radius_m)
        gsd = (fr.height_m - float(np.median(loc.index.xyz[region, 2]))) / camera.fx
        prob = loc._level(fr, R_cw, region, 1, fr.prior_xy, args.radius_m, gsd)
        cands, _ = grid_around(fr.prior_xy, args.radius_m, spacing)
        # the same (fast) loss over every candidate of the region: only the search differs
        loss = FastLoss(prob, loc.weights, loc.conf["loss"], args.device)(cands)["loss"]
        diffs.append(float(np.linalg.norm(cands[int(np.argmin(loss))] - res.xy)))
        logger.info(
            "miss-rate frame %d/%d: |c2f - exhaustive| = %.2f m", len(diffs), len(frames), diffs[-1]
        )
    d = np.array(diffs)
    return {
        "miss_frames": len(d),
        "miss_image": f"{camera.width}x{camera.height}",
        "miss_spacing_m": spacing,
        # a miss: the coarse-to-fine optimum is not the exhaustive one nor one of its 8 neighbours
        # (a neighbour is the same basin: the loss is flat to within noise at one grid step)
        "miss_rate": float(np.mean(d > np.sqrt(2) * spacing * 1.01)),
        "miss_exact_fraction": float(np.mean(d < 1e-6)),
        "miss_mean_diff_m": float(d.mean()),
        "miss_diffs_m": [round(x, 3) for x in d],
    }
