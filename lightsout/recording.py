"""Shared rerun conventions for every stage's recording (rerun-sdk is pinned: .rrd files are versioned).

Entity layout (stable across stages):

- ``/`` static: the class table as an ``AnnotationContext`` (ids, names and colours of
  ``lightsout.taxonomy``), so every ``class_ids`` / ``SegmentationImage`` is coloured the same way.
- ``world`` static: ``ViewCoordinates.RIGHT_HAND_Z_UP``; world = the site's ENU frame (x east,
  y north, z up, metres).
- ``world/<thing>/<camera>``: a camera as ``Transform3D`` (world-from-camera: translation = camera
  centre, mat3x3 = R_world_from_cam) plus ``Pinhole`` with ``camera_xyz=RDF`` (OpenCV axes: x right,
  y down, z forward), with its ``image``, ``segmentation`` and ``depth`` below it.
- Timelines: ``frame`` (sequence, one per frame of a flight) and ``time_s`` (seconds since flight start).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import rerun as rr

from .geometry.camera import Camera
from .taxonomy import CLASSES, IGNORE


def open_recording(app_id: str, path: str | Path) -> rr.RecordingStream:
    """A recording stream that writes to ``path`` (an .rrd file), with the static context logged."""
    rec = rr.RecordingStream(
        app_id, recording_id=app_id
    )  # fixed id: the same inputs give the same file layout
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    rec.save(str(path))
    log_static_context(rec)
    return rec


def log_static_context(rec: rr.RecordingStream) -> None:
    infos = [rr.AnnotationInfo(id=c.id, label=c.label, color=c.color) for c in CLASSES]
    infos.append(rr.AnnotationInfo(id=IGNORE, label="ignore", color=(0, 0, 0)))
    rec.log("/", rr.AnnotationContext(infos), static=True)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)


def log_camera(
    rec: rr.RecordingStream,
    entity: str,
    camera: Camera,
    R_world_from_cam: np.ndarray,
    centre: np.ndarray,
    static: bool = False,
) -> None:
    """Log a camera's pose (world-from-camera) and pinhole model at ``entity``."""
    rec.log(
        entity,
        rr.Transform3D(
            translation=np.asarray(centre, float), mat3x3=np.asarray(R_world_from_cam, float)
        ),
        static=static,
    )
    # Pinhole: OpenCV axes (x right, y down, z forward) = rerun's RDF
    rec.log(
        entity,
        rr.Pinhole(
            image_from_camera=camera.K,
            width=camera.width,
            height=camera.height,
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=5.0,
        ),
        static=static,
    )


def class_colors(cls: np.ndarray) -> np.ndarray:
    """(N,) class ids -> (N, 3) uint8 colours (for meshes, which take colours rather than class ids)."""
    from .taxonomy import palette

    return palette()[np.asarray(cls, np.int64).clip(0, 255)]


def read_entities(path: str | Path) -> dict[str, set[str]]:
    """Read an .rrd back: entity path -> set of ``Archetype:component`` names logged there.

    Used by the tests (and handy in notebooks) to check a stage's recording has its stable layout.
    """
    from rerun.chunk import RrdReader

    out: dict[str, set[str]] = {}
    for chunk in RrdReader(str(path)).stream():
        names = {n for n in chunk.to_record_batch().schema.names if ":" in n}
        out.setdefault(chunk.entity_path, set()).update(names)
    return out


def record_training(
    path: str | Path, app_id: str, history: list[dict], samples: list[dict]
) -> Path:
    """Recording of a training run: curves per epoch and sample predictions.

    Args:
        path: the .rrd to write.
        app_id: e.g. ``lightsout_teacher``.
        history: one dict per epoch (numeric values become ``curves/<key>`` scalars).
        samples: dicts with ``name``, ``image`` (H, W[, 3]) and any of ``prediction``, ``truth``
            (class-id images), logged under ``samples/<name>/...``.
    """
    rec = open_recording(app_id, path)
    for i, h in enumerate(history):
        rec.set_time("epoch", sequence=i)
        for k, v in h.items():
            if isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v):
                rec.log(f"curves/{k}", rr.Scalars(float(v)))
    for s in samples:
        base = f"samples/{s['name']}"
        rec.log(f"{base}/image", rr.Image(s["image"]), static=True)
        for key in ("prediction", "truth"):
            if s.get(key) is not None:
                rec.log(f"{base}/{key}", rr.SegmentationImage(s[key]), static=True)
    rec.flush()
    rec.disconnect()
    return Path(path)


def log_site_flights(rec: rr.RecordingStream, site_dir: Path, frames_per_flight: int = 4) -> None:
    """A site's flights (``SITE/flights/<name>``): paths, shots, and a few frames per camera.

    Paths and cameras follow the truth where the flight has it (the twin; a denied real night
    flight's GNSS), else its own positions; a night flight's onboard prior is drawn beside its
    truth. Each sample frame logs its image, and its true labels and depth where they exist.
    """
    from .flight import read_depth_png, read_flight

    for name in ("day_mapping", "day_pairs", "night"):
        fdir = Path(site_dir) / "flights" / name
        if not fdir.exists():
            continue
        flight = read_flight(fdir)
        t = flight.truth if flight.truth is not None else flight.frames
        xyz = t[["x_m", "y_m", "z_m"]].to_numpy()
        if flight.kind != "pairs":
            rec.log(
                f"world/flights/{name}/path_truth",
                rr.LineStrips3D([xyz], colors=[(255, 255, 255)]),
                static=True,
            )
        if flight.kind == "night" and flight.truth is not None:
            prior = flight.frames[["x_m", "y_m", "height_m"]].to_numpy()
            rec.log(
                f"world/flights/{name}/path_prior",
                rr.LineStrips3D([prior], colors=[(255, 140, 0)]),
                static=True,
            )
        rec.log(f"world/flights/{name}/shots", rr.Points3D(xyz, radii=0.8), static=True)
        idx = np.linspace(0, len(t) - 1, min(frames_per_flight, len(t))).round().astype(int)
        angles = t[["gimbal_yaw_deg", "gimbal_pitch_deg", "gimbal_roll_deg"]].to_numpy(float)
        posed = bool(np.isfinite(angles).all())  # photos without attitude: images, no cameras
        for cam in flight.cameras:
            R, C = flight.camera_pose(cam, t) if posed else (None, None)
            for j, i in enumerate(idx):
                fid = t.frame_id.iloc[i]
                image_path = flight.image_path(cam, fid)
                if image_path is None:
                    continue
                rec.set_time("frame", sequence=j)
                ent = f"world/flights/{name}/{cam}"
                if posed:
                    log_camera(rec, ent, flight.cameras[cam], R[i], C[i])
                img = cv2.imread(str(image_path), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise OSError(f"{image_path}: cannot read the image")
                if img.ndim == 3:
                    img = img[..., ::-1]
                rec.log(f"{ent}/image", rr.Image(img))
                labels = flight.truth_path("labels", cam, fid)
                if labels.exists():
                    rec.log(
                        f"{ent}/segmentation",
                        rr.SegmentationImage(cv2.imread(str(labels), cv2.IMREAD_UNCHANGED)),
                    )
                depth = flight.truth_path("depth", cam, fid)
                if depth.exists():
                    rec.log(
                        f"{ent}/depth",
                        rr.DepthImage(np.nan_to_num(read_depth_png(depth)), meter=1.0),
                    )
