"""Turn a folder of DJI photos (or geotagged photos from any camera) into a lightsout flight.

``main(conf, source_dir, out_dir)`` reads every JPEG in ``source_dir`` (not recursive), groups the
images of one shot by their DJI suffix (``_W`` wide and ``_V`` visual -> camera ``rgb``, ``_Z`` ->
``zoom``, ``_T`` and ``_R`` -> ``thermal``), and writes the flight format of ``lightsout.flight``:
images under ``images/<camera>/``, the R-JPEG raw counts under ``raw/thermal/<frame_id>.png``
(uint16), positions in the site ENU frame, and ``summary.json`` with every file's fate.

Config keys (``default_conf``):

- ``kind``: ``"auto"`` (rgb + thermal -> ``pairs``, rgb only -> ``mapping``, thermal only ->
  ``night``) or one of ``mapping``, ``pairs``, ``night``.
- ``name``: the flight name (default: the source folder's name).
- ``origin``: ``[lat, lon, h]`` of the site frame, ``h`` ellipsoidal; ``None`` = the first shot.
- ``geoid_undulation_m``: ``N`` in ``h = H_msl + N``. DJI altitudes are above mean sea level;
  ``None`` tries pyproj's EGM96 grid and, where it is not installed (offline), keeps ``h = H_msl``
  and says so in ``flight.yaml`` (``vertical_datum``) and the summary. Over one site ``N`` is
  nearly constant, so the ENU frame is then shifted vertically by ``-N`` and nothing else.
- ``cameras``: camera ids to ingest; images of other cameras are counted as skipped.
- ``calibration``: a YAML file ``camera_id -> Camera.to_dict()`` that replaces the presets; an
  entry may also hold ``mounting: {R_gimbal_from_cam, t_gimbal_from_cam}`` (``Mounting.to_dict``,
  cv axes, the reference RGB camera's frame), a calibrated boresight; cameras without one get
  the identity.
- ``intrinsics_from_exif``: for a model with no preset, derive a distortion-free pinhole from
  the EXIF focal length (focal-plane resolution, or 35 mm equivalent); each use is a warning.
  ``False`` rejects such files.
- ``thermal_display``: ``"gray_png"`` (the displayed image's luma as 8-bit PNG, like the twin's
  thermal frames) or ``"copy"`` (the JPEG as is).
- ``write_raw_thermal``: write the APP3 raw counts where present.
- ``altitude_tolerance_m``: EXIF vs XMP altitude, and each shot's take-off altitude
  (``AbsoluteAltitude - RelativeAltitude``) vs the flight's median: larger gaps are warnings.
- ``keep_unlocated``: keep shots without a usable position (``position_source`` ``none``, NaN
  position) instead of rejecting them.
- ``rtk_fixed_flag``: ``RtkFlag`` at or above which a position counts as ``rtk``.
- ``camera_yaw_from``: ``"gimbal"`` (XMP GimbalYawDegree), ``"aircraft"`` (FlightYawDegree), or
  ``"auto"``: aircraft for gimbals without a yaw axis (``NO_GIMBAL_YAW_MODELS``), else gimbal.
  The XMP value is kept in ``xmp_gimbal_yaw_deg``; each replacement is counted in the summary.

Attitude columns hold NaN where the photo does not record it (non-DJI cameras): "unknown, to be
estimated" (structure from motion estimates it); ``Flight.camera_pose`` refuses NaN angles.
``height_m`` is ``z_m`` (DJI's fused barometric/GNSS altitude, in the site frame);
``relative_alt_m`` keeps DJI's height above the take-off point.
"""

from __future__ import annotations

import json
import logging
import math
import re
import shutil
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from ..config import merge_conf
from ..flight import FRAME_COLUMNS, Flight, Mounting, write_flight
from ..geometry.camera import CAMERA_PRESETS, Camera
from ..geometry.geodesy import LocalFrame
from .metadata import MetadataError, PhotoMetadata, read_photo_metadata
from .rjpeg import RawThermalError, read_thermal_params, read_thermal_raw

logger = logging.getLogger(__name__)

