"""Write a twin site's flights as DJI photo folders, to rehearse the real-data path end to end.

The inverse of ingestion, so it lives beside it (and outside ``lightsout/twin``, the twin stage's
dependency: changing the exporter does not regenerate the twin sites).

A real site reaches lightsout as three folders of DJI JPEGs (a day mapping flight, RGB-thermal
pairs, a night flight) and nothing else: no true labels, no depth. ``export_site``
writes a twin site in exactly that form, so that ``lightsout ingest`` and the pipeline's ``ingest``
stage (params.yaml ``ingest.sites``) can be run, and scored, on data whose truth is known::

    OUT/
      mapping/DJI_0000_W.JPG ...          # day RGB, RTK-fixed positions (RtkFlag 50)
      pairs/DJI_0000_W.JPG, DJI_0000_T.JPG ...  # wide + thermal of one shot
      night/DJI_0000_T.JPG ...            # thermal R-JPEGs (APP3 raw counts), GNSS positions
      calibration.yaml                    # the twin's intrinsics and mountings (a calibrated user's)
      correspondences.csv                 # 40 RGB-thermal pairs (what a user would click)
      export.yaml                         # origin, geoid undulation, what was exported

Each photo carries what a DJI aircraft writes: EXIF GPS (height above mean sea level, with the
geoid undulation ``geoid_undulation_m`` taken off the twin's ellipsoidal heights), the drone-dji
XMP packet (absolute and take-off-relative altitude, absolute gimbal angles, aircraft yaw) and the
capture time to the millisecond. The pose written is what the aircraft recorded
(``recorded_poses``): the twin's onboard attitude, its RTK positions by day, and at night its
GNSS position (the twin's truth) in place of the VIO prior it keeps in ``frames.csv``. What
the real path loses, it loses here too: the thermal depth (pairs come from
``correspondences.csv`` instead), the labels, and with ``boresight=False`` the RGB-thermal
boresight (DJI metadata has none: a calibration gives it, or ingest fits it to the clicks,
``lightsout.ingest.boresight``).

``correspondences.csv`` stands in for clicking: well-spread pixel pairs on a few pairs shots,
from the twin's true thermal depth (``lightsout.segmentation.align.correspondences_from_depth``),
each moved by ``click_noise_px`` (1 sigma per axis) as a careful human click would be.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import struct
from datetime import datetime, timedelta
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import yaml

from ..flight import read_flight

logger = logging.getLogger(__name__)

#: The flights a site exports, as (twin flight, output folder, cameras, DJI suffix per camera).
EXPORTS = (
    ("day_mapping", "mapping", ("rgb",)),
    ("day_pairs", "pairs", ("rgb", "thermal")),
    ("night", "night", ("thermal",)),
)
SUFFIX = {"rgb": "W", "thermal": "T"}
#: Raw counts written in the APP3 block: a linear map of the 8-bit display image.
RAW_GAIN, RAW_OFFSET = 16, 15000


def _dms(v: float) -> tuple:
    v = abs(v)
    d = int(v)
    m = int((v - d) * 60)
    s = (v - d - m / 60) * 3600
    return (d, m, round(s, 4))


def write_dji_jpeg(
    path: Path,
    lat: float,
    lon: float,
    alt_msl: float,
    rel_alt: float,
    gimbal=(0.0, -90.0, 0.0),
    model: str = "ZH20T",
    size=(640, 512),
    raw: np.ndarray | None = None,
    when: str | datetime = "2024:05:01 21:00:00",
    exif_alt: float | None = None,
    xmp_extra: str = "",
    seed: int = 0,
    image: np.ndarray | None = None,
    aircraft_yaw: float | None = None,
    quality: int = 80,
) -> Path:
    """A JPEG with EXIF GPS, a drone-dji XMP packet and, optionally, an APP3 raw thermal block.

    ``image``: RGB (H, W, 3) or grey (H, W) uint8; None = random pixels of ``size``. ``when``: the
    EXIF ``DateTimeOriginal`` string, or a datetime (then ``SubSecTimeOriginal`` holds its ms).
    ``gimbal``: absolute (yaw, pitch, roll) in degrees, DJI conventions.
    """
    from PIL import Image

    rng = np.random.default_rng(seed)
    if image is None:
        image = rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
    img = Image.fromarray(image)
    exif = Image.Exif()
    stamp = when.strftime("%Y:%m:%d %H:%M:%S") if isinstance(when, datetime) else when
    exif[271], exif[272], exif[306] = "DJI", model, stamp
    gps = exif.get_ifd(0x8825)
    gps[1], gps[2] = ("N" if lat >= 0 else "S"), _dms(lat)
    gps[3], gps[4] = ("E" if lon >= 0 else "W"), _dms(lon)
    gps[5], gps[6] = b"\x00", float(alt_msl if exif_alt is None else exif_alt)
    sub = exif.get_ifd(0x8769)
    sub[36867] = stamp
    if isinstance(when, datetime):
        sub[37521] = f"{when.microsecond // 1000:03d}"
    sub[37386] = 13.5
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, "JPEG", exif=exif.tobytes(), quality=quality)
    y, p, r = gimbal
    ay = y if aircraft_yaw is None else aircraft_yaw
    xmp = (
        '<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/'
        '22-rdf-syntax-ns#"><rdf:Description xmlns:drone-dji="http://www.dji.com/drone-dji/1.0/"'
        f' drone-dji:GpsLatitude="{lat:.9f}" drone-dji:GpsLongitude="{lon:+.9f}"'
        f' drone-dji:AbsoluteAltitude="{alt_msl:+.3f}" drone-dji:RelativeAltitude="{rel_alt:+.3f}"'
        f' drone-dji:GimbalYawDegree="{y:+.6f}" drone-dji:GimbalPitchDegree="{p:+.6f}"'
        f' drone-dji:GimbalRollDegree="{r:+.6f}" drone-dji:FlightYawDegree="{ay:+.2f}"'
        ' drone-dji:FlightPitchDegree="+0.00" drone-dji:FlightRollDegree="+0.00"'
        f" {xmp_extra}/></rdf:RDF></x:xmpmeta>"
    ).encode()
    segs = [
        b"\xff\xe1" + struct.pack(">H", len(xmp) + 31) + b"http://ns.adobe.com/xap/1.0/\x00" + xmp
    ]
    if raw is not None:
        block = raw.astype("<u2").tobytes()
        for i in range(0, len(block), 65530):
            chunk = block[i : i + 65530]
            segs.append(b"\xff\xe3" + struct.pack(">H", len(chunk) + 2) + chunk)
    b = path.read_bytes()
    # insert after the EXIF APP1 (Pillow writes SOI, APP0?, APP1)
    i = 2
    while b[i + 1] in (0xE0, 0xE1):
        (n,) = struct.unpack(">H", b[i + 2 : i + 4])
        i += 2 + n
    path.write_bytes(b[:i] + b"".join(segs) + b[i:])
    return path


def export_site(
    site_dir: str | Path,
    out_dir: str | Path,
    geoid_undulation_m: float = -34.0,
    n_correspondences: int = 40,
    click_noise_px: float = 0.5,
    seed: int = 0,
    overwrite: bool = False,
    boresight: bool = True,
) -> Path:
    """Write ``site_dir`` (a twin site) as DJI folders under ``out_dir``; returns ``out_dir``.

    ``boresight``: write the cameras' mountings into ``calibration.yaml`` (a user who calibrated
    the RGB-thermal boresight); False leaves them out, so a single flight's ingest takes identity
    mountings and a site's ingest fits the boresight to the clicks (``boresight: auto``).

    Raises:
        FileExistsError: ``out_dir`` exists and ``overwrite`` is False.
        FileNotFoundError: ``site_dir`` is not a twin site (no ``site.yaml`` or world), or a
            flight has no truth poses.
    """
    site, out = Path(site_dir), Path(out_dir)
    meta_path = site / "site.yaml"
    for need in (meta_path, site / "world" / "site.npz"):
        if not need.exists():
            raise FileNotFoundError(f"{site} is not a twin site: {need} is missing")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True to replace it")
    meta = yaml.safe_load(meta_path.read_text())
    take_off_z = float(meta["take_off_z_m"])
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    t0 = datetime(2024, 5, 1, 21, 0, 0)
    counts, calibration = {}, {}
    for flight_name, folder, cameras in EXPORTS:
        fl = read_flight(site / "flights" / flight_name)
        if fl.truth is None:
            raise FileNotFoundError(f"{fl.root}: no truth/poses.csv to write as GNSS")
        start = t0 + timedelta(hours=2 if flight_name == "night" else 0)
        xmp = 'drone-dji:RtkFlag="50"' if flight_name != "night" else ""
        for k, r in enumerate(recorded_poses(fl).itertuples()):
            for cam in cameras:
                src = fl.image_path(cam, r.frame_id)
                if src is None:
                    continue
                if cam == "thermal":
                    image = cv2.imread(str(src), cv2.IMREAD_GRAYSCALE)
                    raw = image.astype(np.uint16) * RAW_GAIN + RAW_OFFSET
                else:
                    image = cv2.imread(str(src), cv2.IMREAD_COLOR)[..., ::-1].copy()
                    raw = None
                if image is None:
                    raise OSError(f"{src}: cannot read the twin image")
                write_dji_jpeg(
                    tmp / folder / f"DJI_{k:04d}_{SUFFIX[cam]}.JPG",
                    r.lat, r.lon, r.alt_m - geoid_undulation_m, r.z_m - take_off_z,
                    gimbal=(r.gimbal_yaw_deg, r.gimbal_pitch_deg, r.gimbal_roll_deg),
                    size=(image.shape[1], image.shape[0]), raw=raw, image=image,
                    when=start + timedelta(seconds=float(r.time_s)),
                    aircraft_yaw=r.aircraft_yaw_deg, xmp_extra=xmp, quality=95,
                )  # fmt: skip
                counts[folder] = counts.get(folder, 0) + 1
            for cam in cameras:
                calibration[cam] = fl.cameras[cam].to_dict()
                if boresight:
                    calibration[cam]["mounting"] = fl.mountings[cam].to_dict()
    pairs = read_flight(site / "flights" / "day_pairs")
    _write_clicks(pairs, tmp / "correspondences.csv", n_correspondences, click_noise_px, rng)
    (tmp / "calibration.yaml").write_text(yaml.safe_dump(calibration, sort_keys=False))
    o = meta["origin"]
    export = {
        "exported_from": str(site),
        "preset": meta.get("preset"),
        "origin": [o["lat0"], o["lon0"], o["h0"]],
        "geoid_undulation_m": geoid_undulation_m,
        "images": counts,
        "correspondences": {"n": n_correspondences, "click_noise_px": click_noise_px},
        "boresight_in_calibration": boresight,
        "not_exported": ["true labels", "true depth"] + ([] if boresight else ["the boresight"]),
    }
    (tmp / "export.yaml").write_text(yaml.safe_dump(export, sort_keys=False))
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    logger.info("exported %s as DJI folders to %s: %s", site, out, counts)
    return out


def recorded_poses(flight) -> pd.DataFrame:
    """What a DJI aircraft would have written into each photo of a twin flight.

    Its onboard estimates (``frames.csv``: attitude, and by day the RTK positions with their
    noise), except that at night, where ``frames.csv`` holds the drifting VIO prior instead, the
    position is the aircraft's GNSS, which the twin takes as exact (``truth/poses.csv``).
    """
    frames = flight.frames.reset_index(drop=True)
    if flight.kind != "night":
        return frames
    pos = ["lat", "lon", "alt_m", "x_m", "y_m", "z_m"]
    truth = flight.truth.set_index("frame_id")
    if not set(frames.frame_id) <= set(truth.index):
        raise FileNotFoundError(f"{flight.root}: frames without a truth pose")
    frames[pos] = truth.loc[frames.frame_id, pos].to_numpy()
    return frames


def ingest_site_conf(export_dir: str | Path) -> dict:
    """The ``params.yaml`` ``ingest.sites.<name>`` entry for an export (paths made absolute)."""
    d = Path(export_dir).resolve()
    meta = yaml.safe_load((d / "export.yaml").read_text())
    return {
        "mapping": str(d / "mapping"),
        "pairs": str(d / "pairs"),
        "night": str(d / "night"),
        "correspondences": str(d / "correspondences.csv"),
        "origin": meta["origin"],
        "ingest": {
            "geoid_undulation_m": meta["geoid_undulation_m"],
            "calibration": str(d / "calibration.yaml"),
        },
    }


def _write_clicks(pairs, path: Path, n: int, noise_px: float, rng: np.random.Generator) -> None:
    """``n`` well-spread RGB-thermal pixel pairs, as a careful user would click them."""
    from ..segmentation.align import correspondences_from_depth, write_correspondences

    uv_r, uv_t = correspondences_from_depth(pairs)  # up to 30 on each of 4 shots
    pick = rng.choice(len(uv_r), size=min(n, len(uv_r)), replace=False)
    uv_r = uv_r[pick] + rng.normal(0.0, noise_px, (len(pick), 2))
    uv_t = uv_t[pick] + rng.normal(0.0, noise_px, (len(pick), 2))
    write_correspondences(path, uv_r, uv_t)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("site", type=Path, help="a twin site folder (lightsout twin --out)")
    p.add_argument("--out", type=Path, required=True, help="where the DJI folders go")
    p.add_argument("--geoid-undulation", type=float, default=-34.0,
                   help="N in h = H_msl + N: EXIF/XMP heights are h - N (default -34, Kingston)")  # fmt: skip
    p.add_argument("--correspondences", type=int, default=40,
                   help="RGB-thermal pairs written to correspondences.csv (default 40)")  # fmt: skip
    p.add_argument("--click-noise", type=float, default=0.5,
                   help="their noise, px per axis, 1 sigma (default 0.5)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-boresight", action="store_true",
                   help="leave the cameras' mountings out of calibration.yaml (an uncalibrated user)")  # fmt: skip
    p.add_argument("--overwrite", action="store_true")


def run(args: argparse.Namespace) -> int:
    out = export_site(
        args.site, args.out, args.geoid_undulation, args.correspondences, args.click_noise,
        args.seed, overwrite=args.overwrite, boresight=not args.no_boresight,
    )  # fmt: skip
    name = f"{Path(args.site).name}_dji"
    print(f"# {out}: declare it in params.yaml (and add {name} to sites):")
    print(yaml.safe_dump({"ingest": {"sites": {name: ingest_site_conf(out)}}}, sort_keys=False))
    return 0
