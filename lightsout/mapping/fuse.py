"""The fusion step: label a georeferenced cloud from segmented views, prune it to class edges, write the map.

``main(conf, cloud, views, frame, out_dir)`` writes::

    OUT/
      labelled/   map.yaml + map.ply: every input point with its fused class (255 = unlabelled)
      map/        map.yaml + map.ply: the pruned class-edge map that localisation uses
      map.laz     LAS/LAZ export of the pruned map (classification = class + 1, site UTM CRS), optional
      map.rrd     rerun recording: cloud by class before and after pruning, with the cameras, optional
      fusion.yaml fusion and pruning statistics (labelled/unlabelled counts, kept fraction) + conf

Everything is written under ``OUT.partial`` and renamed at the end, so a failed run leaves no
half-written map. Views come from a COLMAP model in the site frame (``views_from_model``) or from a
flight's poses (``views_from_flight``), with label images named ``<image stem>.png``.

Configuration (``default_conf``): ``fusion`` (see ``fusion.default_conf``), ``terrain`` (the
class-height rule between the vote and the pruning, see ``terrain.default_conf``), ``prune`` (see
``prune.default_conf``), ``write_las`` and ``write_recording`` (bools).
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import numpy as np
import yaml

from ..config import merge_conf
from ..geometry.geodesy import LocalFrame
from ..semantic_map import SemanticMap, write_las, write_map
from ..taxonomy import IGNORE
from .fusion import FusionError, LabelledView, fuse_labels
from .fusion import default_conf as fusion_conf
from .prune import default_conf as prune_conf
from .prune import prune_to_class_edges
from .terrain import default_conf as terrain_conf
from .terrain import enforce_elevated_classes, height_above_terrain

logger = logging.getLogger(__name__)

default_conf = {
    "fusion": {**fusion_conf, "keep_votes": False},
    "terrain": dict(terrain_conf),
    "prune": dict(prune_conf),
    "write_las": True,
    "write_recording": False,
}


def _label_path(labels_dir: Path, name: str) -> Path:
    return labels_dir / f"{Path(name).stem}.png"


def views_from_model(
    model_dir: str | Path, labels_dir: str | Path
) -> tuple[list[LabelledView], int]:
    """Views of a (georeferenced) COLMAP model with label images ``labels_dir/<stem>.png``.

    Returns:
        ``(views, num_without_labels)``: images with no label file are counted, not used.

    Raises:
        FusionError: no registered image has a label image.
    """
    from .colmap_io import read_views

    labels_dir = Path(labels_dir)
    views, missing = [], 0
    for v in read_views(model_dir):
        p = _label_path(labels_dir, v.name)
        if not p.exists():
            missing += 1
            continue
        views.append(LabelledView(Path(v.name).stem, v.camera, v.R_world_from_cam, v.centre, p))
    if not views:
        raise FusionError(
            f"no label image in {labels_dir} matches an image of {model_dir} (<stem>.png)"
        )
    if missing:
        logger.warning(
            "%d registered images of %s have no label image in %s", missing, model_dir, labels_dir
        )
    return views, missing


def views_from_flight(
    flight_dir: str | Path,
    camera: str = "rgb",
    labels_dir: str | Path | None = None,
    truth_poses: bool = False,
) -> tuple[list[LabelledView], int]:
    """Views of a flight (poses from ``frames.csv``, or ``truth/poses.csv``), labels by frame id.

    Args:
        flight_dir: a lightsout flight folder.
        camera: camera id.
        labels_dir: folder of ``<frame_id>.png`` label images; default the flight's truth labels.
        truth_poses: use the true poses instead of the onboard ones.

    Returns:
        ``(views, num_without_labels)``.
    """
    from ..flight import read_flight

    fl = read_flight(flight_dir)
    table = fl.truth if truth_poses else fl.frames
    if table is None:
        raise FusionError(f"{flight_dir}: truth_poses requested but there is no truth/poses.csv")
    col = f"image_{camera}"
    if col in fl.frames:
        have = set(fl.frames.frame_id[fl.frames[col] != ""])
        table = table[table.frame_id.isin(have)]
    R, C = fl.camera_pose(camera, table)
    views, missing = [], 0
    for fid, r, c in zip(table.frame_id, R, C, strict=True):
        p = Path(labels_dir) / f"{fid}.png" if labels_dir else fl.truth_path("labels", camera, fid)
        if not p.exists():
            missing += 1
            continue
        views.append(LabelledView(str(fid), fl.cameras[camera], r, c, p))
    if not views:
        raise FusionError(f"{flight_dir}: no label images found for camera {camera!r}")
    return views, missing


def main(
    conf: dict | None,
    xyz: np.ndarray,
    rgb: np.ndarray | None,
    views: list[LabelledView],
    frame: LocalFrame,
    out_dir: str | Path,
    overwrite: bool = False,
    provenance: dict | None = None,
) -> Path:
    """Fuse labels into ``xyz``, prune to class edges and write the map folder (see module doc).

    Args:
        conf: overrides of ``default_conf``.
        xyz: (N, 3) cloud in ``frame``'s ENU.
        rgb: (N, 3) uint8 colours or None.
        views: segmented, posed views in the same frame.
        frame: the site frame (stored in the map as its origin).
        out_dir: output folder.
        overwrite: replace an existing output.
        provenance: free-form dict stored in the maps' metadata.

    Returns:
        ``out_dir``.
    """
    conf = merge_conf(default_conf, conf, "fuse")
    out = Path(out_dir)
    if (out / "fusion.yaml").exists() and not overwrite:
        raise FileExistsError(f"{out} already holds a fused map; pass overwrite=True to replace it")
    logger.info("fuse: %d points, %d views, conf %s", len(xyz), len(views), conf)
    terrain = conf["terrain"]
    # the class-height rule needs each point's runner-up classes, so the votes are kept for it
    fusion = {**conf["fusion"], "keep_votes": conf["fusion"]["keep_votes"] or terrain["enabled"]}
    fused = fuse_labels(xyz, views, fusion)
    if terrain["enabled"]:
        h = height_above_terrain(xyz, terrain)
        fused.cls, fused.stats["terrain"] = enforce_elevated_classes(
            fused.cls, fused.votes, h, terrain
        )
        labelled = int((fused.cls != IGNORE).sum())  # the rule may leave points unlabelled
        fused.stats.update(num_labelled=labelled, num_unlabelled=len(xyz) - labelled)
    pruned = prune_to_class_edges(xyz, fused.cls, rgb, conf["prune"])
    work = out.with_name(out.name + ".partial")
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    try:
        meta = {"provenance": provenance or {}}
        full = SemanticMap(xyz, fused.cls, frame, rgb, 0.0, {**meta, "fusion": fused.stats})
        write_map(full, work / "labelled")
        edge = SemanticMap(
            pruned.xyz, pruned.cls, frame, pruned.rgb, pruned.stats["voxel_size_m"],  # resolved
            {**meta, "fusion": fused.stats, "prune": pruned.stats},
        )  # fmt: skip
        write_map(edge, work / "map")
        if conf["write_las"]:
            write_las(edge, work / "map.laz")
        if conf["write_recording"]:
            from .recording import record_map

            record_map(work / "map.rrd", full, edge, views)
        stats = {"fusion": fused.stats, "prune": pruned.stats, "conf": conf}
        (work / "fusion.yaml").write_text(yaml.safe_dump(stats, sort_keys=False))
        if out.exists():
            shutil.rmtree(out)
        work.replace(out)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)  # no half-written map
        raise
    logger.info(
        "map: %d of %d points kept (%.2f%%), %d unlabelled; written to %s",
        len(edge), len(xyz), 100 * pruned.stats["kept_fraction"], fused.stats["num_unlabelled"], out,
    )  # fmt: skip
    return out