default_conf: dict = {
    "kind": "auto",
    "name": None,
    "origin": None,
    "geoid_undulation_m": None,
    "cameras": ["rgb", "thermal"],
    "calibration": None,
    "intrinsics_from_exif": True,
    "thermal_display": "gray_png",
    "write_raw_thermal": True,
    "altitude_tolerance_m": 5.0,
    "keep_unlocated": False,
    "rtk_fixed_flag": 50,
    "camera_yaw_from": "auto",
}

#: Gimbals without a yaw axis: the camera heading is the aircraft's, and the XMP GimbalYawDegree
#: at nadir is not it (measured on m2ea_guangzhou: 53 deg off the image motion, the aircraft yaw
#: within 2 deg; see docs/real_flights.md).
NO_GIMBAL_YAW_MODELS = {"MAVIC2-ENTERPRISE-ADVANCED", "M3TD", "M3T", "M30T"}

#: DJI file-name suffix -> camera id.
SUFFIX_CAMERAS = {"W": "rgb", "V": "rgb", "Z": "zoom", "T": "thermal", "R": "thermal"}
_SUFFIX_RX = re.compile(r"^(?P<stem>.+)_(?P<suffix>[WVZTR])$", re.IGNORECASE)

#: (EXIF model, camera id) -> camera preset. Models absent here need a calibration file or EXIF.
MODEL_PRESETS: dict[tuple[str, str], str] = {
    ("ZH20T", "rgb"): "h20t_wide",
    ("ZH20T", "thermal"): "h20t_thermal",
    ("MAVIC2-ENTERPRISE-ADVANCED", "thermal"): "m2ea_thermal",
    ("MAVIC2-ENTERPRISE-ADVANCED", "rgb"): "m2ea_wide",
    ("H30T", "thermal"): "h30t_thermal",
    ("M3TD", "thermal"): "m3td_thermal",
}

#: Models that only make thermal images (the FLIR-built XT2 writes Model "FLIR").
THERMAL_ONLY_MODELS = {"FLIR", "XT2", "ZENMUSE XT2"}

#: Thermal detector pixel pitch (mm) by model, for intrinsics from the EXIF focal length.
THERMAL_PITCH_MM = {
    "FLIR": 0.017,
    "XT2": 0.017,
    "ZH20N": 0.012,
    "ZH20T": 0.012,
    "H30T": 0.012,
    "M3TD": 0.012,
    "M30T": 0.012,
}

EXTRA_COLUMNS = [
    "relative_alt_m", "alt_msl_m", "rtk_flag", "rtk_std_lon_m", "rtk_std_lat_m", "rtk_std_hgt_m",
    "lrf_distance_m", "lrf_lat", "lrf_lon", "lrf_alt_msl_m", "xmp_gimbal_yaw_deg", "raw_thermal",
]  # fmt: skip


class IngestError(RuntimeError):
    """Nothing usable in the source folder, or a config that cannot apply; names the cause."""


@dataclass
class IngestReport:
    """Every file's fate: rejected (with a reason), skipped by config, or accepted with warnings."""

    rejected: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    warnings: list[dict] = field(default_factory=list)

    def reject(self, path: Path | str, reason: str) -> None:
        logger.warning("rejected %s: %s", Path(path).name, reason)
        self.rejected.append({"file": Path(path).name, "reason": reason})

    def warn(self, path: Path | str, reason: str) -> None:
        logger.warning("%s: %s", Path(path).name, reason)
        self.warnings.append({"file": Path(path).name, "reason": reason})

    def skip(self, path: Path | str, reason: str) -> None:
        self.skipped.append({"file": Path(path).name, "reason": reason})


def _reason_key(reason: str) -> str:
    """The reason without its numbers, for counting (``"altitudes disagree by 7.1 m"`` -> ...)."""
    return re.sub(r"[-+]?\d[\d.]*", "#", reason.split(":")[0])


