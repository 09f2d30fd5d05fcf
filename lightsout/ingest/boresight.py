"""The RGB-thermal boresight from clicked pixel pairs: one rotation, fitted robustly.

A DJI payload such as the H20T carries its wide RGB and its thermal camera on one gimbal, a few
centimetres apart, and DJI's metadata gives the gimbal's attitude only. The thermal camera's
small angular offset from the RGB (reference) camera, its *boresight*, is what a calibration file
would give (``mounting`` in ``lightsout.ingest.ingest_flight``). Without one, ingest would take
the identity, which costs 0.3-0.5 m at night on the twin (docs/real_flights.md).

The clicked pairs the ``align`` stage needs for its homography already hold the boresight. A
ground point seen by both cameras lies, up to the baseline's parallax, along the same direction
in both: ``d_rgb = R_rgb_from_thermal @ d_thermal`` for the undistorted unit rays ``d`` of the
two clicks. So ``fit_boresight``:

1. undistorts both clicks with their cameras' intrinsics (Brown model) into unit rays;
2. fits the rotation to every pair of clicks (two rays fix a rotation; Kabsch's SVD solution),
   over all pairs, or ``max_hypotheses`` of them drawn with a fixed seed, and keeps the one that
   most clicks agree with to ``inlier_px`` thermal pixels (RANSAC, deterministic);
3. refits on those inliers by least squares (Kabsch), ``refits`` times, re-selecting the inliers
   each time as the clicks within ``inlier_px`` or 2.5 times the inliers' median residual,
   whichever is larger (for Gaussian clicks that keeps 99% of them: a hard 3 px cut would
   truncate noisy but honest clicks and bias the fit).

The mounting of the thermal camera is then ``R_gimbal_from_thermal = R_gimbal_from_rgb @
R_rgb_from_thermal``, with the RGB camera's mounting (identity unless a calibration file says
otherwise) as the reference.

What it ignores, and says so: the baseline ``b`` turns a ray by at most ``b / Z`` at distance
``Z`` (0.02 deg for the H20T's ~4 cm at 100 m, 0.08 deg at 30 m, against boresights of a few
tenths of a degree); the fit keeps the mounting's translation as the calibration file or the
identity gives it.

What it refuses (``BoresightError``): fewer than ``min_pairs`` clicks, clicks a single rotation
cannot explain (too few inliers, or a median residual over ``max_median_px``: wrong intrinsics
in the calibration file, or clicks of different shots mixed up), and a rotation larger than
``max_angle_deg`` (no payload is mounted that crookedly: the camera ids or the intrinsics are
wrong).

Command line: ``lightsout boresight PAIRS_FLIGHT CLICKS.csv [--out calibration.yaml]`` prints the
fit, and writes a calibration file with the fitted mounting for ``lightsout ingest --calibration``
(flights ingested one by one, or a site with ``boresight: auto``).
"""

from __future__ import annotations

import argparse
import json
import logging
from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np
import yaml

from ..config import merge_conf
from ..flight import Flight, Mounting
from ..geometry.camera import Camera
from ..geometry.rotations import rotation_vector_deg

logger = logging.getLogger(__name__)

default_conf: dict = {
    "inlier_px": 3.0,  # thermal pixels: a careful click is within 1-2 px
    "min_pairs": 4,
    "min_inlier_fraction": 0.6,
    "max_median_px": 3.0,
    "max_angle_deg": 5.0,
    "max_hypotheses": 5000,  # pairs of clicks tried (all of them below ~100 clicks)
    "refits": 3,
    "seed": 0,
}


class BoresightError(ValueError):
    """Clicks that do not give a boresight; the message says what is wrong and what to check."""


@dataclass(frozen=True)
class BoresightFit:
    """A fitted rotation ``d_rgb = R_rgb_from_thermal @ d_thermal`` and how well the clicks agree.

    ``rotvec_deg``: the rotation as an axis-angle vector in the RGB camera's cv axes (degrees; the
    arguments ``lightsout.geometry.rotations.small_rotation`` takes). Residuals are in thermal
    pixels, over the inliers: a click against the RGB click's ray carried into the thermal camera.
    """

    R_rgb_from_thermal: np.ndarray
    rotvec_deg: tuple[float, float, float]
    angle_deg: float
    n_pairs: int
    n_inliers: int
    residual_median_px: float
    residual_p90_px: float
    residual_max_px: float
    inliers: np.ndarray

    def summary(self) -> dict:
        """YAML/JSON-safe figures (the rotation, its size, the residuals)."""
        return {
            "R_rgb_from_thermal": np.asarray(self.R_rgb_from_thermal).round(12).tolist(),
            "rotvec_deg": [round(float(x), 6) for x in self.rotvec_deg],
            "angle_deg": round(float(self.angle_deg), 6),
            "n_pairs": int(self.n_pairs),
            "n_inliers": int(self.n_inliers),
            "residual_px": {
                "median": round(float(self.residual_median_px), 4),
                "p90": round(float(self.residual_p90_px), 4),
                "max": round(float(self.residual_max_px), 4),
            },
        }


