"""Stage D step: localise every frame of a night flight against a semantic map.

``main(conf, flight_dir, map_dir, out_dir, labels_dir=None, confusion_path=None, overwrite=False)``
reads the flight (``lightsout.flight``), the map (``lightsout.semantic_map``) and one class map per
frame, runs ``lightsout.localization.search.Localizer`` per frame and writes into ``out_dir``:

- ``estimates.csv``: one row per frame (``ESTIMATE_COLUMNS``; truth columns when the flight has truth);
  ``x_m``/``y_m``/``lat``/``lon`` are empty where no estimate was made (``status`` says why).
- ``estimate.tum``, ``prior.tum`` (and ``truth.tum``): TUM trajectories ``timestamp x y z qx qy qz qw``
  (ENU metres; quaternion of R_world_from_cam, scalar last) that ``evo_ape tum`` reads.
- ``metrics.json``: status counts, latency, and with truth: errors, covariance calibration (share of
  errors inside the 1- and 2-sigma ellipses) and how well the reject flag (status != ok) catches
  errors above 5 m.
- ``localize.rrd`` (``record=True``): a rerun recording (see ``record_flight``).

Class maps: ``labels_dir/<frame_id>.png`` (uint8 class ids, 255 = ignore), optional confidence in
``labels_dir/../confidence/<frame_id>.png``; ``labels_dir=None`` uses the flight's
``truth/labels/thermal/`` (to evaluate the estimator apart from segmentation).

Configuration: ``default_conf`` = the search config (``lightsout.localization.search``) plus
``camera`` (the flight's camera id), ``max_frames`` (0 = all) and ``record``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation

from ..config import merge_conf
from ..flight import Flight, read_flight
from ..geometry.rotations import R_enu_from_cv_dji
from ..semantic_map import read_map
from . import search

logger = logging.getLogger(__name__)

default_conf: dict = {
    **search.default_conf,
    "camera": "thermal",
    "max_frames": 0,  # 0 = all frames
    "record": True,
}

ESTIMATE_COLUMNS = [
    "frame_id", "time_s", "status", "reason", "x_m", "y_m", "z_m", "lat", "lon",
    "cov_xx", "cov_xy", "cov_yy", "loss", "loss_contrast", "edge_count", "n_map_points_in_view", "time_ms",
    "prior_x_m", "prior_y_m",
]  # fmt: skip
TRUTH_COLUMNS = ["truth_x_m", "truth_y_m", "error_m", "prior_error_m"]


def load_confusion(path: str | Path | None) -> np.ndarray | None:
    """Read ``confusion.json`` = {"classes": [...], "matrix": [[...]]} (rows true, columns predicted)."""
    if path is None:
        return None
    from ..taxonomy import CLASS_NAMES

    path = Path(path)
    d = json.loads(path.read_text())
    if "matrix" not in d:
        raise ValueError(f"{path}: missing key 'matrix'")
    C = np.asarray(d["matrix"], np.float64)
    names = d.get("classes")
    if names is not None and list(names) != list(CLASS_NAMES):
        raise ValueError(f"{path}: classes {names} differ from the taxonomy {list(CLASS_NAMES)}")
    if C.shape != (len(CLASS_NAMES), len(CLASS_NAMES)):
        raise ValueError(
            f"{path}: matrix must be {len(CLASS_NAMES)}x{len(CLASS_NAMES)}, got {C.shape}"
        )
    if np.any(C < 0) or not np.all(np.isfinite(C)):
        raise ValueError(f"{path}: matrix entries must be finite and >= 0")
    return C


def _read_png(path: Path) -> np.ndarray | None:
    if not path.exists():
        return None
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise OSError(f"cannot decode {path}")
    return img


def frame_inputs(flight: Flight, camera: str, labels_dir: Path | None) -> list[search.FrameInput]:
    """One ``FrameInput`` per row of the flight's frames.csv (attitude None where it is NaN)."""
    if camera not in flight.cameras:
        raise KeyError(f"{flight.root}: no camera {camera!r} (has {sorted(flight.cameras)})")
    cam = flight.cameras[camera]
    mount = flight.mountings[camera]
    out = []
    for _, row in flight.frames.iterrows():
        fid = str(row.frame_id)
        try:
            R_g = R_enu_from_cv_dji(row.gimbal_yaw_deg, row.gimbal_pitch_deg, row.gimbal_roll_deg)
            R, off = R_g @ mount.R_gimbal_from_cam, (R_g @ mount.t_gimbal_from_cam)[:2]
        except ValueError:  # NaN attitude: the frame gets status bad_input, not an exception
            R, off = None, np.zeros(2)
        if labels_dir is None:
            lp = flight.truth_path("labels", camera, fid)
            conf = None
        else:
            lp = labels_dir / f"{fid}.png"
            conf = _read_png(labels_dir.parent / "confidence" / f"{fid}.png")
        labels = _read_png(lp)
        if labels is not None and labels.ndim != 2:
            labels = None
            logger.warning("frame %s: %s is not a single-channel class map", fid, lp)
        out.append(
            search.FrameInput(
                fid,
                labels,
                cam,
                R,
                float(row.height_m),
                np.array([row.x_m, row.y_m], float),
                off,
                conf,
            )
        )
    return out