def camera_id_for(path: Path, md: PhotoMetadata) -> tuple[str, str]:
    """(camera id, shot key) of one file, from its DJI suffix, else its XMP ImageSource.

    Files without a DJI suffix are their own shot; a raw thermal block or an
    ``ImageSource`` of ``InfraredCamera`` makes them ``thermal``, otherwise ``rgb``.
    """
    m = _SUFFIX_RX.match(path.stem)
    if m:
        return SUFFIX_CAMERAS[m.group("suffix").upper()], m.group("stem")
    src = md.xmp.get("ImageSource", "")
    if src == "InfraredCamera" or (md.model or "").upper() in THERMAL_ONLY_MODELS:
        return "thermal", path.stem
    if any(s.marker == 0xE3 for s in md.segments):
        return "thermal", path.stem
    if src == "ZoomCamera":
        return "zoom", path.stem
    return "rgb", path.stem


def intrinsics_from_exif(md: PhotoMetadata, camera_id: str) -> tuple[Camera, str] | None:
    """A distortion-free pinhole from EXIF focal length, or ``None`` where EXIF cannot give one.

    Order: focal-plane resolution (scaled from ``ExifImageWidth`` to the stored width), the
    thermal pixel pitch of a known model, then the 35 mm-equivalent focal length (diagonal).
    """
    w, h = md.width, md.height
    f = md.focal_mm
    how = None
    fpx = None
    if f and md.focal_plane_px_per_mm:
        scale = w / md.exif_width if md.exif_width else 1.0
        fpx, how = f * md.focal_plane_px_per_mm * scale, "EXIF FocalLength x FocalPlaneResolution"
    elif f and camera_id == "thermal" and md.model in THERMAL_PITCH_MM:
        fpx, how = f / THERMAL_PITCH_MM[md.model], f"EXIF FocalLength / {md.model} pixel pitch"
    elif md.focal_35mm:
        fpx = md.focal_35mm / math.hypot(36.0, 24.0) * math.hypot(w, h)
        how = "EXIF FocalLengthIn35mmFormat (diagonal)"
    if fpx is None or not fpx > 0:
        return None
    modality = "thermal" if camera_id == "thermal" else "rgb"
    name = f"{(md.model or 'unknown').lower()}_{camera_id}_exif"
    cam = Camera(name, w, h, fpx, fpx, (w - 1) / 2, (h - 1) / 2, modality=modality, notes=how)
    return cam, how


def dewarp_camera(md: PhotoMetadata, camera_id: str) -> Camera | None:
    """Intrinsics from DJI's XMP ``DewarpData`` (``date;fx,fy,cx,cy,k1,k2,p1,p2,k3``).

    DJI gives ``cx, cy`` relative to the image centre; converted here to the pixel-centre
    convention of ``lightsout.geometry.camera`` as ``(W - 1) / 2 + cx``.
    """
    text = md.xmp.get("DewarpData")
    if not text:
        return None
    nums = text.split(";")[-1].split(",")
    try:
        fx, fy, cx, cy, k1, k2, p1, p2, k3 = (float(x) for x in nums)
    except ValueError:
        return None
    w, h = md.width, md.height
    modality = "thermal" if camera_id == "thermal" else "rgb"
    return Camera(
        f"{(md.model or 'dji').lower()}_{camera_id}_dewarp", w, h, fx, fy,
        (w - 1) / 2 + cx, (h - 1) / 2 + cy, (k1, k2, p1, p2, k3), modality,
        notes="XMP DewarpData",
    )  # fmt: skip


def _resolve_camera(
    md: PhotoMetadata, camera_id: str, calib: dict[str, Camera], conf: dict
) -> tuple[Camera | None, str]:
    """(camera, source) for one image, or (None, reason) when no intrinsics can be had."""
    if camera_id in calib:
        cam = calib[camera_id]
        if (cam.width, cam.height) != (md.width, md.height):
            return None, (
                f"calibration for '{camera_id}' is {cam.width}x{cam.height}, image is "
                f"{md.width}x{md.height}"
            )
        return cam, "calibration file"
    dw = dewarp_camera(md, camera_id)
    if dw is not None:
        return dw, "XMP DewarpData"
    preset = MODEL_PRESETS.get((md.model or "", camera_id))
    why = None
    if preset is not None:
        cam = CAMERA_PRESETS[preset]
        if (cam.width, cam.height) == (md.width, md.height):
            return cam, f"preset {preset}"
        if abs(cam.width / cam.height - md.width / md.height) < 1e-2 * cam.width / cam.height:
            return cam.scaled(md.width / cam.width), f"preset {preset} scaled to {md.width} px"
        why = f"preset {preset} is {cam.width}x{cam.height}, image is {md.width}x{md.height}"
    if conf["intrinsics_from_exif"]:
        got = intrinsics_from_exif(md, camera_id)
        if got is not None:
            return got[0], f"uncalibrated: {got[1]}" + (f" ({why})" if why else "")
    return None, why or (
        f"unknown camera model {md.model!r} for '{camera_id}' and no intrinsics in EXIF: give a"
        " calibration file (conf 'calibration')"
    )


