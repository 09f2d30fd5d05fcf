"""``lightsout bench calibrate``: fit the covariance temperature and measure the reject flag.

On a seeded synthetic scene (``lightsout.localization.synthetic``) near-nadir frames are rendered
with true class maps, then degraded the way a night flight degrades them:

- onboard errors: yaw, pitch and roll (1-sigma degrees) and barometric height (1-sigma metres)
  perturb the attitude and height the localiser is given, not the rendering;
- segmentation errors: on a share of the frames (``--bad-seg-share``) blobs of wrong classes cover
  ``--bad-seg-area`` of the image, which is what makes single-frame fixes fail.

Frames from ``--seed`` fit the temperature (``calibrate_temperature``: the median squared
Mahalanobis distance of the temperature-1 covariances equals chi^2_2's median); frames from
``--seed + 1`` are held out and report, with the fitted temperature: the share of errors inside the
1- and 2-sigma ellipses (chi^2_2: 39.3 % and 86.5 %), the share of > 5 m errors the reject flag
(status != ok) catches, and the share of good frames it wrongly rejects. Ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import numpy as np

from ..geometry import R_enu_from_cv_dji, camera_preset
from ..localization.search import FrameInput, Localizer, calibrate_temperature
from ..localization.synthetic import edge_map, make_scene, render_labels
from ..taxonomy import NUM_CLASSES

logger = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--frames", type=int, default=30, help="frames per set (fit and held out)")
    parser.add_argument("--size-m", type=float, default=400.0, help="side of the synthetic site")
    parser.add_argument("--camera-scale", type=float, default=0.5, help="1 = 640x512")
    parser.add_argument("--height-m", type=float, default=100.0)
    parser.add_argument("--radius-m", type=float, default=30.0)
    parser.add_argument("--prior-offset-m", type=float, default=20.0, help="uniform in [-x, x]^2")
    parser.add_argument("--yaw-deg", type=float, default=0.4, help="1-sigma yaw error")
    parser.add_argument("--tilt-deg", type=float, default=0.1, help="1-sigma pitch/roll error")
    parser.add_argument("--height-err-m", type=float, default=0.5, help="1-sigma height error")
    parser.add_argument("--bad-seg-share", type=float, default=0.3, help="frames with bad masks")
    parser.add_argument("--bad-seg-area", type=float, default=0.4, help="their wrong-class area")
    parser.add_argument("--large-error-m", type=float, default=5.0)
    parser.add_argument(
        "--min-contrast", type=float, default=None, help="the weak-match gate (default: the conf's)"
    )
    parser.add_argument("--seed", type=int, default=0)


def _corrupt(labels: np.ndarray, area: float, rng: np.random.Generator) -> np.ndarray:
    """Paint random rectangles of random classes until ``area`` of the image is covered."""
    out = labels.copy()
    h, w = labels.shape
    wrong = np.zeros((h, w), bool)
    while wrong.mean() < area:
        bh, bw = rng.integers(h // 10, h // 3), rng.integers(w // 10, w // 3)
        y0, x0 = rng.integers(0, h - bh), rng.integers(0, w - bw)
        out[y0 : y0 + bh, x0 : x0 + bw] = rng.integers(0, NUM_CLASSES)
        wrong[y0 : y0 + bh, x0 : x0 + bw] = True
    return out


def _frames(scene, camera, args, seed: int) -> list[tuple[FrameInput, np.ndarray, bool]]:
    rng = np.random.default_rng(seed)
    ext = np.array(scene.extent_m)
    out = []
    for i in range(args.frames):
        C = np.r_[rng.uniform(0.2, 0.8, 2) * ext, args.height_m]
        yaw, pitch, roll = rng.uniform(-180, 180), -90 + rng.uniform(-3, 3), rng.uniform(-3, 3)
        labels = render_labels(scene, camera, R_enu_from_cv_dji(yaw, pitch, roll), C)
        bad = bool(rng.random() < args.bad_seg_share)
        if bad:
            labels = _corrupt(labels, args.bad_seg_area, rng)
        # what the localiser is told: attitude and height with onboard errors
        R = R_enu_from_cv_dji(
            yaw + rng.normal(0, args.yaw_deg),
            pitch + rng.normal(0, args.tilt_deg),
            roll + rng.normal(0, args.tilt_deg),
        )
        height = C[2] + rng.normal(0, args.height_err_m)
        prior = C[:2] + rng.uniform(-args.prior_offset_m, args.prior_offset_m, 2)
        out.append((FrameInput(f"{seed}-{i:03d}", labels, camera, R, height, prior), C[:2], bad))
    return out


def _run(loc: Localizer, frames) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
    res = [loc.localize(fr) for fr, _, _ in frames]
    err = np.array([r.xy - t for r, (_, t, _) in zip(res, frames, strict=True)])
    cov = np.array([r.cov for r in res])
    flagged = np.array([r.status != "ok" for r in res])
    bad = np.array([b for _, _, b in frames])
    return err, cov, flagged, bad, res


def run(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    k = (args.size_m / 160.0) ** 2
    scene = make_scene(args.size_m, 0.25, int(60 * k), int(6 * k), seed=args.seed)
    smap = edge_map(scene, band=2, jitter=0.4, seed=args.seed)
    camera = camera_preset("h20t_thermal").scaled(args.camera_scale)
    rng = np.random.default_rng(args.seed)
    C = 0.8 * np.eye(NUM_CLASSES) + 0.2 * rng.dirichlet(np.full(NUM_CLASSES, 0.5), NUM_CLASSES)
    C /= C.sum(1, keepdims=True)
    base = {"search_radius_m": args.radius_m}
    if args.min_contrast is not None:
        base["min_contrast"] = args.min_contrast
    fit = _frames(scene, camera, args, args.seed)
    held = _frames(scene, camera, args, args.seed + 1)
    err_f, cov_f, _, _, _ = _run(Localizer(smap, C, {**base, "temperature": 1.0}), fit)
    # fit on frames whose error is not a gross failure: the temperature describes the basin
    ok_f = np.linalg.norm(err_f, axis=1) <= args.large_error_m
    T = calibrate_temperature(err_f[ok_f], cov_f[ok_f])
    err, cov, flagged, bad, res = _run(Localizer(smap, C, {**base, "temperature": T}), held)
    e = np.linalg.norm(err, axis=1)
    est = np.isfinite(e)
    has = est & np.all(np.isfinite(cov.reshape(len(cov), -1)), 1)
    m2 = np.einsum("ni,nij,nj->n", err[has], np.linalg.inv(cov[has]), err[has])
    large, good = est & (e > args.large_error_m), est & (e <= args.large_error_m)
    out = {
        "frames_fit": len(fit),
        "frames_held_out": len(held),
        "image": f"{camera.width}x{camera.height}",
        "height_m": args.height_m,
        "onboard_errors": {
            "yaw_deg": args.yaw_deg,
            "tilt_deg": args.tilt_deg,
            "height_m": args.height_err_m,
        },
        "bad_seg": {"share": args.bad_seg_share, "area": args.bad_seg_area},
        "temperature": T,
        "min_contrast": Localizer(smap, C, base).conf["min_contrast"],
        "inside_1sigma": float(np.mean(m2 <= 1.0)) if has.any() else None,
        "inside_2sigma": float(np.mean(m2 <= 4.0)) if has.any() else None,
        "inside_expected": [0.393, 0.865],
        "error_median_m": float(np.nanmedian(e)),
        "error_p90_m": float(np.nanpercentile(e, 90)),
        "large_errors": int(large.sum()),
        "large_errors_flagged": float(flagged[large].mean()) if large.any() else None,
        "good_frames": int(good.sum()),
        "good_frames_rejected": float(flagged[good].mean()) if good.any() else None,
        "good_frames_rejected_clean_seg": float(flagged[good & ~bad].mean())
        if (good & ~bad).any()
        else None,
        "no_estimate": int((~est).sum()),
        "statuses": {s: sum(r.status == s for r in res) for s in sorted({r.status for r in res})},
        "wall_s": time.perf_counter() - t0,
    }
    pct = lambda x: "n/a" if x is None else f"{x:.0%}"  # noqa: E731
    lines = [
        f"{len(fit)} fit + {len(held)} held-out frames {out['image']} at {args.height_m:.0f} m; onboard errors yaw {args.yaw_deg} deg, pitch/roll {args.tilt_deg} deg, height {args.height_err_m} m (1-sigma); {args.bad_seg_share:.0%} of frames with {args.bad_seg_area:.0%} wrong-class area",
        f"temperature {T:.3f}; weak-match gate min_contrast = {out['min_contrast']}",
        f"held out: {pct(out['inside_1sigma'])} of errors inside 1-sigma (chi^2_2: 39%), {pct(out['inside_2sigma'])} inside 2-sigma (86%)",
        f"held out: error median {out['error_median_m']:.2f} m, p90 {out['error_p90_m']:.2f} m; statuses {out['statuses']}",
        f"reject flag: catches {pct(out['large_errors_flagged'])} of {out['large_errors']} errors > {args.large_error_m:g} m; rejects {pct(out['good_frames_rejected'])} of {out['good_frames']} good frames ({pct(out['good_frames_rejected_clean_seg'])} of those with clean masks)",
    ]
    for ln in lines:
        print(ln)  # noqa: T201 - a benchmark's job is to print its figures
    print(json.dumps(out))  # noqa: T201
    return 0
