"""RGB-thermal alignment and teacher pseudo-labels (stage B of the paper).

The RGB and thermal cameras share a gimbal with a baseline that is small against the flight
height, so one global homography ``H_T_from_R`` (thermal pixel ~ H @ RGB pixel, homogeneous,
OpenCV pixel-centre convention) maps RGB pixels into the thermal image for the whole data set.

- ``fit_homography``: a robust (RANSAC) fit from point correspondences, refusing fewer than 4 or
  degenerate (collinear, coincident) points with the reason; reports the reprojection error.
- Correspondences come from a CSV a user fills (``read_correspondences``; columns ``u_rgb, v_rgb,
  u_thermal, v_thermal`` and an optional ``frame_id``), from ``record_correspondences`` (a small
  OpenCV click tool), or automatically from a calibrated pair with depth
  (``correspondences_from_depth``: thermal pixels with a known depth are back-projected and
  projected into the RGB camera through the mounting; the twin provides exactly this).
- ``warp_rgb_to_thermal``: nearest-neighbour warp into the thermal frame, then the centred
  ``crop_size`` crop (512x512 in the paper); pixels outside the RGB footprint are ``IGNORE``.
- ``main``: for a ``pairs`` flight, warp every RGB frame, run the teacher on it and write the
  aligned student set (same layout as ``aggregate``)::

      OUT/images/<frame_id>.png     # thermal crop (one-band 8-bit)
      OUT/labels/<frame_id>.png     # teacher pseudo-labels in the thermal crop, 255 outside overlap
      OUT/truth/<frame_id>.png      # true thermal labels (crop), when the flight has them
      OUT/rgb/<frame_id>.png        # the warped RGB crop (for inspection, and the teacher's soft
                                    # labels when the student trains with ``train.distill``)
      OUT/manifest.csv, OUT/homography.json, OUT/summary.json

Config keys (``default_conf``): ``crop_size``, ``ransac_px`` (RANSAC inlier threshold, thermal
pixels), ``rgb_camera``/``thermal_camera`` (camera ids in the flight), ``auto_points_per_frame``
and ``auto_frames`` (automatic correspondences), ``val_fraction``, ``seed``, ``batch_size``,
``device``, ``min_confidence`` (teacher pixels whose softmax maximum is below it become
``IGNORE`` in the pseudo-labels, so the student is not taught the teacher's guesses; 0 = keep
every pixel, as the paper does).
"""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from .. import taxonomy as tx
from ..config import ConfigError, merge_conf
from ..flight import Flight, read_depth_png, read_flight
from . import metrics, models
from .aggregate import split_of

logger = logging.getLogger(__name__)

default_conf = {
    "crop_size": 512,
    "ransac_px": 3.0,
    "rgb_camera": "rgb",
    "thermal_camera": "thermal",
    "auto_points_per_frame": 30,
    "auto_frames": 4,
    "val_fraction": 0.15,
    "seed": 0,
    "device": "auto",
    "min_confidence": 0.0,
}

CORRESPONDENCE_COLUMNS = ["u_rgb", "v_rgb", "u_thermal", "v_thermal"]


class DegenerateCorrespondences(ValueError):
    """Too few, or geometrically degenerate, correspondences for a homography."""


@dataclass
class HomographyFit:
    """A fitted H_T_from_R and how well it explains the correspondences (thermal pixels)."""

    H_T_from_R: np.ndarray  # (3, 3), H[2, 2] = 1
    inliers: np.ndarray  # (N,) bool
    rmse_px: float  # over inliers
    median_px: float
    max_px: float
    n_points: int

    def to_dict(self) -> dict:
        return {
            "H_T_from_R": self.H_T_from_R.tolist(),
            "n_points": self.n_points,
            "n_inliers": int(self.inliers.sum()),
            "rmse_px": self.rmse_px,
            "median_px": self.median_px,
            "max_px": self.max_px,
        }


