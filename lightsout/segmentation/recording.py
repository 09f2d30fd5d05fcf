"""Rerun recordings of the segmentation data stages: the aggregated tiles and the RGB-thermal alignment.

Entity layout (the conventions of ``lightsout.recording``: the class table as the annotation
context, ``SegmentationImage`` for class ids):

- ``aggregate.rrd``: ``tiles/<source>/image`` and ``tiles/<source>/labels`` on the ``tile``
  timeline (a few tiles per source), and ``classes/<source>`` (``BarChart`` of labelled pixels per
  class id, in the order of ``lightsout.taxonomy``, from ``summary.json``).
- ``align.rrd``, per pairs flight ``<label>``: ``align/<label>/rgb/image`` and
  ``align/<label>/thermal/image`` (one shot, static), the correspondences the homography was fitted
  to as ``.../rgb/points`` and ``.../thermal/points``, and ``.../thermal/transferred`` (the RGB
  points through the homography: their distance to ``points`` is the fit's residual); and on the
  ``frame`` timeline the crops the student trains on: ``align/<label>/crop/thermal``,
  ``.../crop/rgb_warped``, ``.../crop/pseudo_label`` and, where the flight has it,
  ``.../crop/truth``. One homography holds for every shot of a flight, so the points are drawn
  on one shot even where they were clicked on several.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import rerun as rr

from .. import taxonomy as tx
from ..recording import open_recording


def _read(path: Path, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise OSError(f"{path}: cannot read the image for the recording")
    return img[..., ::-1] if img.ndim == 3 else img


def record_dataset(path: str | Path, data_dir: str | Path, per_source: int = 4) -> Path:
    """A few tiles of every source of an aggregated set, and each source's class histogram."""
    data = Path(data_dir)
    man = pd.read_csv(data / "manifest.csv", dtype={"tile_id": str})
    sources = json.loads((data / "summary.json").read_text())["sources"]
    rec = open_recording("lightsout_aggregate", path)
    for source, rows in man.groupby("source", sort=True):
        pick = np.linspace(0, len(rows) - 1, min(per_source, len(rows))).round().astype(int)
        for j, row in enumerate(rows.iloc[pick].itertuples()):
            rec.set_time("tile", sequence=j)
            rec.log(f"tiles/{source}/image", rr.Image(_read(data / row.image)))
            rec.log(f"tiles/{source}/labels", rr.SegmentationImage(_read(data / row.label)))
        # aggregate counted the labelled pixels as it tiled (summary.json)
        pixels = sources[source]["class_pixels"]
        rec.log(f"classes/{source}", rr.BarChart([pixels[n] for n in tx.CLASS_NAMES]), static=True)
    rec.flush()
    rec.disconnect()
    return Path(path)


def record_alignment(
    path: str | Path, aligned: dict[str, Path], flights: dict[str, Path], per_flight: int = 3
) -> Path:
    """The alignment of each pairs flight: its correspondences and fit, and a few training crops.

    Args:
        path: the .rrd to write.
        aligned: flight label -> that flight's ``align.main`` output folder.
        flights: flight label -> the pairs flight folder (for the full RGB and thermal shots).
        per_flight: crops logged per flight.
    """
    from ..flight import read_flight
    from .align import read_correspondences, transfer

    rec = open_recording("lightsout_align", path)
    for label, d in aligned.items():
        fit = json.loads((d / "homography.json").read_text())
        H = np.asarray(fit["H_T_from_R"], float)
        base = f"align/{label}"
        fl = read_flight(flights[label])
        fid = fl.frames.frame_id.iloc[0]
        rc, tc = fit["rgb_camera"], fit["thermal_camera"]
        rec.log(f"{base}/rgb/image", rr.Image(_read(fl.image_path(rc, fid))), static=True)
        rec.log(f"{base}/thermal/image", rr.Image(_read(fl.image_path(tc, fid))), static=True)
        uv_r, uv_t = read_correspondences(d / "correspondences.csv")
        rec.log(
            f"{base}/rgb/points", rr.Points2D(uv_r, radii=2.0, colors=(0, 200, 255)), static=True
        )
        rec.log(
            f"{base}/thermal/points",
            rr.Points2D(uv_t, radii=2.0, colors=(0, 200, 255)),
            static=True,
        )
        rec.log(
            f"{base}/thermal/transferred",
            rr.Points2D(transfer(H, uv_r), radii=1.5, colors=(255, 60, 60)),
            static=True,
        )
        man = pd.read_csv(d / "manifest.csv", dtype={"tile_id": str}, keep_default_na=False)
        pick = np.linspace(0, len(man) - 1, min(per_flight, len(man))).round().astype(int)
        for j, row in enumerate(man.iloc[pick].itertuples()):
            rec.set_time("frame", sequence=j)
            rec.log(f"{base}/crop/thermal", rr.Image(_read(d / row.image)))
            rec.log(f"{base}/crop/rgb_warped", rr.Image(_read(d / "rgb" / Path(row.image).name)))
            rec.log(f"{base}/crop/pseudo_label", rr.SegmentationImage(_read(d / row.label)))
            if row.truth:
                rec.log(f"{base}/crop/truth", rr.SegmentationImage(_read(d / row.truth)))
    rec.flush()
    rec.disconnect()
    return Path(path)