def _tum(times: np.ndarray, xyz: np.ndarray, R: list) -> str:
    lines = []
    for t, p, r in zip(times, xyz, R, strict=True):
        if r is None or not np.all(np.isfinite(p)):
            continue
        q = Rotation.from_matrix(r).as_quat()  # scipy: (x, y, z, w), the TUM order
        lines.append(
            f"{t:.6f} {p[0]:.6f} {p[1]:.6f} {p[2]:.6f} {q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"
        )
    return "\n".join(lines) + ("\n" if lines else "")


def _atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def main(
    conf: dict | None,
    flight_dir: str | Path,
    map_dir: str | Path,
    out_dir: str | Path,
    labels_dir: str | Path | None = None,
    confusion_path: str | Path | None = None,
    overwrite: bool = False,
) -> Path:
    """Localise a night flight; returns ``out_dir`` (see the module docstring for what it holds)."""
    conf = merge_conf(default_conf, conf, "localize")
    out = Path(out_dir)
    if (out / "estimates.csv").exists() and not overwrite:
        raise FileExistsError(f"{out} already holds estimates; pass overwrite=True to replace them")
    flight = read_flight(flight_dir)
    smap = read_map(map_dir)
    if smap.frame.to_dict() != flight.frame.to_dict():
        logger.warning(
            "map origin %s differs from the flight's %s; positions are compared in the map's ENU frame",
            smap.frame.to_dict(),
            flight.frame.to_dict(),
        )
    C = load_confusion(confusion_path)
    search_conf = {k: conf[k] for k in search.default_conf}
    logger.info(
        "localize %s against %s (%d points): %s",
        flight.root,
        map_dir,
        len(smap),
        json.dumps(search_conf),
    )
    loc = search.Localizer(smap, C, search_conf)
    frames = frame_inputs(
        flight, conf["camera"], Path(labels_dir) if labels_dir is not None else None
    )
    if conf["max_frames"]:
        frames = frames[: conf["max_frames"]]
    results = []
    for i, fr in enumerate(frames):
        results.append(loc.localize(fr))
        if (i + 1) % 10 == 0 or i + 1 == len(frames):
            logger.info("%d/%d frames", i + 1, len(frames))
    table = _table(flight, frames, results, smap.frame)
    out.mkdir(parents=True, exist_ok=True)
    _atomic(out / "estimates.csv", table.to_csv(index=False, float_format="%.10g"))
    t = table.time_s.to_numpy(float)
    Rs = [fr.R_enu_from_cam for fr in frames]
    _atomic(out / "estimate.tum", _tum(t, table[["x_m", "y_m", "z_m"]].to_numpy(float), Rs))
    _atomic(out / "prior.tum", _tum(t, np.c_[table.prior_x_m, table.prior_y_m, table.z_m], Rs))
    truth_xyz = truth_R = None
    if flight.truth is not None:
        tr = flight.truth.set_index("frame_id").loc[table.frame_id]
        R_t, _ = flight.camera_pose(conf["camera"], tr.reset_index())
        # positions of the reference (gimbal) centre, like frames.csv and the estimates
        truth_xyz, truth_R = tr[["x_m", "y_m", "z_m"]].to_numpy(float), list(R_t)
        _atomic(out / "truth.tum", _tum(t, truth_xyz, truth_R))
    metrics = flight_metrics(table)
    _atomic(out / "metrics.json", json.dumps(metrics, indent=2))
    logger.info("statuses %s; median %.1f ms/frame%s", metrics["statuses"], metrics["time_ms_median"],
                f"; median error {metrics['error_median_m']:.2f} m" if "error_median_m" in metrics else "")  # fmt: skip
    if conf["record"]:
        from .recording import record_flight

        record_flight(
            out / "localize.rrd", flight, smap, frames, results, table, truth_xyz, truth_R
        )
    return out