def _plain_floats(cam: Camera) -> Camera:
    # presets built with numpy hold np.float64, which yaml.safe_dump refuses
    return replace(
        cam, fx=float(cam.fx), fy=float(cam.fy), cx=float(cam.cx), cy=float(cam.cy),
        dist=tuple(float(x) for x in cam.dist),
    )  # fmt: skip


def load_calibration(path: str | None) -> tuple[dict[str, Camera], dict[str, Mounting]]:
    """Intrinsics per camera id, and the mountings (boresight) the file gives (``mounting`` key)."""
    if path is None:
        return {}, {}
    p = Path(path)
    raw = yaml.safe_load(p.read_text()) or {}
    if not isinstance(raw, dict):
        raise IngestError(f"{p}: expected a mapping camera id -> camera parameters")
    cams, mounts = {}, {}
    for cid, d in raw.items():
        try:
            d = dict(d)
            if "mounting" in d:
                mounts[str(cid)] = Mounting.from_dict(d.pop("mounting"))
            cams[str(cid)] = Camera.from_dict(d)
        except (TypeError, ValueError) as e:
            raise IngestError(f"{p}: camera '{cid}': {e}") from e
    return cams, mounts


def msl_to_ellipsoidal(
    lat: np.ndarray, lon: np.ndarray, h_msl: np.ndarray, undulation_m: float | None
) -> tuple[np.ndarray, str]:
    """Heights above MSL -> ellipsoidal heights, and a sentence saying how.

    Args:
        lat, lon, h_msl: (N,) arrays (deg, deg, m).
        undulation_m: the geoid undulation ``N`` (``h = H + N``); ``None`` = EGM96 via pyproj.

    Returns:
        (N,) ellipsoidal heights and the ``vertical_datum`` statement.
    """
    if undulation_m is not None:
        return h_msl + float(undulation_m), f"ellipsoidal: MSL + {float(undulation_m)} m (conf)"
    from pyproj import Transformer
    from pyproj.exceptions import ProjError

    try:
        tr = Transformer.from_crs("EPSG:4326+5773", "EPSG:4979", always_xy=True, only_best=True)
        _, _, h = tr.transform(lon, lat, h_msl, errcheck=True)
        h = np.asarray(h, float)
        ok = np.isfinite(h_msl)
        # without the grid, PROJ may return the height unchanged instead of failing
        if ok.any() and np.all(np.abs(h[ok] - h_msl[ok]) > 1e-3):
            return h, "ellipsoidal: MSL (EGM96) + geoid from pyproj"
        logger.warning("no EGM96 geoid grid in pyproj: heights stay above MSL")
    except ProjError as e:
        logger.warning("no EGM96 geoid grid in pyproj (%s): heights stay above MSL", e)
    return h_msl.astype(float), (
        "msl: DJI AbsoluteAltitude (above MSL) used as ellipsoidal height; no geoid grid was"
        " available, so the site frame is offset vertically by minus the geoid undulation"
    )


def _list_images(src: Path) -> list[Path]:
    return sorted(p for p in src.iterdir() if p.is_file() and p.suffix.lower() in (".jpg", ".jpeg"))


