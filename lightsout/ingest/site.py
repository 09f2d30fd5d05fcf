"""A real site from three DJI folders: the pipeline's stand-in for the twin stage.

``ingest_site(conf, out_dir)`` writes the layout the twin stage writes, so every later stage runs
on a real site unchanged::

    OUT/
      site.yaml                 # source: real, origin, the three source folders, what ingest kept
      site.rrd                  # the flights: paths, shots, sample frames
      correspondences.csv       # the clicked RGB-thermal pairs, for the align stage
      flights/day_mapping/      # lightsout ingest, kind mapping (RGB, RTK/GNSS positions)
      flights/day_pairs/        # lightsout ingest, kind pairs (wide + thermal of each shot)
      flights/night/            # lightsout ingest, kind night, then deny-gnss: GNSS -> truth/,
                                # a drifting VIO-like prior in frames.csv

Config (one real site, params.yaml ``ingest.sites.<name>``; ``default_conf``):

- ``mapping``, ``pairs``, ``night``: the folders of DJI JPEGs (required).
- ``correspondences``: a CSV of RGB-thermal pixel pairs clicked on the pairs flight
  (``lightsout.segmentation.align.read_correspondences``; required, as a real flight has no depth
  to find them), copied to ``OUT/correspondences.csv`` where the ``align`` stage finds it.
- ``origin``: ``[lat, lon, h]`` (h ellipsoidal) of the site frame, shared by the three flights;
  None = the mapping flight's first shot.
- ``ingest``: overrides of ``lightsout.ingest.ingest_flight.default_conf`` for the three flights
  (``geoid_undulation_m``, ``calibration``, ...); ``kind`` and ``origin`` are set here.
- ``deny_gnss``: overrides of ``lightsout.ingest.deny_gnss.default_conf`` for the night flight.
- ``boresight``: where the thermal camera's mounting on the gimbal (its boresight against the
  RGB camera) comes from. ``auto``: the calibration file's (``ingest.calibration``, a camera's
  ``mounting``) where it has one, else fitted to the clicked pairs
  (``lightsout.ingest.boresight``); ``clicks``: fitted to the clicks even where the file has
  one (its translation is kept, and the two rotations' difference reported); ``off``: the
  file's or the identity, never fitted. The fitted mounting goes into the pairs and night
  flights' ``cameras.yaml``, and the fit (rotation, residuals, inliers) into ``site.yaml``.
- ``boresight_fit``: overrides of ``lightsout.ingest.boresight.default_conf``.

What a real site lacks, later stages report rather than invent: the twin source of ``aggregate``
and the teacher's and student's scores skip flights without true labels, ``align`` takes the
site's clicked ``correspondences.csv``, and the map is not scored against a true surface.
The night flight's truth is the aircraft's own GNSS/RTK (``truth_source: aircraft_gnss``).
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import numpy as np
import yaml

from ..config import merge_conf
from ..flight import read_flight, set_mounting
from ..geometry.rotations import rotation_vector_deg
from . import deny_gnss
from .boresight import BoresightError, fit_boresight, fitted_mounting
from .ingest_flight import IngestError, load_calibration
from .ingest_flight import main as ingest_flight

logger = logging.getLogger(__name__)

default_conf: dict = {
    "mapping": None,
    "pairs": None,
    "night": None,
    "correspondences": None,
    "origin": None,
    "ingest": {},
    "deny_gnss": {},
    "boresight": "auto",
    "boresight_fit": {},
}

BORESIGHT_SOURCES = ("auto", "clicks", "off")
#: the camera ids ingest gives the wide and thermal cameras (lightsout.ingest.ingest_flight)
RGB_CAMERA, THERMAL_CAMERA = "rgb", "thermal"

#: source key -> (flight folder under OUT/flights, ingest kind)
FLIGHTS = {"mapping": ("day_mapping", "mapping"), "pairs": ("day_pairs", "pairs"),
           "night": ("night", "night")}  # fmt: skip


def ingest_site(conf: dict, out_dir: str | Path, recording: bool = True) -> Path:
    """Ingest a real site's three flights into ``out_dir`` (built whole, then renamed).

    Raises:
        IngestError: a source folder or the correspondences not given or unusable, an origin
            that is not [lat, lon, h], or a flight ingest refuses (its message names the file).
        DenyGnssError: the night flight cannot become a GNSS-denied test (e.g. shots without
            GNSS). IngestError also for clicks that give no boresight (``boresight`` auto or
            clicks; the message says why). On any error the site's earlier output, if any, is
            left as it was.
    """
    conf = merge_conf(default_conf, conf, "ingest.sites.<site>")
    missing = [k for k in (*FLIGHTS, "correspondences") if not conf[k]]
    if missing:
        raise IngestError(
            f"a real site needs {', '.join(missing)} "
            "(params.yaml ingest.sites.<site>: mapping, pairs, night, correspondences)"
        )
    for key in FLIGHTS:
        if not Path(conf[key]).is_dir():
            raise IngestError(f"{key} folder {conf[key]} does not exist")
    from ..segmentation.align import read_correspondences  # imports torch: only here

    try:
        uv_rgb, uv_thermal = read_correspondences(conf["correspondences"])
    except (OSError, ValueError) as e:
        raise IngestError(f"correspondences {conf['correspondences']}: {e}") from e
    if len(uv_rgb) < 4:
        raise IngestError(
            f"correspondences {conf['correspondences']}: {len(uv_rgb)} pairs, a homography needs "
            "at least 4 (the paper clicked 120; 20-40 well spread is enough)"
        )
    if conf["boresight"] not in BORESIGHT_SOURCES:
        raise IngestError(
            f"boresight must be one of {BORESIGHT_SOURCES}, got {conf['boresight']!r}"
        )
    origin = conf["origin"]
    if origin is not None and (len(origin) != 3 or not all(map(_is_number, origin))):
        raise IngestError(f"origin must be [lat, lon, h] in degrees and metres, got {origin}")
    out = Path(out_dir)
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "flights").mkdir(parents=True)
    try:
        origin, kept, boresight = _ingest_flights(conf, tmp, origin, (uv_rgb, uv_thermal))
        shutil.copyfile(conf["correspondences"], tmp / "correspondences.csv")
        meta = {
            "source": "real",
            "origin": {"lat0": origin[0], "lon0": origin[1], "h0": origin[2]},
            "flights": kept,
            "night_truth": "aircraft GNSS/RTK (deny-gnss)",
            "boresight": boresight,
            "conf": conf,
        }
        (tmp / "site.yaml").write_text(yaml.safe_dump(meta, sort_keys=False))
        if recording:
            record_real_site(tmp, tmp / "site.rrd")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)  # an existing OUT is left as it was
        raise
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    logger.info("real site %s: %s", out, {k: v["frames"] for k, v in kept.items()})
    return out


def _ingest_flights(
    conf: dict, tmp: Path, origin: list | None, clicks: tuple[np.ndarray, np.ndarray]
) -> tuple[list, dict, dict]:
    """The three flights into ``tmp/flights``; returns the origin, what each kept, the boresight."""
    kept = {}
    for key, (name, kind) in FLIGHTS.items():
        dest = tmp / "flights" / (name if key != "night" else "night_gnss")
        iconf = {**conf["ingest"], "kind": kind, "name": name, "origin": origin}
        ingest_flight(iconf, conf[key], dest)
        if origin is None:  # the mapping flight's first shot, for the other two
            o = (yaml.safe_load((dest / "flight.yaml").read_text()))["origin"]
            origin = [o["lat0"], o["lon0"], o["h0"]]
        summary = json.loads((dest / "summary.json").read_text())
        kept[name] = {
            "source": str(conf[key]),
            "frames": summary.get("n_frames"),
            "rejected": summary.get("n_rejected"),
            "warnings": summary.get("warnings_by_reason"),
        }
    boresight = _boresight(conf, tmp / "flights", clicks)
    deny_gnss.main(conf["deny_gnss"], tmp / "flights" / "night_gnss", tmp / "flights" / "night")
    shutil.rmtree(tmp / "flights" / "night_gnss")  # its images live on as hard links or copies
    return origin, kept, boresight


def _boresight(conf: dict, flights: Path, clicks: tuple[np.ndarray, np.ndarray]) -> dict:
    """The thermal mounting per ``conf["boresight"]``; fitted ones go into the thermal flights."""
    _, file_mountings = load_calibration(conf["ingest"].get("calibration"))
    in_file = THERMAL_CAMERA in file_mountings
    if conf["boresight"] == "off" or (conf["boresight"] == "auto" and in_file):
        return {"source": "calibration file" if in_file else "identity: not calibrated, not fitted"}
    pairs = read_flight(flights / "day_pairs")
    missing = [c for c in (RGB_CAMERA, THERMAL_CAMERA) if c not in pairs.cameras]
    if missing:
        raise IngestError(
            f"{pairs.root}: no camera {missing} to fit the boresight to (cameras: "
            f"{sorted(pairs.cameras)}); set ingest.sites.<site>.boresight: off"
        )
    try:
        fit = fit_boresight(
            *clicks, pairs.cameras[RGB_CAMERA], pairs.cameras[THERMAL_CAMERA],
            conf["boresight_fit"],
        )  # fmt: skip
    except BoresightError as e:
        raise IngestError(
            f"correspondences {conf['correspondences']}: no boresight: {e} (or set "
            "ingest.sites.<site>.boresight: off to ingest with the identity)"
        ) from e
    old = pairs.mountings[THERMAL_CAMERA]
    mounting = fitted_mounting(pairs.mountings, fit, RGB_CAMERA, THERMAL_CAMERA)
    note = (
        f"mounting of {THERMAL_CAMERA} fitted to {fit.n_inliers} of {fit.n_pairs} clicked pairs "
        f"(boresight {fit.angle_deg:.3f} deg, median residual {fit.residual_median_px:.2f} px; "
        "lightsout.ingest.boresight); the others "
        + ("from the calibration file" if file_mountings else "identity")
    )
    for name in ("day_pairs", "night_gnss"):
        set_mounting(flights / name, THERMAL_CAMERA, mounting, note)
    out = {"source": "clicks", **fit.summary()}
    if in_file:
        d = old.R_gimbal_from_cam.T @ mounting.R_gimbal_from_cam
        out["vs_calibration_file_deg"] = round(float(np.linalg.norm(rotation_vector_deg(d))), 6)
    return out


def record_real_site(site_dir: Path, path: Path, frames_per_flight: int = 4) -> Path:
    """The site's recording: its flights (no world mesh: a real site has none until it is mapped)."""
    from ..recording import log_site_flights, open_recording

    rec = open_recording("lightsout_site", path)
    log_site_flights(rec, Path(site_dir), frames_per_flight)
    rec.flush()
    rec.disconnect()
    return path


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)