def transfer(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Map (N, 2) pixels through a (3, 3) homography -> (N, 2)."""
    uv = np.asarray(uv, np.float64)
    p = np.concatenate([uv, np.ones((len(uv), 1))], 1) @ np.asarray(H, np.float64).T
    return p[:, :2] / p[:, 2:3]


def _check_spread(pts: np.ndarray, which: str) -> None:
    c = pts - pts.mean(0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] < 1e-6:
        raise DegenerateCorrespondences(
            f"{which} points all coincide; a homography needs 4 points in general position"
        )
    if s[1] / s[0] < 1e-3:
        raise DegenerateCorrespondences(
            f"{which} points are collinear (singular values {s[0]:.3g}, {s[1]:.3g}): a line does not fix a "
            "homography; click points spread over the whole image"
        )


def fit_homography(
    uv_rgb: np.ndarray, uv_thermal: np.ndarray, ransac_px: float = 3.0
) -> HomographyFit:
    """Fit H_T_from_R robustly (RANSAC, then least squares on the inliers).

    Args:
        uv_rgb: (N, 2) RGB pixels. uv_thermal: (N, 2) the same points in the thermal image.
        ransac_px: inlier threshold in thermal pixels.

    Returns:
        HomographyFit with the reprojection error over the inliers.

    Raises:
        DegenerateCorrespondences: N < 4, non-finite, collinear or coincident points, or no model.
    """
    a, b = np.asarray(uv_rgb, np.float64), np.asarray(uv_thermal, np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape != b.shape:
        raise DegenerateCorrespondences(
            f"need two (N, 2) arrays of equal size, got {a.shape} and {b.shape}"
        )
    if len(a) < 4:
        raise DegenerateCorrespondences(
            f"a homography needs at least 4 correspondences, got {len(a)}"
        )
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise DegenerateCorrespondences("correspondences hold NaN or infinite coordinates")
    _check_spread(a, "RGB")
    _check_spread(b, "thermal")
    H, mask = cv2.findHomography(a, b, cv2.RANSAC, ransac_px, maxIters=5000, confidence=0.999)
    if H is None:
        raise DegenerateCorrespondences(
            "OpenCV found no homography (points degenerate or all outliers)"
        )
    inl = mask.ravel().astype(bool)
    if inl.sum() < 4:
        raise DegenerateCorrespondences(
            f"only {inl.sum()} RANSAC inliers at {ransac_px} px; need 4"
        )
    H2, _ = cv2.findHomography(a[inl], b[inl], 0)
    H = H2 if H2 is not None else H
    if abs(H[2, 2]) < 1e-12 or np.linalg.cond(H) > 1e12:
        raise DegenerateCorrespondences("the fitted homography is singular")
    H = H / H[2, 2]
    err = np.linalg.norm(transfer(H, a) - b, axis=1)
    fit = HomographyFit(
        H,
        inl,
        float(np.sqrt(np.mean(err[inl] ** 2))),
        float(np.median(err[inl])),
        float(err[inl].max()),
        len(a),
    )
    logger.info(
        "homography from %d points: %d inliers, RMSE %.2f px, median %.2f px, max %.2f px",
        len(a),
        inl.sum(),
        fit.rmse_px,
        fit.median_px,
        fit.max_px,
    )
    return fit


def read_correspondences(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a correspondence CSV -> (uv_rgb (N, 2), uv_thermal (N, 2)).

    Raises:
        ValueError: missing columns or non-numeric values, naming the file.
    """
    path = Path(path)
    df = pd.read_csv(path)
    missing = [c for c in CORRESPONDENCE_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(
            f"{path}: missing columns {missing}; expected {CORRESPONDENCE_COLUMNS} (+ frame_id)"
        )
    try:
        v = df[CORRESPONDENCE_COLUMNS].to_numpy(np.float64)
    except ValueError as e:
        raise ValueError(f"{path}: non-numeric correspondence values ({e})") from e
    return v[:, :2], v[:, 2:]


def write_correspondences(
    path: str | Path, uv_rgb: np.ndarray, uv_thermal: np.ndarray, frame_ids=None
) -> Path:
    """Write correspondences as CSV (the format ``read_correspondences`` reads)."""
    path = Path(path)
    df = pd.DataFrame(np.concatenate([uv_rgb, uv_thermal], 1), columns=CORRESPONDENCE_COLUMNS)
    if frame_ids is not None:
        df.insert(0, "frame_id", list(frame_ids))
    tmp = path.with_suffix(path.suffix + ".tmp")
    df.to_csv(tmp, index=False, float_format="%.3f")
    tmp.replace(path)
    return path


def record_correspondences(
    rgb_path: str | Path, thermal_path: str | Path, out_csv: str | Path
) -> Path:
    """A small click tool (needs a display and OpenCV with GUI support, not the headless wheel).

    Click a point in the RGB window, then the same point in the thermal window; repeat; press
    ``u`` to undo the last pair, ``q`` to save and quit. Pairs are appended to ``out_csv`` (created
    with the ``read_correspondences`` columns), with the RGB file stem as ``frame_id``.
    """
    rgb, th = cv2.imread(str(rgb_path)), cv2.imread(str(thermal_path))
    if rgb is None or th is None:
        raise FileNotFoundError(f"cannot read {rgb_path if rgb is None else thermal_path}")
    pts: list[list[float]] = []
    pending: list[float] = []

    def on_rgb(event, x, y, *_):
        if event == cv2.EVENT_LBUTTONDOWN and not pending:
            pending[:] = [x, y]

    def on_th(event, x, y, *_):
        if event == cv2.EVENT_LBUTTONDOWN and pending:
            pts.append([*pending, x, y])
            pending.clear()

    try:
        cv2.namedWindow("rgb", cv2.WINDOW_NORMAL)
        cv2.namedWindow("thermal", cv2.WINDOW_NORMAL)
    except cv2.error as e:
        raise RuntimeError(
            "no GUI: install opencv-python (not -headless) or fill the CSV by hand"
        ) from e
    cv2.setMouseCallback("rgb", on_rgb)
    cv2.setMouseCallback("thermal", on_th)
    while True:
        a, b = rgb.copy(), th.copy()
        for i, (ur, vr, ut, vt) in enumerate(pts):
            for img, (u, v) in ((a, (ur, vr)), (b, (ut, vt))):
                cv2.circle(img, (int(u), int(v)), 4, (0, 0, 255), -1)
                cv2.putText(
                    img, str(i), (int(u) + 5, int(v)), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 255)
                )
        if pending:
            cv2.circle(a, (int(pending[0]), int(pending[1])), 6, (0, 255, 0), 2)
        cv2.imshow("rgb", a)
        cv2.imshow("thermal", b)
        key = cv2.waitKey(30) & 0xFF
        if key == ord("u") and pts:
            pts.pop()
        if key == ord("q"):
            break
    cv2.destroyAllWindows()
    out_csv = Path(out_csv)
    arr = np.array(pts, np.float64).reshape(-1, 4)
    old = pd.read_csv(out_csv) if out_csv.exists() else None
    new = pd.DataFrame(arr, columns=CORRESPONDENCE_COLUMNS)
    new.insert(0, "frame_id", Path(rgb_path).stem)
    df = new if old is None else pd.concat([old, new], ignore_index=True)
    df.to_csv(out_csv, index=False, float_format="%.3f")
    logger.info(
        "recorded %d pairs from %s into %s (%d in all)", len(arr), rgb_path, out_csv, len(df)
    )
    return out_csv


def correspondences_from_depth(
    flight: Flight, conf: dict | None = None, frame_ids: list[str] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Automatic correspondences for a calibrated pair with thermal depth (twin: truth depth).

    Thermal pixels with a depth are back-projected (z-depth along the optical axis), moved into the
    RGB camera through both mountings (x_gimbal = R @ x_cam + t) and projected; pairs landing
    inside the RGB image are kept. Seeded sampling of ``auto_points_per_frame`` pixels on
    ``auto_frames`` frames spread over the flight.

    Returns:
        (uv_rgb (N, 2), uv_thermal (N, 2)).

    Raises:
        FileNotFoundError: a frame has no thermal depth file. ValueError: no usable points.
    """
    conf = merge_conf(default_conf, conf, "align")
    rc, tc = conf["rgb_camera"], conf["thermal_camera"]
    for c in (rc, tc):
        if c not in flight.cameras:
            raise KeyError(f"{flight.root}: no camera {c!r} (cameras: {sorted(flight.cameras)})")
    cam_r, cam_t = flight.cameras[rc], flight.cameras[tc]
    m_r, m_t = flight.mountings[rc], flight.mountings[tc]
    R_rt = m_r.R_gimbal_from_cam.T @ m_t.R_gimbal_from_cam  # rgb-from-thermal
    t_rt = m_r.R_gimbal_from_cam.T @ (m_t.t_gimbal_from_cam - m_r.t_gimbal_from_cam)
    ids = list(frame_ids) if frame_ids is not None else list(flight.frames.frame_id)
    if frame_ids is None and len(ids) > conf["auto_frames"]:
        ids = [
            ids[i] for i in np.linspace(0, len(ids) - 1, conf["auto_frames"]).round().astype(int)
        ]
    rng = np.random.default_rng(conf["seed"])
    out_r, out_t = [], []
    for fid in ids:
        dpath = flight.truth_path("depth", tc, fid)
        if not dpath.exists():
            raise FileNotFoundError(
                f"{dpath}: no thermal depth for frame {fid} (needed for automatic pairs)"
            )
        depth = read_depth_png(dpath)
        v, u = np.nonzero(np.isfinite(depth))
        if len(u) == 0:
            continue
        pick = rng.choice(len(u), min(len(u), conf["auto_points_per_frame"]), replace=False)
        uv_t = np.stack([u[pick], v[pick]], 1).astype(np.float64)
        xy = cam_t.undistort_pixels(uv_t)
        X_t = np.concatenate([xy, np.ones((len(xy), 1))], 1) * depth[v[pick], u[pick]][:, None]
        X_r = X_t @ R_rt.T + t_rt
        uv_r, ok = cam_r.project(X_r)
        out_r.append(uv_r[ok])
        out_t.append(uv_t[ok])
    if not out_r or sum(len(x) for x in out_r) == 0:
        raise ValueError(f"{flight.root}: no thermal pixel with depth projects into the RGB image")
    return np.concatenate(out_r), np.concatenate(out_t)


def crop_box(width: int, height: int, size: int) -> tuple[int, int, int]:
    """The centred square crop (x0, y0, side) of a frame; side = min(size, width, height)."""
    s = min(size, width, height)
    return (width - s) // 2, (height - s) // 2, s


def warp_rgb_to_thermal(
    rgb: np.ndarray, H_T_from_R: np.ndarray, thermal_size: tuple[int, int], crop_size: int = 512
) -> tuple[np.ndarray, np.ndarray]:
    """Warp an RGB image (or label map) into the thermal frame and crop it.

    Args:
        rgb: (Hr, Wr, C) or (Hr, Wr) image (nearest-neighbour: labels stay labels).
        H_T_from_R: (3, 3). thermal_size: (width, height) of the thermal frame.
        crop_size: side of the centred crop.

    Returns:
        (warped crop (S, S[, C]) same dtype, valid (S, S) bool: inside the RGB footprint).
    """
    w, h = thermal_size
    x0, y0, s = crop_box(w, h, crop_size)
    shift = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], np.float64)
    M = shift @ np.asarray(H_T_from_R, np.float64)
    warped = cv2.warpPerspective(
        rgb, M, (s, s), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0
    )
    ones = np.ones(rgb.shape[:2], np.uint8)
    valid = cv2.warpPerspective(ones, M, (s, s), flags=cv2.INTER_NEAREST, borderValue=0).astype(
        bool
    )
    return warped, valid


@torch.no_grad()
def predict_probs(
    model: torch.nn.Module,
    img: np.ndarray,
    in_channels: int,
    device: torch.device,
    precision: str = "auto",
) -> torch.Tensor:
    """Run a model on one image -> its softmax ``(K, H, W)`` float32 (on ``device``); the image
    is padded to a multiple of 16 and the prediction cropped back. ``precision``: as in
    training (``models.autocast``: mixed precision where it is fast)."""
    h, w = img.shape[:2]
    H, W = -(-h // 16) * 16, -(-w // 16) * 16
    x = models.to_tensor_image(img, in_channels)[None]
    x = torch.nn.functional.pad(x, (0, W - w, 0, H - h))
    with models.autocast(device, precision):
        logits = model(models.normalize(x.to(device)))
    return torch.softmax(logits.float(), 1)[0, :, :h, :w]


def predict(
    model: torch.nn.Module, img: np.ndarray, in_channels: int, device: torch.device
) -> tuple[np.ndarray, np.ndarray]:
    """Run a model on one image -> (classes (H, W) uint8, confidence (H, W) float32 softmax max).

    The image is padded to a multiple of 16 and the prediction cropped back (``predict_probs``).
    """
    conf, cls = predict_probs(model, img, in_channels, device).max(0)
    return cls.cpu().numpy().astype(np.uint8), conf.cpu().numpy().astype(np.float32)


def resolve_device(want: str) -> torch.device:
    if want == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(want)


def main(
    conf: dict | None,
    flight_dir: str | Path,
    teacher: str | Path,
    out_dir: str | Path,
    correspondences: str | Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Write the aligned student set for a ``pairs`` flight.

    Args:
        conf: overrides of ``default_conf``.
        flight_dir: a flight with RGB and thermal images per frame.
        teacher: the teacher checkpoint (``train.main`` output).
        out_dir: output folder (written whole via a temporary sibling).
        correspondences: a CSV of clicked pairs; None = automatic from depth and mountings.
        overwrite: replace an existing output.

    Returns:
        ``out_dir``.
    """
    conf = merge_conf(default_conf, conf, "align")
    if not 0.0 <= conf["min_confidence"] < 1.0:
        raise ConfigError(f"align.min_confidence must be in [0, 1), got {conf['min_confidence']}")
    logger.info("align conf: %s", json.dumps(conf))
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} exists; pass overwrite=True to rebuild it")
    flight = read_flight(flight_dir)
    rc, tc = conf["rgb_camera"], conf["thermal_camera"]
    if correspondences is not None:
        uv_r, uv_t = read_correspondences(correspondences)
        src = str(correspondences)
    else:
        uv_r, uv_t = correspondences_from_depth(flight, conf)
        src = "automatic (thermal depth + mountings)"
    fit = fit_homography(uv_r, uv_t, conf["ransac_px"])
    device = resolve_device(conf["device"])
    model, tconf = models.load_checkpoint(teacher, device)
    if tconf["model"]["in_channels"] != 3:
        raise ValueError(f"{teacher}: the teacher must be an RGB (3-channel) model")
    tmp = out_dir.with_name(out_dir.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    for sub in ("images", "labels", "truth", "rgb"):
        (tmp / sub).mkdir(parents=True)
    cam_t = flight.cameras[tc]
    rows, problems = [], []
    cm_pseudo = np.zeros((tx.NUM_CLASSES, tx.NUM_CLASSES), np.int64)  # truth x pseudo-label
    n_valid = n_unsure = 0  # overlap pixels, and those the teacher was unsure of
    for fid in tqdm(list(flight.frames.frame_id), desc="align", unit="frame", leave=False):
        p_r, p_t = flight.image_path(rc, fid), flight.image_path(tc, fid)
        if p_r is None or p_t is None or not p_r.exists() or not p_t.exists():
            problems.append({"frame_id": fid, "reason": f"missing image ({p_r}, {p_t})"})
            continue
        rgb = cv2.imread(str(p_r), cv2.IMREAD_COLOR)
        th = cv2.imread(str(p_t), cv2.IMREAD_GRAYSCALE)
        if rgb is None or th is None:
            problems.append({"frame_id": fid, "reason": f"unreadable image ({p_r}, {p_t})"})
            continue
        rgb = cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB)
        if th.shape != (cam_t.height, cam_t.width):
            problems.append(
                {
                    "frame_id": fid,
                    "reason": f"{p_t}: size {th.shape} != camera {cam_t.height}x{cam_t.width}",
                }
            )
            continue
        warped, valid = warp_rgb_to_thermal(
            rgb, fit.H_T_from_R, (cam_t.width, cam_t.height), conf["crop_size"]
        )
        cls, confidence = predict(model, warped, 3, device)
        cls[~valid] = tx.IGNORE
        n_valid += int(valid.sum())
        unsure = valid & (confidence < conf["min_confidence"])
        n_unsure += int(unsure.sum())
        cls[unsure] = tx.IGNORE
        x0, y0, s = crop_box(cam_t.width, cam_t.height, conf["crop_size"])
        cv2.imwrite(str(tmp / "images" / f"{fid}.png"), th[y0 : y0 + s, x0 : x0 + s])
        cv2.imwrite(str(tmp / "labels" / f"{fid}.png"), cls)
        cv2.imwrite(str(tmp / "rgb" / f"{fid}.png"), cv2.cvtColor(warped, cv2.COLOR_RGB2BGR))
        truth = flight.truth_path("labels", tc, fid)
        has_truth = truth.exists()
        if has_truth:
            t = cv2.imread(str(truth), cv2.IMREAD_UNCHANGED)
            if t is None or t.shape != th.shape:
                problems.append({"frame_id": fid, "reason": f"{truth}: unreadable or wrong size"})
                has_truth = False
            else:
                tx.check_labels(t, str(truth))
                t = t[y0 : y0 + s, x0 : x0 + s]
                cv2.imwrite(str(tmp / "truth" / f"{fid}.png"), t)
                keep = cls != tx.IGNORE
                cm_pseudo += metrics.confusion_matrix(t[keep], cls[keep])
        rows.append(
            {
                "tile_id": fid,
                "source": f"pairs:{flight.name}",
                "sample_id": fid,
                "split": split_of(flight.name, fid, conf["val_fraction"], conf["seed"]),
                "image": f"images/{fid}.png",
                "label": f"labels/{fid}.png",
                "truth": f"truth/{fid}.png" if has_truth else "",
                "rgb": f"rgb/{fid}.png",
                "weight": 1.0,
                "valid_fraction": float(valid.mean()),
            }
        )
    if not rows:
        shutil.rmtree(tmp)
        raise RuntimeError(f"{flight_dir}: no frame could be aligned: {problems[:3]}")
    man = pd.DataFrame(rows)
    if not (man.split == "val").any() and len(man) > 1:
        man.loc[man.index[-1], "split"] = "val"
    if not (man.split == "train").any() and len(man) > 1:
        man.loc[man.index[0], "split"] = "train"
    man.to_csv(tmp / "manifest.csv", index=False)
    hom = {
        **fit.to_dict(),
        "correspondences": src,
        "rgb_camera": rc,
        "thermal_camera": tc,
        "crop": dict(
            zip(
                ("x0", "y0", "size"),
                crop_box(cam_t.width, cam_t.height, conf["crop_size"]),
                strict=True,
            )
        ),
    }
    (tmp / "homography.json").write_text(json.dumps(hom, indent=2))
    write_correspondences(tmp / "correspondences.csv", uv_r, uv_t)  # the pairs H was fitted to
    summary = {
        "conf": conf,
        "flight": str(flight_dir),
        "teacher": str(teacher),
        "frames": len(man),
        "train": int((man.split == "train").sum()),
        "val": int((man.split == "val").sum()),
        "skipped": len(problems),
        "problems": problems,
        "homography": hom,
        # the share of the RGB-thermal overlap left unlabelled by ``min_confidence``
        "low_confidence_fraction": n_unsure / n_valid if n_valid else None,
        # how good the teacher's pseudo-labels are (the pixels they keep), where the flight has
        # true thermal labels
        "pseudo_label_vs_truth": metrics.scores(cm_pseudo) if cm_pseudo.sum() else None,
        "pseudo_label_confusion": cm_pseudo.tolist(),  # truth x pseudo-label counts, class ids
    }
    (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    if problems:
        logger.warning("align: %d frames skipped, e.g. %s", len(problems), problems[0])
    if out_dir.exists():
        shutil.rmtree(out_dir)
    tmp.rename(out_dir)
    pl = summary["pseudo_label_vs_truth"]
    logger.info(
        "align: %d aligned frames (%d skipped) -> %s; pseudo-label mIoU vs truth: %s",
        len(man),
        len(problems),
        out_dir,
        None if pl is None else round(pl["mean"]["iou"], 4),
    )
    return out_dir