def _sanitise(stem: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", stem)


def main(
    conf: dict | None, source_dir: str | Path, out_dir: str | Path, overwrite: bool = False
) -> Path:
    """Ingest ``source_dir`` into the flight folder ``out_dir``.

    Args:
        conf: overrides of ``default_conf`` (unknown keys are an error).
        source_dir: folder of JPEGs (DJI R-JPEG/wide/zoom, or any geotagged photos).
        out_dir: the flight folder to write; built under a temporary name and renamed at the end.
        overwrite: replace an existing flight folder.

    Returns:
        ``out_dir``.

    Raises:
        IngestError: no usable image at all, or a config value that cannot apply.
        FileExistsError: ``out_dir`` exists and ``overwrite`` is False.
    """
    conf = merge_conf(default_conf, conf, "ingest")
    src, out = Path(source_dir), Path(out_dir)
    logger.info("ingest %s -> %s with %s", src, out, conf)
    if not src.is_dir():
        raise IngestError(f"source folder {src} does not exist")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True to replace it")
    if conf["kind"] not in ("auto", "mapping", "pairs", "night"):
        raise IngestError(
            f"conf 'ingest.kind' must be auto|mapping|pairs|night, got {conf['kind']}"
        )
    if conf["thermal_display"] not in ("gray_png", "copy"):
        raise IngestError("conf 'ingest.thermal_display' must be 'gray_png' or 'copy'")
    calib, calib_mountings = load_calibration(conf["calibration"])
    report = IngestReport()

    files = _list_images(src)
    others = [p for p in src.iterdir() if p.is_file() and p not in files]
    for p in others:
        report.skip(p, "not a JPEG")
    # 1. read every file; reject what cannot be read or located
    shots: dict[str, dict[str, PhotoMetadata]] = {}
    for p in files:
        try:
            md = read_photo_metadata(p)
        except MetadataError as e:
            report.reject(p, f"unreadable: {str(e).split(': ', 1)[-1]}")
            continue
        if not md.has_exif and not md.xmp:
            report.reject(p, "no EXIF and no XMP: nothing says where or when it was taken")
            continue
        cid, key = camera_id_for(p, md)
        if cid not in conf["cameras"]:
            report.skip(p, f"camera '{cid}' not in conf 'cameras'")
            continue
        lat, lon = md.lat, md.lon
        if lat is None or lon is None:
            if not conf["keep_unlocated"]:
                report.reject(p, "no GPS position in EXIF or XMP")
                continue
            report.warn(p, "no GPS position in EXIF or XMP: kept with position_source none")
        elif abs(lat) < 1e-9 and abs(lon) < 1e-9:
            if not conf["keep_unlocated"]:
                report.reject(p, "GPS at 0/0 (no fix)")
                continue
            report.warn(p, "GPS at 0/0 (no fix): kept with position_source none")
        shot = shots.setdefault(key, {})
        if cid in shot:
            report.reject(p, f"second '{cid}' image for shot {key} (first: {shot[cid].path.name})")
            continue
        shot[cid] = md

    # 2. cameras: one intrinsics per camera id, from the first image that gives them
    cameras: dict[str, Camera] = {}
    cam_source: dict[str, str] = {}
    cam_model: dict[str, str | None] = {}
    for key in sorted(shots):
        for cid in sorted(shots[key]):
            md = shots[key][cid]
            if cid in cameras:
                if md.model != cam_model[cid]:
                    why = f"camera model {md.model!r} differs from the flight's {cam_model[cid]!r}"
                    report.reject(md.path, f"{why} for '{cid}'")
                    del shots[key][cid]
                elif (md.width, md.height) != (cameras[cid].width, cameras[cid].height):
                    c = cameras[cid]
                    why = f"size {md.width}x{md.height} differs from '{cid}' {c.width}x{c.height}"
                    report.reject(md.path, why)
                    del shots[key][cid]
                continue
            cam, how = _resolve_camera(md, cid, calib, conf)
            if cam is None:
                report.reject(md.path, how)
                del shots[key][cid]
                continue
            cameras[cid] = _plain_floats(cam)
            cam_source[cid], cam_model[cid] = how, md.model
            if how.startswith("uncalibrated"):
                report.warn(md.path, f"'{cid}' intrinsics {how}; calibrate for accurate work")
    shots = {k: v for k, v in shots.items() if v}
    if not shots:
        raise IngestError(
            f"{src}: no usable image among {len(files)} JPEGs; rejected: "
            + "; ".join(f"{r['file']}: {r['reason']}" for r in report.rejected[:10])
        )

    # 3. pairing: where the folder holds several cameras, a shot missing one is a warning
    present = sorted({cid for v in shots.values() for cid in v})
    if len(present) > 1:
        for key, v in sorted(shots.items()):
            for cid in present:
                if cid not in v:
                    report.warn(next(iter(v.values())).path, f"shot {key} has no '{cid}' image")
    kind = conf["kind"]
    if kind == "auto":
        has_rgb, has_t = "rgb" in present, "thermal" in present
        kind = "pairs" if (has_rgb and has_t) else ("night" if has_t else "mapping")

    # 4. the frame table
    ref_order = ["rgb", "thermal", "zoom"]
    rows = []
    for key, v in sorted(shots.items()):
        ref = next(v[c] for c in ref_order if c in v)
        rows.append(_frame_row(_sanitise(key), ref, v, conf, report))
    frames = pd.DataFrame(rows)
    t = frames.pop("_datetime")
    if t.notna().any():
        t0 = t.dropna().min()
        frames["time_s"] = [(x - t0).total_seconds() if x is not None else np.nan for x in t]
    else:
        frames["time_s"] = np.nan
    for _, r in frames[frames.time_s.isna()].iterrows():
        report.warn(r["_file"], "no DateTimeOriginal: time_s is NaN")
    frames = frames.sort_values(["time_s", "frame_id"], na_position="last").reset_index(drop=True)
    _check_altitudes(frames, conf["altitude_tolerance_m"], report)
    yaw_replaced = frames.gimbal_yaw_deg.notna() & (
        frames.gimbal_yaw_deg != frames.xmp_gimbal_yaw_deg
    )

    located = frames.lat.notna()
    h_msl = frames.alt_msl_m.to_numpy(float)
    if (located & frames.alt_msl_m.isna()).any():
        for _, r in frames[located & frames.alt_msl_m.isna()].iterrows():
            report.warn(r["_file"], "no altitude in EXIF or XMP: height unknown (NaN)")
    h_ell, vertical = msl_to_ellipsoidal(
        frames.lat.to_numpy(float), frames.lon.to_numpy(float), h_msl, conf["geoid_undulation_m"]
    )
    if conf["origin"] is not None:
        lat0, lon0, h0 = (float(x) for x in conf["origin"])
    else:
        ok = np.flatnonzero(located.to_numpy() & np.isfinite(h_ell))
        if ok.size == 0:
            raise IngestError(f"{src}: no shot has a position and an altitude to set the origin")
        i0 = int(ok[0])
        lat0, lon0, h0 = float(frames.lat[i0]), float(frames.lon[i0]), float(h_ell[i0])
    site = LocalFrame(lat0, lon0, h0)
    frames["alt_m"] = h_ell
    enu = np.full((len(frames), 3), np.nan)
    if located.any():
        m = located.to_numpy()
        enu[m] = site.geodetic_to_enu(frames.lat[m].to_numpy(), frames.lon[m].to_numpy(), h_ell[m])
    frames["x_m"], frames["y_m"], frames["z_m"] = enu[:, 0], enu[:, 1], enu[:, 2]
    frames["height_m"] = frames["z_m"]

    # 5. write, under a temporary name
    tmp = out.with_name(out.name + ".ingest-tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    img_cols = {c: [""] * len(frames) for c in cameras}
    raw_col = [""] * len(frames)
    raw_stats = []
    for i, r in frames.iterrows():
        fid = r["frame_id"]
        for cid, md in r["_images"].items():
            if cid == "thermal" and conf["thermal_display"] == "gray_png":
                rel = Path("images") / cid / f"{fid}.png"
                _write_gray_png(md.path, tmp / rel)
            else:
                rel = Path("images") / cid / f"{fid}{md.path.suffix.lower()}"
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(md.path, tmp / rel)
            img_cols[cid][i] = rel.as_posix()
            if cid == "thermal" and conf["write_raw_thermal"]:
                try:
                    raw = read_thermal_raw(md.segments, md.width, md.height)
                except RawThermalError as e:
                    report.warn(md.path, f"raw thermal block not read: {e}")
                    raw = None
                if raw is None:
                    report.warn(md.path, "no DJI raw thermal block (APP3): display image only")
                    continue
                rel_raw = Path("raw") / "thermal" / f"{fid}.png"
                _write_u16_png(raw, tmp / rel_raw)
                raw_col[i] = rel_raw.as_posix()
                raw_stats.append(
                    {
                        "frame_id": fid,
                        "model": md.model,
                        "raw_p1_p50_p99": [float(x) for x in np.percentile(raw, [1, 50, 99])],
                        "thermal_params": read_thermal_params(md.segments),
                        "display_palette": md.description,
                    }
                )
    for cid, col in img_cols.items():
        frames[f"image_{cid}"] = col
    frames["raw_thermal"] = raw_col
    files_col = frames.pop("_images").map(lambda d: {c: m.path.name for c, m in d.items()})
    frames.pop("_file")
    frames = frames[FRAME_COLUMNS + EXTRA_COLUMNS + [f"image_{c}" for c in sorted(cameras)]]

    mountings = {cid: calib_mountings.get(cid, Mounting()) for cid in cameras}
    calibrated = sorted(set(calib_mountings) & set(cameras))
    mounting_note = (
        f"mountings of {calibrated} from the calibration file; the others identity"
        if calibrated
        else "identity mountings: boresight offsets between cameras not calibrated"
    )
    meta = {
        "source": str(src.resolve()),
        "time_of_day": {"night": "night", "mapping": "day"}.get(kind, "unknown"),
        "vertical_datum": vertical,
        "attitude_nan_means": "not recorded by the camera; estimate it (SfM) before camera_pose",
        "height_m_means": "z_m from DJI AbsoluteAltitude (fused barometric/GNSS altitude)",
        "intrinsics_source": cam_source,
        "camera_models": cam_model,
        "camera_yaw": f"{int(yaw_replaced.sum())} frames take the aircraft yaw (conf camera_yaw_from"
        f" {conf['camera_yaw_from']!r}); XMP GimbalYawDegree kept in xmp_gimbal_yaw_deg",
        "mounting_note": mounting_note,
        "ingest_conf": conf,
    }
    flight = Flight(
        tmp, conf["name"] or src.name, kind, site, cameras, mountings, frames, None, meta
    )
    write_flight(flight, overwrite=True)
    counts = Counter(_reason_key(r["reason"]) for r in report.rejected)
    wcounts = Counter(_reason_key(r["reason"]) for r in report.warnings)
    summary = {
        "source": str(src.resolve()),
        "kind": kind,
        "n_files": len(files) + len(others),
        "n_jpeg": len(files),
        "n_frames": len(frames),
        "n_images": {cid: int((frames[f"image_{cid}"] != "").sum()) for cid in sorted(cameras)},
        "n_raw_thermal": int((frames.raw_thermal != "").sum()),
        "n_rejected": len(report.rejected),
        "n_skipped": len(report.skipped),
        "n_warnings": len(report.warnings),
        "n_camera_yaw_from_aircraft": int(yaw_replaced.sum()),
        "rejected_by_reason": dict(counts),
        "warnings_by_reason": dict(wcounts),
        "position_source": dict(Counter(frames.position_source)),
        "vertical_datum": vertical,
        "intrinsics_source": cam_source,
        "rejected": report.rejected,
        "skipped": report.skipped,
        "warnings": report.warnings,
        "source_files": dict(zip(frames.frame_id, files_col, strict=True)),
        "raw_thermal": raw_stats,
    }
    (tmp / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    if out.exists():
        shutil.rmtree(out)
    tmp.replace(out)
    logger.info(
        "ingested %d frames (%s) into %s: %d rejected, %d skipped, %d warnings",
        len(frames), kind, out, len(report.rejected), len(report.skipped), len(report.warnings),
    )  # fmt: skip
    return out


def _frame_row(
    fid: str, ref: PhotoMetadata, images: dict[str, PhotoMetadata], conf: dict, report: IngestReport
) -> dict:
    lat, lon = ref.lat, ref.lon
    if lat is not None and lon is not None and abs(lat) < 1e-9 and abs(lon) < 1e-9:
        lat = lon = None
    rtk = ref.xmp_float("RtkFlag")
    if lat is None:
        source = "none"
    elif rtk is not None and rtk >= conf["rtk_fixed_flag"]:
        source = "rtk"
    else:
        source = "gps"
    nan = float("nan")

    def xf(key: str) -> float:
        v = ref.xmp_float(key)
        return nan if v is None else v

    return {
        "frame_id": fid,
        "_datetime": ref.datetime,
        "_file": ref.path,
        "_images": images,
        "lat": nan if lat is None else lat,
        "lon": nan if lon is None else lon,
        "alt_msl_m": nan if ref.alt_msl_m is None else ref.alt_msl_m,
        "_exif_alt": nan if ref.exif_alt_m is None else ref.exif_alt_m,
        "relative_alt_m": xf("RelativeAltitude"),
        "aircraft_yaw_deg": xf("FlightYawDegree"),
        "aircraft_pitch_deg": xf("FlightPitchDegree"),
        "aircraft_roll_deg": xf("FlightRollDegree"),
        "gimbal_yaw_deg": _camera_yaw(ref, conf, xf),
        "xmp_gimbal_yaw_deg": xf("GimbalYawDegree"),
        "gimbal_pitch_deg": xf("GimbalPitchDegree"),
        "gimbal_roll_deg": xf("GimbalRollDegree"),
        "position_source": source,
        "rtk_flag": nan if rtk is None else rtk,
        "rtk_std_lon_m": xf("RtkStdLon"),
        "rtk_std_lat_m": xf("RtkStdLat"),
        "rtk_std_hgt_m": xf("RtkStdHgt"),
        "lrf_distance_m": xf("LRFTargetDistance"),
        "lrf_lat": xf("LRFTargetLat"),
        "lrf_lon": xf("LRFTargetLon"),
        "lrf_alt_msl_m": xf("LRFTargetAbsAlt"),
    }


def _camera_yaw(ref: PhotoMetadata, conf: dict, xf) -> float:
    mode = conf["camera_yaw_from"]
    if mode not in ("auto", "gimbal", "aircraft"):
        raise IngestError(f"conf 'ingest.camera_yaw_from' must be auto|gimbal|aircraft, got {mode}")
    if mode == "auto":
        mode = "aircraft" if (ref.model or "").upper() in NO_GIMBAL_YAW_MODELS else "gimbal"
    return xf("FlightYawDegree") if mode == "aircraft" else xf("GimbalYawDegree")


def _check_altitudes(frames: pd.DataFrame, tol: float, report: IngestReport) -> None:
    """Warn per file where EXIF and XMP altitudes, or a shot's take-off altitude, disagree."""
    exif_alt = frames.pop("_exif_alt")
    gap = (frames.alt_msl_m - exif_alt).abs()
    for i in np.flatnonzero((gap > tol).to_numpy()):
        report.warn(
            frames._file[i],
            f"altitudes disagree: XMP AbsoluteAltitude {frames.alt_msl_m[i]:.2f} m vs EXIF "
            f"GPSAltitude {exif_alt[i]:.2f} m",
        )
    takeoff = frames.alt_msl_m - frames.relative_alt_m
    if takeoff.notna().sum() >= 2:
        dev = (takeoff - takeoff.median()).abs()
        for i in np.flatnonzero((dev > tol).to_numpy()):
            report.warn(
                frames._file[i],
                f"altitudes disagree: take-off altitude (Absolute - Relative) {takeoff[i]:.2f} m is"
                f" {dev[i]:.2f} m from the flight's median {takeoff.median():.2f} m",
            )


def _write_gray_png(src: Path, dst: Path) -> None:
    import cv2

    img = cv2.imread(str(src), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise MetadataError(f"{src}: OpenCV cannot decode it")
    dst.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(dst), img):
        raise OSError(f"could not write {dst}")


def _write_u16_png(raw: np.ndarray, dst: Path) -> None:
    import cv2

    dst.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(dst), raw.astype(np.uint16)):
        raise OSError(f"could not write {dst}")


def read_raw_thermal(flight_root: str | Path, rel: str) -> np.ndarray:
    """Read a raw thermal PNG written by ingestion: (H, W) uint16 counts (not temperatures)."""
    import cv2

    p = Path(flight_root) / rel
    a = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if a is None or a.dtype != np.uint16:
        raise MetadataError(f"{p}: not a 16-bit raw thermal PNG")
    return a