def _table(flight: Flight, frames: list, results: list, frame) -> pd.DataFrame:
    rows = []
    times = flight.frames.set_index("frame_id").time_s
    for fr, r in zip(frames, results, strict=True):
        rows.append({
            "frame_id": fr.frame_id, "time_s": float(times.loc[fr.frame_id]), "status": r.status, "reason": r.reason,
            "x_m": r.xy[0], "y_m": r.xy[1], "z_m": fr.height_m if np.all(np.isfinite(r.xy)) else np.nan,
            "cov_xx": r.cov[0, 0], "cov_xy": r.cov[0, 1], "cov_yy": r.cov[1, 1], "loss": r.loss,
            "loss_contrast": r.contrast, "edge_count": r.edge_count, "n_map_points_in_view": r.n_map_points_in_view, "time_ms": r.time_ms,
            "prior_x_m": fr.prior_xy[0], "prior_y_m": fr.prior_xy[1],
        })  # fmt: skip
    df = pd.DataFrame(rows)
    ok = np.isfinite(df.x_m.to_numpy(float))
    lat, lon = np.full(len(df), np.nan), np.full(len(df), np.nan)
    if ok.any():
        la, lo, _ = frame.enu_to_geodetic(df.loc[ok, ["x_m", "y_m", "z_m"]].to_numpy(float))
        lat[ok], lon[ok] = la, lo
    df["lat"], df["lon"] = lat, lon
    if flight.truth is not None:
        tr = flight.truth.set_index("frame_id").loc[df.frame_id]
        df["truth_x_m"], df["truth_y_m"] = tr.x_m.to_numpy(float), tr.y_m.to_numpy(float)
        df["error_m"] = np.hypot(df.x_m - df.truth_x_m, df.y_m - df.truth_y_m)
        df["prior_error_m"] = np.hypot(df.prior_x_m - df.truth_x_m, df.prior_y_m - df.truth_y_m)
        return df[ESTIMATE_COLUMNS + TRUTH_COLUMNS]
    return df[ESTIMATE_COLUMNS]


def flight_metrics(table: pd.DataFrame, large_error_m: float = 5.0) -> dict:
    """Status counts and latency; with truth columns also errors, calibration and reject quality."""
    m: dict = {
        "frames": len(table),
        "statuses": {s: int((table.status == s).sum()) for s in search.STATUSES},
        "time_ms_median": float(table.time_ms.median()) if len(table) else float("nan"),
        "time_ms_p90": float(table.time_ms.quantile(0.9)) if len(table) else float("nan"),
    }
    if "error_m" not in table:
        return m
    est = np.isfinite(table.error_m.to_numpy(float))
    err = table.error_m.to_numpy(float)
    ok = (table.status == "ok").to_numpy() & est
    m["estimates"] = int(est.sum())
    if est.any():
        m["error_median_m"] = float(np.median(err[est]))
        m["rmse_2d_m"] = float(np.sqrt(np.mean(err[est] ** 2)))
    if ok.any():
        m["ok_error_median_m"] = float(np.median(err[ok]))
        m["ok_rmse_2d_m"] = float(np.sqrt(np.mean(err[ok] ** 2)))
    # covariance calibration: squared Mahalanobis distance vs chi^2_2 (1-sigma 39.3 %, 2-sigma 86.5 %)
    cov = table[["cov_xx", "cov_xy", "cov_xy", "cov_yy"]].to_numpy(float).reshape(-1, 2, 2)
    e = np.c_[table.x_m - table.truth_x_m, table.y_m - table.truth_y_m]
    has = est & np.all(np.isfinite(cov.reshape(len(cov), -1)), 1)
    if has.any():
        m2 = np.einsum("ni,nij,nj->n", e[has], np.linalg.inv(cov[has]), e[has])
        m["inside_1sigma"] = float(np.mean(m2 <= 1.0))
        m["inside_2sigma"] = float(np.mean(m2 <= 4.0))
        m["inside_1sigma_expected"], m["inside_2sigma_expected"] = 0.393, 0.865
    large = est & (err > large_error_m)
    good = est & (err <= large_error_m)
    flagged = (table.status != "ok").to_numpy()
    m["large_errors"] = int(large.sum())
    m["large_errors_flagged"] = float(flagged[large].mean()) if large.any() else None
    m["good_frames_rejected"] = float(flagged[good].mean()) if good.any() else None
    return m
