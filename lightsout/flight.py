"""The flight format: one on-disk layout for twin flights and ingested DJI flights.

A flight folder::

    FLIGHT/
      flight.yaml        # what the flight is: name, kind, site origin, cameras, time of day, source
      cameras.yaml       # camera id -> intrinsics (``Camera.to_dict``) and mounting on the gimbal
      frames.csv         # what an onboard system has, one row per shot (see FRAME_COLUMNS)
      images/<camera>/<frame_id>.png|jpg
      truth/             # ground truth, apart from what the onboard system has (twin, or RTK)
        poses.csv        # frame_id + true position/attitude (same column names as frames.csv)
        labels/<camera>/<frame_id>.png   # uint8 class ids (lightsout.taxonomy), 255 = ignore/no hit
        depth/<camera>/<frame_id>.png    # uint16 z-depth in centimetres along the optical axis, 0 = no hit

``frames.csv`` columns (``FRAME_COLUMNS``): ``frame_id`` (str), ``time_s`` (s since flight start),
``lat``, ``lon`` (deg WGS84), ``alt_m`` (ellipsoidal height, m), ``x_m``, ``y_m``, ``z_m`` (the same
position in the site's ENU frame), ``height_m`` (camera height in the map's vertical frame as the
barometer reports it), ``aircraft_yaw_deg``, ``aircraft_pitch_deg``, ``aircraft_roll_deg``,
``gimbal_yaw_deg``, ``gimbal_pitch_deg``, ``gimbal_roll_deg`` (DJI conventions, see
``lightsout.geometry.rotations``; gimbal angles absolute), ``position_source`` (``rtk``, ``gps``,
``vio`` or ``none``), and one ``image_<camera>`` column per camera holding a path relative to the
flight folder (empty where that camera has no image for this shot).

On a night twin flight the position columns hold the drifting VIO-like prior and the attitude and
height columns hold noisy onboard estimates; ``truth/poses.csv`` holds the exact values.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from .geometry.camera import Camera
from .geometry.geodesy import LocalFrame
from .geometry.rotations import R_enu_from_cv_dji

logger = logging.getLogger(__name__)

SCHEMA_VERSION = 1
FLIGHT_KINDS = ("mapping", "pairs", "night")
POSE_COLUMNS = [
    "lat", "lon", "alt_m", "x_m", "y_m", "z_m", "height_m",
    "aircraft_yaw_deg", "aircraft_pitch_deg", "aircraft_roll_deg",
    "gimbal_yaw_deg", "gimbal_pitch_deg", "gimbal_roll_deg",
]  # fmt: skip
FRAME_COLUMNS = ["frame_id", "time_s", *POSE_COLUMNS, "position_source"]


class FlightFormatError(ValueError):
    """A flight folder that does not follow the format; the message names the file and the field."""


@dataclass
class Mounting:
    """A camera's rigid mounting on the gimbal: x_gimbalcv = R @ x_cam + t (both in cv axes).

    The gimbal's reference camera (the RGB wide camera on an H20T) has the identity mounting.
    """

    R_gimbal_from_cam: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_gimbal_from_cam: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def to_dict(self) -> dict:
        return {
            "R_gimbal_from_cam": np.asarray(self.R_gimbal_from_cam, float).round(12).tolist(),
            "t_gimbal_from_cam": np.asarray(self.t_gimbal_from_cam, float).round(12).tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> Mounting:
        R = np.asarray(d.get("R_gimbal_from_cam", np.eye(3)), float)
        t = np.asarray(d.get("t_gimbal_from_cam", np.zeros(3)), float)
        if R.shape != (3, 3) or t.shape != (3,):
            raise FlightFormatError(
                f"mounting must have a 3x3 R and a 3-vector t, got {R.shape}, {t.shape}"
            )
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise FlightFormatError("mounting R_gimbal_from_cam is not a rotation")
        return cls(R, t)


@dataclass
class Flight:
    """An in-memory flight: metadata, cameras, onboard frame table and (optionally) truth."""

    root: Path
    name: str
    kind: str
    frame: LocalFrame
    cameras: dict[str, Camera]
    mountings: dict[str, Mounting]
    frames: pd.DataFrame
    truth: pd.DataFrame | None = None
    meta: dict = field(default_factory=dict)

    def image_path(self, camera: str, frame_id: str) -> Path | None:
        row = self.frames.loc[self.frames.frame_id == frame_id]
        if row.empty:
            raise KeyError(f"{self.root}: no frame {frame_id!r}")
        rel = row.iloc[0].get(f"image_{camera}", "")
        return None if not isinstance(rel, str) or rel == "" else self.root / rel

    def truth_path(self, layer: str, camera: str, frame_id: str) -> Path:
        return self.root / "truth" / layer / camera / f"{frame_id}.png"

    def camera_pose(
        self, camera: str, table: pd.DataFrame | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """World-from-camera poses from a frame table (onboard by default, or ``flight.truth``).

        Returns:
            R_enu_from_cam (N, 3, 3) and camera centres (N, 3) in ENU. The position columns give the
            gimbal (reference camera) centre; the mounting offset is applied for other cameras.
        """
        t = self.frames if table is None else table
        R_g = R_enu_from_cv_dji(
            t.gimbal_yaw_deg.to_numpy(), t.gimbal_pitch_deg.to_numpy(), t.gimbal_roll_deg.to_numpy()
        )
        m = self.mountings.get(camera, Mounting())
        R = R_g @ m.R_gimbal_from_cam
        C = t[["x_m", "y_m", "z_m"]].to_numpy(float) + R_g @ m.t_gimbal_from_cam
        return R, C


def set_mounting(root: str | Path, camera: str, mounting: Mounting, note: str) -> None:
    """Replace one camera's mounting in a flight folder, and say where it came from.

    Rewrites ``cameras.yaml`` (the camera's ``mounting``) and ``flight.yaml`` (``mounting_note``),
    each atomically; the frames and images are untouched.

    Raises:
        FlightFormatError: not a flight folder, or no such camera.
    """
    root = Path(root)
    cams_path, meta_path = root / "cameras.yaml", root / "flight.yaml"
    if not cams_path.exists() or not meta_path.exists():
        raise FlightFormatError(f"{root} is not a flight folder (cameras.yaml, flight.yaml)")
    cams = yaml.safe_load(cams_path.read_text()) or {}
    if camera not in cams:
        raise FlightFormatError(f"{cams_path}: no camera {camera!r} (cameras: {sorted(cams)})")
    cams[camera]["mounting"] = mounting.to_dict()
    meta = yaml.safe_load(meta_path.read_text()) or {}
    meta["mounting_note"] = note
    _atomic_text(cams_path, yaml.safe_dump(cams, sort_keys=True))
    _atomic_text(meta_path, yaml.safe_dump(meta, sort_keys=False))


def has_truth_layer(flight_dir: str | Path, layer: str, camera: str) -> bool:
    """Whether a flight folder holds a truth layer (``labels`` or ``depth``) for a camera.

    The twin's flights have both; an ingested real flight has neither (at most ``truth/poses.csv``,
    from ``deny-gnss``). Stages that score against true labels, or align pairs from true depth, ask
    this first and report a flight without the layer instead of failing on its first frame.
    """
    d = Path(flight_dir) / "truth" / layer / camera
    return d.is_dir() and any(d.glob("*.png"))


def _check_columns(df: pd.DataFrame, required: list[str], path: Path) -> None:
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise FlightFormatError(f"{path}: missing columns {missing}")


def write_flight(flight: Flight, overwrite: bool = False) -> Path:
    """Write the metadata and tables of ``flight`` to ``flight.root`` (images are written by the producer).

    Tables are written to a temporary name and renamed, so a reader never sees half a file.
    """
    root = Path(flight.root)
    if flight.kind not in FLIGHT_KINDS:
        raise FlightFormatError(f"flight kind must be one of {FLIGHT_KINDS}, got {flight.kind!r}")
    _check_columns(flight.frames, FRAME_COLUMNS, root / "frames.csv")
    if (root / "flight.yaml").exists() and not overwrite:
        raise FileExistsError(f"{root} already holds a flight; pass overwrite=True to replace it")
    root.mkdir(parents=True, exist_ok=True)
    meta = {
        "schema_version": SCHEMA_VERSION,
        "name": flight.name,
        "kind": flight.kind,
        "origin": flight.frame.to_dict(),
        "cameras": sorted(flight.cameras),
        **flight.meta,
    }
    _atomic_text(root / "flight.yaml", yaml.safe_dump(meta, sort_keys=False))
    cams = {
        k: {"intrinsics": c.to_dict(), "mounting": flight.mountings.get(k, Mounting()).to_dict()}
        for k, c in flight.cameras.items()
    }
    _atomic_text(root / "cameras.yaml", yaml.safe_dump(cams, sort_keys=True))
    _atomic_text(root / "frames.csv", flight.frames.to_csv(index=False, float_format="%.10g"))
    if flight.truth is not None:
        (root / "truth").mkdir(exist_ok=True)
        _atomic_text(
            root / "truth" / "poses.csv", flight.truth.to_csv(index=False, float_format="%.10g")
        )
    return root


def read_flight(root: str | Path) -> Flight:
    """Read a flight folder, checking the schema; errors name the file and the field at fault."""
    root = Path(root)
    meta_path = root / "flight.yaml"
    if not meta_path.exists():
        raise FlightFormatError(f"{root} is not a flight folder: {meta_path.name} is missing")
    meta = yaml.safe_load(meta_path.read_text()) or {}
    for key in ("schema_version", "name", "kind", "origin", "cameras"):
        if key not in meta:
            raise FlightFormatError(f"{meta_path}: missing key '{key}'")
    if meta["schema_version"] != SCHEMA_VERSION:
        raise FlightFormatError(
            f"{meta_path}: schema_version {meta['schema_version']} unsupported (expected {SCHEMA_VERSION})"
        )
    cams_raw = yaml.safe_load((root / "cameras.yaml").read_text()) or {}
    cameras, mountings = {}, {}
    for cid in meta["cameras"]:
        if cid not in cams_raw:
            raise FlightFormatError(
                f"{root / 'cameras.yaml'}: camera '{cid}' listed in flight.yaml is missing"
            )
        cameras[cid] = Camera.from_dict(cams_raw[cid]["intrinsics"])
        mountings[cid] = Mounting.from_dict(cams_raw[cid].get("mounting", {}))
    frames = pd.read_csv(root / "frames.csv", dtype={"frame_id": str}, keep_default_na=True)
    _check_columns(frames, FRAME_COLUMNS, root / "frames.csv")
    # text columns (image paths, sources, extra paths such as raw_thermal): empty string, never NaN
    text_cols = [
        c
        for c in frames.columns
        if c.startswith(("image_", "raw_")) or c == "position_source" or frames[c].dtype == object
    ]
    for col in text_cols:
        if col != "frame_id":
            frames[col] = frames[col].astype(object).where(frames[col].notna(), "").astype(str)
    truth = None
    if (root / "truth" / "poses.csv").exists():
        truth = pd.read_csv(root / "truth" / "poses.csv", dtype={"frame_id": str})
    extra = {
        k: v
        for k, v in meta.items()
        if k not in ("schema_version", "name", "kind", "origin", "cameras")
    }
    o = meta["origin"]
    return Flight(
        root,
        meta["name"],
        meta["kind"],
        LocalFrame(o["lat0"], o["lon0"], o["h0"]),
        cameras,
        mountings,
        frames,
        truth,
        extra,
    )


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_depth_png(path: Path, depth_m: np.ndarray) -> None:
    """Store a z-depth image (metres, NaN/inf = no hit) as uint16 centimetres (0 = no hit)."""
    import cv2

    d = (
        np.where(np.isfinite(depth_m), np.round(depth_m * 100.0), 0)
        .clip(0, 65535)
        .astype(np.uint16)
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), d):
        raise OSError(f"could not write {path}")


def read_depth_png(path: Path) -> np.ndarray:
    """Inverse of ``write_depth_png``: metres as float32, NaN where there was no hit."""
    import cv2

    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise FlightFormatError(f"cannot read depth image {path}")
    out = d.astype(np.float32) / 100.0
    out[d == 0] = np.nan
    return out
