"""Pipeline glue for the map stages (notebooks 06-07).

- ``reconstruct_flight``: SfM + georeferencing + densification of a daytime mapping flight, scored
  against the twin's true surface and true camera poses when the flight comes from the twin
  (``OUT/evaluation.yaml``: ``dense_*`` against the nearest true sample, ``dense_height_*``
  against the true surface height under each point, ``cameras_*``),
  with a recording of the reconstruction and its cameras (``OUT/reconstruction.rrd``).
- ``fuse_flight``: teacher inference on the mapping images, label fusion into the dense cloud,
  pruning to class edges, the map files; label agreement with the twin's truth
  (``OUT/map/evaluation.yaml`` is written beside ``fusion.yaml``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import yaml

from ..flight import read_flight
from . import densify, fuse, reconstruction
from .evaluate import cameras_vs_truth, cloud_accuracy, height_accuracy, label_agreement
from .import_cloud import read_ply

logger = logging.getLogger(__name__)


def _twin_site(flight_dir: Path) -> Path | None:
    site = Path(flight_dir).parent.parent
    return site if (site / "world" / "site.npz").exists() else None


def reconstruct_flight(
    conf: dict | None, dense_conf: dict | None, flight_dir: str | Path, out_dir: str | Path
) -> dict:
    out = Path(out_dir)
    densify.resolve_method(dense_conf)  # a densifier this machine lacks fails before the SfM
    images = reconstruction.image_set_from_flight(flight_dir)
    reconstruction.main(conf, images, out, overwrite=True)
    dense = densify.main(dense_conf, out, images.image_dir, overwrite=True)
    report = yaml.safe_load((out / "report.yaml").read_text()) or {}
    site = _twin_site(Path(flight_dir))
    result = {
        k: v for k, v in report.items() if isinstance(v, int | float) and not isinstance(v, bool)
    }
    if site is not None:
        from ..twin import sample_surface_points, surface_height_at

        true_xyz, _ = sample_surface_points(site, spacing_m=0.25)
        xyz, _ = read_ply(Path(dense))
        scores = {f"dense_{k}": v for k, v in cloud_accuracy(xyz, true_xyz).items()}
        heights = height_accuracy(xyz, surface_height_at(site, xyz[:, :2]))
        scores.update({f"dense_height_{k}": v for k, v in heights.items()})
        scores.update({f"cameras_{k}": v for k, v in cameras_vs_truth(flight_dir, out).items()})
        result.update(scores)
        (out / "evaluation.yaml").write_text(yaml.safe_dump(scores, sort_keys=False))
    _record_reconstruction(out / "reconstruction.rrd", Path(dense), out / "sparse")
    return result


def _record_reconstruction(
    path: Path, dense: Path, model_dir: Path, max_points: int = 1_000_000
) -> Path:
    """Recording of the georeferenced reconstruction: the dense cloud in colour and every camera."""
    import rerun as rr

    from ..recording import log_camera, open_recording
    from .colmap_io import read_views

    rec = open_recording("lightsout_reconstruction", path)
    xyz, rgb = read_ply(dense)
    if len(xyz) > max_points:
        sel = np.random.default_rng(0).choice(len(xyz), max_points, replace=False)
        xyz, rgb = xyz[sel], (rgb[sel] if rgb is not None else None)
    rec.log("world/reconstruction/dense", rr.Points3D(xyz, colors=rgb), static=True)
    for i, v in enumerate(read_views(model_dir)):
        rec.set_time("frame", sequence=i)
        log_camera(rec, "world/reconstruction/camera", v.camera, v.R_world_from_cam, v.centre)
    rec.flush()
    rec.disconnect()
    return path


def fuse_flight(
    conf: dict | None,
    reconstruction_dir: str | Path,
    flight_dir: str | Path,
    teacher: str | Path,
    out_dir: str | Path,
) -> dict:
    from ..segmentation import infer

    out = Path(out_dir)
    rec = Path(reconstruction_dir)
    seg_dir = out.with_name(out.name + "_segmentation")
    infer.main({"camera": "rgb"}, teacher, flight_dir, seg_dir, overwrite=True)
    views, n_without = fuse.views_from_model(rec / "sparse", seg_dir / "labels")
    xyz, rgb = read_ply(rec / "dense.ply")
    flight = read_flight(flight_dir)
    conf = {"write_recording": True, **(conf or {})}  # the stage always leaves its recording
    fuse.main(
        conf,
        xyz,
        rgb,
        views,
        flight.frame,
        out,
        overwrite=True,
        provenance={"reconstruction": str(rec), "teacher": str(teacher)},
    )
    stats = yaml.safe_load((out / "fusion.yaml").read_text()) or {}
    site = _twin_site(Path(flight_dir))
    if site is not None:
        from ..semantic_map import read_map
        from ..twin import sample_surface_points

        true_xyz, true_cls = sample_surface_points(site, spacing_m=0.25)
        labelled = read_map(out / "labelled")
        agree = label_agreement(labelled.xyz, labelled.cls, true_xyz, true_cls)
        (out / "evaluation.yaml").write_text(
            yaml.safe_dump({f"labels_{k}": v for k, v in agree.items()}, sort_keys=False)
        )
        stats.update({f"labels_{k}": v for k, v in agree.items()})
    stats["views_without_labels"] = n_without
    return stats
