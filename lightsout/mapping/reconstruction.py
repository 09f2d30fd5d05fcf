"""SfM of a daytime flight with pycolmap, georeferenced to the site's ENU frame.

Steps: SIFT features; matching (exhaustive for small sets, else the GPS-nearest pairs, written as
an imported pair list, or sequential when there is no GPS); incremental mapping (single model,
fixed seed and threads), with the RTK positions as position priors in its bundle adjustments
(``prior_position_std_m``); a robust Sim3 from the SfM camera centres to the flight's positions
(``georeference.fit_sim3``, with viewing-direction priors so a single-line flight cannot leave the
model rolled about the track); the model is transformed into ENU and written.

Outputs (``main``)::

    OUT/
      database.db        # COLMAP database (features, matches)
      sparse/            # the georeferenced COLMAP model (ENU metres), cameras/images/points3D.bin
      report.yaml        # registered images, mean reprojection error, centre residuals vs GPS,
                         # the Sim3, the wall time of each step (``seconds``: import, extract,
                         # match, map, georeference, write, total), the resolved configuration

Configuration (``default_conf``; presets in ``confs``):
    max_image_size: SIFT on images downscaled to this longest side (px).
    max_num_features: SIFT features per image.
    sift_first_octave: SIFT's first octave: -1 (COLMAP's default) doubles the image first and also
        finds the features finer than octave 0's base blur; 0 starts at the image's own size:
        on the default twin sites extraction 2.4-2.7 and the whole SfM 1.7-2.0 times faster,
        the cameras' errors within 1.5 mm of -1's and the dense clouds' heights as good (the
        default profile's choice since session 27; docs/mapping.md, "Session 26" and
        "Session 27"). The library keeps COLMAP's -1.
    matching: ``auto`` (exhaustive up to ``exhaustive_max`` images, else spatial), ``exhaustive``,
        ``spatial`` (``spatial_neighbours`` GPS-nearest images per image) or ``sequential``
        (``sequential_overlap``).
    camera_model: COLMAP model used when the image set has no calibrated camera.
    refine_intrinsics: let bundle adjustment refine focal length and distortion.
    min_registered_fraction: fewer registered images than this fraction of the input is an error.
    min_num_matches, init_min_num_inliers, abs_pose_min_num_inliers: COLMAP mapper thresholds
        (lower them for small or weakly textured images).
    num_threads, seed: mapping threads, and the random seed, fixed for reproducibility. With
        more than one thread pycolmap's mapping is not bit-identical between runs (its bundle
        adjustment sums in thread order), so the default is 1: a run's map, and every
        localisation figure after it, is then the same each time.
    matching_threads: descriptor matching and two-view geometric verification threads (-1 =
        every core). The verification's RANSAC is seeded with ``seed`` for every image pair
        (``TwoViewGeometryOptions.ransac.random_seed``). With that seed, one thread and two gave
        the same database on a tiny twin site, but not on the default pier site, where two
        threads gave other raw matches (session 17, ``tools/threads_identical.py``; cause not
        found). So the default is 1, like mapping.
    extraction_threads: SIFT extraction threads (-1 = every core). The images are imported into
        the database in the given order first, so each keeps the id one thread would give it, and
        the database after extraction is bit-identical to one thread's (measured on the default
        twin's 63 pier images: every table equal with 1 and 2 threads, 42 s against 22 s). Without
        that import the ids followed the order in which threads finished.
    georeference: overrides of ``georeference.default_conf``.
    pose_source: ``sfm`` (incremental mapping, then the Sim3 to GPS) or ``priors`` (triangulate
        with the flight's RTK positions and gimbal attitude as fixed poses: for weakly textured
        images where SfM registers too few; centre residuals are then zero by construction).
    assume_nadir: without attitude, take (0, 0, -1) as every photo's viewing direction prior.
    prior_position_std_m: per ``position_source`` (``rtk``, ``gps``), the standard deviation (m,
        east/north/up) with which the mapper's bundle adjustments hold each camera centre to its
        position (COLMAP's pose priors, ``use_prior_position``, with a robust loss), or null to
        map without them. Without priors the model is only as good as the images make it: on the
        default pier site, where the flight starts over open water, SfM placed the first camera
        3.9 m from its true position and turned some cameras by up to 1.7 degrees, which no
        similarity transform undoes; with RTK priors at 2-3 cm every camera is within 3.1 cm of
        the truth and 0.06 degrees (docs/mapping.md, "Session 18"). Consumer GPS (``gps``, metres
        off and altitude drifting) is off by default: it is not measured here. With priors
        the report's centre residuals show the agreement with the priors, not the accuracy; the
        twin's ``evaluation.yaml`` scores the cameras against the true poses.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..config import merge_conf
from ..geometry.camera import Camera
from ..geometry.geodesy import LocalFrame
from .colmap_io import views_from_reconstruction
from .georeference import GeoreferenceError, fit_sim3
from .georeference import default_conf as georeference_conf

logger = logging.getLogger(__name__)

default_conf = {
    "max_image_size": 1600,
    "max_num_features": 8192,
    "sift_first_octave": -1,
    "matching": "auto",
    "exhaustive_max": 40,
    "spatial_neighbours": 12,
    "sequential_overlap": 8,
    "camera_model": "SIMPLE_RADIAL",
    "refine_intrinsics": False,  # nadir flights over near-planar ground make focal refinement ill-posed (measured: BA collapses on the twin); calibrated cameras keep it off
    "min_registered_fraction": 0.5,
    "min_num_matches": 15,
    "init_min_num_inliers": 100,
    "abs_pose_min_num_inliers": 30,
    "num_threads": 1,  # mapping: 2 threads are not reproducible (see above)
    "matching_threads": 1,  # two threads changed the matches on a default site (see above)
    "extraction_threads": -1,  # bit-identical to one thread (see above)
    "seed": 0,
    "assume_nadir": True,
    "pose_source": "sfm",
    # RTK as the twin's (1-1.5 cm) and DJI's fixed solutions give; null = no priors for that source
    "prior_position_std_m": {"rtk": [0.02, 0.02, 0.03], "gps": None},
    "georeference": dict(georeference_conf),
}

confs = {
    "default": {},
    "fast": {"max_image_size": 1000, "max_num_features": 4000},
    # small, weakly textured images (the twin's tiny scale)
    "low_texture": {
        "matching": "exhaustive",
        "max_num_features": 8192,
        "min_num_matches": 10,
        "init_min_num_inliers": 40,
        "abs_pose_min_num_inliers": 15,
    },
    # geotagged consumer photos: GPS horizontal error of metres, altitude drifting by tens of metres
    "consumer_gps": {
        "refine_intrinsics": True,  # EXIF focal lengths are nominal
        "max_image_size": 1000,
        "max_num_features": 4000,
        "georeference": {"inlier_threshold_m": 6.0, "inlier_threshold_vertical_m": 30.0},
    },
}


class ReconstructionError(RuntimeError):
    """SfM failed in a way the user can act on; the message says what to try."""


@dataclass
class ImageSet:
    """Images to reconstruct, with their positions and priors in the site frame.

    Attributes:
        image_dir: folder the names are relative to.
        names: (N,) image names (relative paths).
        positions: (N, 3) ENU positions (NaN where unknown).
        axes: (N, 3) prior optical axes in ENU (NaN rows where unknown), or None.
        R_world_from_cam: (N, 3, 3) prior attitudes (for ``pose_source: priors``), or None.
        frame: the site frame.
        camera: calibrated intrinsics shared by all images, or None (COLMAP estimates them).
        frame_ids: (N,) ids to report residuals by (defaults to names).
        position_sources: (N,) where each position came from (``rtk``, ``gps``, ``none``, as in a
            flight's ``position_source``); None means ``gps``.
    """

    image_dir: Path
    names: list[str]
    positions: np.ndarray
    axes: np.ndarray | None
    frame: LocalFrame
    camera: Camera | None = None
    frame_ids: list[str] | None = None
    R_world_from_cam: np.ndarray | None = None
    position_sources: list[str] | None = None


def extract_features(
    db: Path, images: ImageSet, conf: dict, lap: Callable[[str], None] | None = None
) -> None:
    """Import ``images`` into a new COLMAP database ``db`` and extract their SIFT features.

    Args:
        db: the database file to create.
        images: the images, their folder and camera.
        conf: a resolved ``default_conf`` (``max_image_size``, ``max_num_features``,
            ``sift_first_octave``, ``extraction_threads``, ``camera_model``).
        lap: called with ``"import"`` and ``"extract"`` as each step ends (step timing).
    """
    import pycolmap

    lap = lap or (lambda step: None)
    reader = pycolmap.ImageReaderOptions()
    if images.camera is not None:
        model, params = images.camera.to_colmap()
        reader.camera_model = model
        reader.camera_params = ",".join(f"{p:.10g}" for p in params)
    else:
        reader.camera_model = conf["camera_model"]
    # Import first, in the given order: image ids then do not depend on which extraction
    # thread finishes first.
    pycolmap.Database.open(str(db)).close()
    pycolmap.import_images(
        db, images.image_dir, camera_mode=pycolmap.CameraMode.SINGLE,
        image_names=images.names, options=reader,
    )  # fmt: skip
    lap("import")
    ext = pycolmap.FeatureExtractionOptions()
    ext.num_threads = int(conf["extraction_threads"])
    ext.max_image_size = int(conf["max_image_size"])
    ext.sift.max_num_features = int(conf["max_num_features"])
    ext.sift.first_octave = int(conf["sift_first_octave"])
    pycolmap.extract_features(
        db, images.image_dir, image_names=images.names, camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader, extraction_options=ext, device=pycolmap.Device.cpu,
    )  # fmt: skip
    lap("extract")


def image_set_from_flight(flight_dir: str | Path, camera: str = "rgb") -> ImageSet:
    """An ``ImageSet`` from a lightsout flight folder (positions from ``frames.csv``, axes from attitude)."""
    from ..flight import read_flight

    fl = read_flight(flight_dir)
    if camera not in fl.cameras:
        raise ReconstructionError(f"{flight_dir}: no camera {camera!r} (has {sorted(fl.cameras)})")
    col = f"image_{camera}"
    rows = fl.frames[fl.frames[col] != ""] if col in fl.frames else fl.frames.iloc[0:0]
    if len(rows) == 0:
        raise ReconstructionError(f"{flight_dir}: no images for camera {camera!r} in frames.csv")
    R, C = fl.camera_pose(camera, rows)
    # the camera centres (mounting offset applied); rows with position_source "none" have none
    pos = C.copy()
    pos[(rows.position_source == "none").to_numpy() | ~np.isfinite(C).all(1)] = np.nan
    return ImageSet(
        fl.root, rows[col].tolist(), pos, R[:, :, 2], fl.frame,
        fl.cameras[camera], rows.frame_id.tolist(), R, rows.position_source.tolist(),
    )  # fmt: skip


def _dms(v) -> float:
    d, m, s = (float(x) for x in v)
    return d + m / 60.0 + s / 3600.0


def read_exif_gps(path: Path) -> tuple[float, float, float] | None:
    """(lat, lon, alt) in degrees / metres from a photo's EXIF GPS, or None when it has none."""
    from PIL import Image

    with Image.open(path) as im:
        gps = im.getexif().get_ifd(0x8825)
    if not gps or 2 not in gps or 4 not in gps:
        return None
    lat = _dms(gps[2]) * (-1 if gps.get(1, "N") == "S" else 1)
    lon = _dms(gps[4]) * (-1 if gps.get(3, "E") == "W" else 1)
    alt = float(gps.get(6, np.nan))
    if gps.get(5, b"\x00") in (b"\x01", 1):
        alt = -alt
    return lat, lon, alt


def image_set_from_photos(folder: str | Path, frame: LocalFrame | None = None) -> ImageSet:
    """An ``ImageSet`` of geotagged photos (EXIF GPS; altitude as the camera wrote it).

    The site frame defaults to the first photo's position. Photos without GPS keep NaN positions
    and are counted in the log.
    """
    folder = Path(folder)
    names = sorted(
        p.name
        for p in folder.iterdir()
        if p.suffix.lower() in (".jpg", ".jpeg", ".png", ".tif", ".tiff")
    )
    if not names:
        raise ReconstructionError(f"{folder}: no images (.jpg/.png/.tif)")
    gps = [read_exif_gps(folder / n) for n in names]
    missing = sum(g is None for g in gps)
    if missing:
        logger.warning("%s: %d of %d photos have no EXIF GPS", folder, missing, len(names))
    have = [g for g in gps if g is not None]
    if frame is None:
        if not have:
            raise GeoreferenceError(f"{folder}: no photo has EXIF GPS; cannot georeference")
        frame = LocalFrame(*have[0])
    pos = np.full((len(names), 3), np.nan)
    for i, g in enumerate(gps):
        if g is not None:
            pos[i] = frame.geodetic_to_enu(g[0], g[1], g[2])[0]
    return ImageSet(folder, names, pos, None, frame, None, [Path(n).stem for n in names])


def _write_pairs(path: Path, names: list[str], positions: np.ndarray, k: int) -> int:
    n = len(names)
    pairs = set()
    P = np.nan_to_num(positions, nan=1e12)
    for i in range(n):
        d = np.linalg.norm(P - P[i], axis=1)
        for j in np.argsort(d, kind="stable")[1 : k + 1]:
            pairs.add((min(i, int(j)), max(i, int(j))))
        for j in (i - 1, i + 1):  # the neighbours in time as well
            if 0 <= j < n:
                pairs.add((min(i, j), max(i, j)))
    path.write_text("".join(f"{names[a]} {names[b]}\n" for a, b in sorted(pairs)))
    return len(pairs)


def main(conf: dict | None, images: ImageSet, out_dir: str | Path, overwrite: bool = False) -> Path:
    """Run SfM + georeferencing; write ``OUT/sparse`` (ENU) and ``OUT/report.yaml``.

    Args:
        conf: overrides of ``default_conf``.
        images: the images with their positions (``image_set_from_flight``/``image_set_from_photos``).
        out_dir: output folder.
        overwrite: replace an existing output.

    Returns:
        ``out_dir``.

    Raises:
        ReconstructionError: too few images registered, or no model at all.
        GeoreferenceError: positions missing or collinear without direction priors.
    """
    import pycolmap

    conf = merge_conf(default_conf, conf, "reconstruction")
    out = Path(out_dir)
    if (out / "report.yaml").exists() and not overwrite:
        raise FileExistsError(
            f"{out} already holds a reconstruction; pass overwrite=True to replace it"
        )
    if len(images.names) < 3:
        raise ReconstructionError(
            f"{len(images.names)} images given; SfM needs at least 3 overlapping photos"
        )
    _prior_stds(conf["prior_position_std_m"])  # a bad value fails before any work
    logger.info(
        "reconstruction of %d images from %s, conf %s", len(images.names), images.image_dir, conf
    )
    work = out.with_name(out.name + ".partial")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    seconds: dict[str, float] = {}  # wall time of each step, for report.yaml
    tick = time.perf_counter()

    def lap(step: str) -> None:
        nonlocal tick
        now = time.perf_counter()
        seconds[step] = round(now - tick, 2)
        tick = now

    try:
        db = work / "database.db"
        pycolmap.set_random_seed(int(conf["seed"]))
        extract_features(db, images, conf, lap)
        mopt = pycolmap.FeatureMatchingOptions()
        mopt.num_threads = int(conf["matching_threads"])
        vopt = pycolmap.TwoViewGeometryOptions()
        vopt.ransac.random_seed = int(conf["seed"])  # the same draws for a pair on any thread
        method = conf["matching"]
        has_gps = np.isfinite(images.positions).all(1).sum() >= 3
        if method == "auto":
            method = (
                "exhaustive"
                if len(images.names) <= conf["exhaustive_max"]
                else ("spatial" if has_gps else "sequential")
            )
        if method == "exhaustive":
            pycolmap.match_exhaustive(
                db, matching_options=mopt, verification_options=vopt, device=pycolmap.Device.cpu
            )
        elif method == "spatial":
            pairs = work / "pairs.txt"
            npairs = _write_pairs(
                pairs, images.names, images.positions, int(conf["spatial_neighbours"])
            )
            logger.info("spatial matching: %d GPS-nearest pairs", npairs)
            popt = pycolmap.ImportedPairingOptions()
            popt.match_list_path = str(pairs)
            pycolmap.match_image_pairs(
                db, matching_options=mopt, pairing_options=popt, verification_options=vopt,
                device=pycolmap.Device.cpu,
            )  # fmt: skip
        elif method == "sequential":
            popt = pycolmap.SequentialPairingOptions()
            popt.overlap = int(conf["sequential_overlap"])
            pycolmap.match_sequential(
                db, matching_options=mopt, pairing_options=popt, verification_options=vopt,
                device=pycolmap.Device.cpu,
            )  # fmt: skip
        else:
            raise ReconstructionError(
                f"reconstruction.matching {method!r}: use auto, exhaustive, spatial or sequential"
            )
        lap("match")
        popt = mapping_options(conf)
        priors = {"num_images": 0, "std_m": {}}
        if conf["pose_source"] == "sfm":
            priors = write_position_priors(db, images, conf["prior_position_std_m"], popt)
        (work / "sfm").mkdir()
        if conf["pose_source"] == "priors":
            rec = _triangulate_known_poses(db, images, work / "sfm", popt, conf)
        else:
            rec = incremental_mapping(db, images, work / "sfm", popt, conf)
        lap("map")
        if conf["pose_source"] == "priors":
            report = georeference_reconstruction(rec, images, conf, identity=True)
        else:
            report = georeference_reconstruction(rec, images, conf)
        lap("georeference")
        report["pose_source"] = conf["pose_source"]
        report["position_priors"] = priors
        sparse = work / "sparse"
        sparse.mkdir()
        rec.write(str(sparse))
        shutil.rmtree(work / "sfm")
        report["num_input_images"] = len(images.names)
        report["matching"] = method
        lap("write")
        report["seconds"] = {**seconds, "total": round(sum(seconds.values()), 2)}
        report["conf"] = conf
        (work / "report.yaml").write_text(yaml.safe_dump(report, sort_keys=False))
        if out.exists():
            shutil.rmtree(out)
        work.replace(out)
    except BaseException:
        # no half-written output: the partial folder goes, the error propagates
        shutil.rmtree(work, ignore_errors=True)
        raise
    logger.info(
        "reconstruction: %d/%d images registered, %d points, reprojection %.3f px, "
        "GPS residual RMSE %.3f m",
        report["num_registered_images"], len(images.names), report["num_points3D"], report["mean_reprojection_error_px"],
        report["centre_residual_rmse_m"],
    )  # fmt: skip
    return out


def mapping_options(conf: dict):
    """pycolmap's incremental mapping options for a resolved ``conf`` (priors still off)."""
    import pycolmap

    popt = pycolmap.IncrementalPipelineOptions()
    popt.num_threads = int(conf["num_threads"])
    popt.random_seed = int(conf["seed"])
    popt.multiple_models = False
    popt.min_num_matches = int(conf["min_num_matches"])
    popt.mapper.init_min_num_inliers = int(conf["init_min_num_inliers"])
    popt.mapper.abs_pose_min_num_inliers = int(conf["abs_pose_min_num_inliers"])
    popt.ba_refine_focal_length = bool(conf["refine_intrinsics"])
    popt.ba_refine_extra_params = bool(conf["refine_intrinsics"])
    # with priors on: an RTK float or a multipath jump stays an outlier
    popt.use_robust_loss_on_prior_position = True
    return popt


def _prior_stds(std_by_source: dict) -> dict[str, np.ndarray | None]:
    """``prior_position_std_m`` checked: per source three positive stds (a scalar is all three) or None."""
    out: dict[str, np.ndarray | None] = {}
    for source, std in std_by_source.items():
        if std is None:
            out[source] = None
            continue
        try:
            arr = np.broadcast_to(np.asarray(std, dtype=float), (3,)).copy()
        except (TypeError, ValueError):
            arr = np.full(3, np.nan)
        if not (np.isfinite(arr).all() and (arr > 0).all()):
            raise ReconstructionError(
                f"reconstruction.prior_position_std_m.{source} = {std!r}: give one or three "
                "positive standard deviations in metres (east, north, up), or null for no priors"
            )
        out[source] = arr
    return out


def write_position_priors(db: Path, images: ImageSet, std_by_source: dict, popt) -> dict:
    """Write each located image's position as a COLMAP pose prior with its source's std, and
    turn the priors on in the mapping options ``popt`` where there are at least 3.

    Returns:
        ``num_images`` with a prior and the ``std_m`` used per source. With fewer than 3 priors
        the mapper maps as without them.
    """
    import pycolmap

    sources = images.position_sources or ["gps"] * len(images.names)
    std_by_source = _prior_stds(std_by_source)
    by_name = {n: i for i, n in enumerate(images.names)}
    used: dict[str, list[float]] = {}
    n = 0
    database = pycolmap.Database.open(str(db))
    try:
        # pycolmap's import may have written the photos' EXIF GPS as WGS84 priors; these are
        # replaced, since the mapper wants every prior in one coordinate system
        database.clear_pose_priors()
        for im in database.read_all_images():
            i = by_name[im.name]
            std = std_by_source.get(sources[i])
            if std is None or not np.isfinite(images.positions[i]).all():
                continue
            prior = pycolmap.PosePrior()
            camera = pycolmap.sensor_t(pycolmap.SensorType.CAMERA, im.camera_id)
            prior.corr_data_id = pycolmap.data_t(camera, im.image_id)
            prior.position = images.positions[i]
            prior.position_covariance = np.diag(std**2)
            prior.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
            database.write_pose_prior(prior)
            used[sources[i]] = std.tolist()
            n += 1
    finally:
        database.close()
    popt.use_prior_position = n >= 3
    logger.info("position priors for %d of %d images (std %s)", n, len(images.names), used)
    return {"num_images": n, "std_m": used}


def incremental_mapping(db: Path, images: ImageSet, out: Path, popt, conf: dict):
    """pycolmap's incremental mapping over the matched database ``db``; its largest model.

    ``popt`` comes from :func:`mapping_options` (with :func:`write_position_priors` applied where
    the flight has positions). Raises ``ReconstructionError`` when no model, or too few images
    (``conf["min_registered_fraction"]``), registered.
    """
    import pycolmap

    models = pycolmap.incremental_mapping(db, images.image_dir, out, popt)
    if not models:
        raise ReconstructionError(
            f"SfM registered no model from {len(images.names)} images: too little overlap or "
            "texture; check the images overlap (>= 60 %), raise max_num_features, or use "
            "pose_source: priors with RTK positions and attitude"
        )
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    nreg = rec.num_reg_images()
    if nreg < conf["min_registered_fraction"] * len(images.names) or nreg < 3:
        raise ReconstructionError(
            f"only {nreg} of {len(images.names)} images registered (need "
            f"{conf['min_registered_fraction']:.0%}); the overlap is too low or the images too "
            "weakly textured/blurred/dark; try the low_texture preset, or pose_source: priors "
            "where the flight has RTK positions and attitude"
        )
    return rec


def _triangulate_known_poses(db: Path, images: ImageSet, out: Path, popt, conf: dict):
    """Points triangulated from the flight's own poses (RTK position + gimbal attitude)."""
    import pycolmap

    if images.R_world_from_cam is None or not np.isfinite(images.positions).all():
        raise ReconstructionError(
            "pose_source: priors needs every image's position and attitude (a lightsout flight "
            "with RTK/GPS and gimbal angles); these images lack them: use pose_source: sfm"
        )
    by_name = {n: i for i, n in enumerate(images.names)}
    database = pycolmap.Database.open(str(db))
    try:
        rec = pycolmap.Reconstruction()
        for cam in database.read_all_cameras():
            rec.add_camera_with_trivial_rig(cam)
        for im in database.read_all_images():
            i = by_name[im.name]
            R_cw = images.R_world_from_cam[i].T
            T = np.concatenate([R_cw, (-R_cw @ images.positions[i])[:, None]], 1)
            new = pycolmap.Image()
            new.image_id, new.camera_id, new.name = im.image_id, im.camera_id, im.name
            rec.add_image_with_trivial_frame(new, pycolmap.Rigid3d(T))
    finally:
        database.close()
    rec = pycolmap.triangulate_points(rec, db, images.image_dir, out, options=popt)
    if rec.num_points3D() < 10:
        raise ReconstructionError(
            f"only {rec.num_points3D()} points triangulated from the known poses: check the poses "
            "(frames.csv) and the camera calibration"
        )
    return rec


def georeference_reconstruction(rec, images: ImageSet, conf: dict, identity: bool = False) -> dict:
    """Fit the Sim3 from ``rec``'s camera centres to ``images.positions`` and apply it in place.

    Returns:
        The report dict (registered images, reprojection error, per-image centre residuals).
    """
    import pycolmap

    views = {v.name: v for v in views_from_reconstruction(rec)}
    idx = [i for i, n in enumerate(images.names) if n in views]
    src = np.array([views[images.names[i]].centre for i in idx])
    tgt = images.positions[idx]
    src_axes = np.array([views[images.names[i]].R_world_from_cam[:, 2] for i in idx])
    if images.axes is not None:
        tgt_axes = images.axes[idx]
    elif conf["assume_nadir"]:
        tgt_axes = np.tile([0.0, 0.0, -1.0], (len(idx), 1))
    else:
        tgt_axes = None
    if identity:  # the poses came from the flight: already in the site frame
        from .georeference import Sim3

        sim = Sim3(1.0, np.eye(3), np.zeros(3), {"method": "known_poses"})
    else:
        sim = fit_sim3(src, tgt, src_axes, tgt_axes, conf["georeference"])
        rec.transform(pycolmap.Sim3d(sim.scale, pycolmap.Rotation3d(sim.R), sim.t))
    after = {v.name: v for v in views_from_reconstruction(rec)}
    res = np.array([after[images.names[i]].centre for i in idx]) - tgt
    fids = images.frame_ids or images.names
    horiz = np.linalg.norm(res[:, :2], axis=1)
    full = np.linalg.norm(res, axis=1)
    ok = np.isfinite(full)
    stats = {k: v for k, v in sim.stats.items() if k != "inlier_mask"}
    return {
        "num_registered_images": int(rec.num_reg_images()),
        "num_points3D": int(rec.num_points3D()),
        "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
        "centre_residual_rmse_m": float(np.sqrt(np.mean(full[ok] ** 2))),
        "centre_residual_median_m": float(np.median(full[ok])),
        "centre_residual_horizontal_rmse_m": float(np.sqrt(np.mean(horiz[ok] ** 2))),
        "centre_residual_vertical_rmse_m": float(np.sqrt(np.mean(res[ok, 2] ** 2))),
        "unregistered": sorted(set(images.names) - set(views)),
        "georeference": {"sim3": sim.to_dict(), **stats},
        "origin": images.frame.to_dict(),
        "residuals_m": {
            fids[i]: [round(float(x), 4) for x in r] for i, r in zip(idx, res, strict=True)
        },
    }