def rays(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """(N, 2) distorted pixels -> (N, 3) unit rays in the camera's cv frame."""
    xy = camera.undistort_pixels(np.asarray(uv, float))
    d = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def kabsch(d_to: np.ndarray, d_from: np.ndarray) -> np.ndarray:
    """Rotations minimising ``sum |d_to - R d_from|^2``; (..., N, 3) each -> (..., 3, 3)."""
    M = np.einsum("...ni,...nj->...ij", d_to, d_from)
    U, _, Vt = np.linalg.svd(M)
    s = np.sign(np.linalg.det(U @ Vt))
    D = np.zeros(M.shape)
    D[..., 0, 0] = D[..., 1, 1] = 1.0
    D[..., 2, 2] = s
    return U @ D @ Vt


def _residuals_px(
    R: np.ndarray, d_rgb: np.ndarray, uv_thermal: np.ndarray, cam_t: Camera
) -> np.ndarray:
    """(K, 3, 3) hypotheses -> (K, N) thermal-pixel distances of the carried RGB rays."""
    X = np.einsum("kji,nj->kni", R, d_rgb)  # R^T d_rgb: the RGB ray in thermal axes
    K, N = X.shape[:2]
    uv, _ = cam_t.project(X.reshape(-1, 3))
    err = np.linalg.norm(uv.reshape(K, N, 2) - uv_thermal[None], axis=2)
    return np.where(np.isfinite(err), err, np.inf)


def fit_boresight(
    uv_rgb: np.ndarray,
    uv_thermal: np.ndarray,
    cam_rgb: Camera,
    cam_thermal: Camera,
    conf: dict | None = None,
) -> BoresightFit:
    """Fit ``R_rgb_from_thermal`` to clicked pixel pairs (module docstring).

    Args:
        uv_rgb, uv_thermal: (N, 2) pixel pairs (``lightsout.segmentation.align`` CSV columns),
            each in its own camera's distorted image.
        cam_rgb, cam_thermal: the two cameras' intrinsics.
        conf: overrides of ``default_conf``.

    Raises:
        BoresightError: too few pairs, pairs one rotation cannot explain, or an implausibly large
            rotation (the message gives the figures and what to check).
    """
    conf = merge_conf(default_conf, conf, "boresight")
    uv_r, uv_t = np.asarray(uv_rgb, float), np.asarray(uv_thermal, float)
    if uv_r.shape != uv_t.shape or uv_r.ndim != 2 or uv_r.shape[1] != 2:
        raise BoresightError(
            f"pixel pairs must be two (N, 2) arrays, got {uv_r.shape}, {uv_t.shape}"
        )
    finite = np.isfinite(uv_r).all(1) & np.isfinite(uv_t).all(1)
    if not finite.all():
        raise BoresightError(f"{int((~finite).sum())} of {len(uv_r)} pixel pairs are not finite")
    n = len(uv_r)
    if n < conf["min_pairs"]:
        raise BoresightError(
            f"{n} pixel pairs; the boresight needs at least {conf['min_pairs']} (20-40 well spread)"
        )
    d_r, d_t = rays(cam_rgb, uv_r), rays(cam_thermal, uv_t)
    pairs = np.array(list(combinations(range(n), 2)))
    if len(pairs) > conf["max_hypotheses"]:
        rng = np.random.default_rng(conf["seed"])
        pairs = pairs[np.sort(rng.choice(len(pairs), conf["max_hypotheses"], replace=False))]
    R_h = kabsch(d_r[pairs], d_t[pairs])  # (K, 3, 3), one rotation per pair of clicks
    err = _residuals_px(R_h, d_r, uv_t, cam_thermal)
    inl = err < conf["inlier_px"]
    score = inl.sum(1) - np.where(inl, err, 0.0).sum(1) / (conf["inlier_px"] * n + 1.0)
    best = inl[int(np.argmax(score))]
    R = R_h[int(np.argmax(score))]
    for _ in range(conf["refits"]):
        if best.sum() < 2:
            break
        R = kabsch(d_r[best], d_t[best])
        e = _residuals_px(R[None], d_r, uv_t, cam_thermal)[0]
        best = e < max(conf["inlier_px"], 2.5 * float(np.median(e[best])))
    e = _residuals_px(R[None], d_r, uv_t, cam_thermal)[0]
    k = int(best.sum())
    if k < max(conf["min_pairs"], conf["min_inlier_fraction"] * n):
        raise BoresightError(
            f"only {k} of {n} pixel pairs agree on one rotation to {conf['inlier_px']} px: check "
            "the cameras' intrinsics (calibration file) and that each pair is one ground point"
        )
    rotvec = rotation_vector_deg(R)
    angle = float(np.linalg.norm(rotvec))
    med = float(np.median(e[best]))
    if med > conf["max_median_px"]:
        raise BoresightError(
            f"the pixel pairs fit a rotation only to {med:.2f} px (median; limit "
            f"{conf['max_median_px']} px): the intrinsics are likely wrong (calibration file)"
        )
    if angle > conf["max_angle_deg"]:
        raise BoresightError(
            f"the pixel pairs give a boresight of {angle:.2f} deg (limit {conf['max_angle_deg']}): "
            "no payload is mounted that crookedly; check the camera ids and intrinsics"
        )
    fit = BoresightFit(
        R, tuple(float(x) for x in rotvec), angle, n, k, med,
        float(np.percentile(e[best], 90)), float(e[best].max()), best,
    )  # fmt: skip
    logger.info(
        "boresight from %d of %d pixel pairs: %.3f deg (rotvec %s deg), residual median %.2f px",
        k, n, angle, np.round(rotvec, 3).tolist(), med,
    )  # fmt: skip
    return fit


def fitted_mounting(
    mountings: dict[str, Mounting], fit: BoresightFit, rgb: str = "rgb", thermal: str = "thermal"
) -> Mounting:
    """The thermal camera's mounting from a fit: the RGB camera's mounting (the reference) composed
    with the fitted rotation; the thermal mounting's translation is kept."""
    R = mountings.get(rgb, Mounting()).R_gimbal_from_cam @ fit.R_rgb_from_thermal
    return Mounting(R, mountings.get(thermal, Mounting()).t_gimbal_from_cam)


def calibration_with_boresight(
    flight: Flight, fit: BoresightFit, rgb: str = "rgb", thermal: str = "thermal"
) -> dict:
    """A calibration file's content (``ingest --calibration``): the flight's cameras and their
    mountings, the thermal one from the fit (``fitted_mounting``)."""
    out = {}
    for cid, cam in flight.cameras.items():
        m = flight.mountings.get(cid, Mounting())
        if cid == thermal:
            m = fitted_mounting(flight.mountings, fit, rgb, thermal)
        out[cid] = {**cam.to_dict(), "mounting": m.to_dict()}
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("flight", type=Path, help="a pairs flight (lightsout ingest --kind pairs)")
    p.add_argument("clicks", type=Path, help="clicked RGB-thermal pairs CSV (u_rgb, v_rgb, ...)")
    p.add_argument("--out", type=Path,
                   help="write a calibration YAML (intrinsics + mountings) for ingest --calibration")  # fmt: skip
    p.add_argument("--rgb-camera", default="rgb")
    p.add_argument("--thermal-camera", default="thermal")
    p.add_argument("--conf", type=json.loads, default={},
                   help=f"JSON overrides of the fit's settings {json.dumps(default_conf)}")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Print the fit (YAML); with ``--out``, write the calibration file."""
    from ..flight import read_flight
    from ..segmentation.align import read_correspondences

    flight = read_flight(args.flight)
    for c in (args.rgb_camera, args.thermal_camera):
        if c not in flight.cameras:
            raise SystemExit(f"{args.flight}: no camera {c!r} (cameras: {sorted(flight.cameras)})")
    uv_r, uv_t = read_correspondences(args.clicks)
    try:
        fit = fit_boresight(
            uv_r, uv_t, flight.cameras[args.rgb_camera], flight.cameras[args.thermal_camera],
            args.conf,
        )  # fmt: skip
    except BoresightError as e:
        raise SystemExit(f"{args.clicks}: no boresight: {e}") from e
    print(yaml.safe_dump({"boresight": fit.summary()}, sort_keys=False))
    if args.out:
        cal = calibration_with_boresight(flight, fit, args.rgb_camera, args.thermal_camera)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(yaml.safe_dump(cal, sort_keys=True))
        print(f"# wrote {args.out}: pass it to ingest as --calibration (ingest.calibration)")
    return 0
