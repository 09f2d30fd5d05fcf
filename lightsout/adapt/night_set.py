"""Night supervision without labels: the semantic map rendered at a night flight's tracked poses.

The student learned daytime thermal, and the night inverts its polarity (water and trees are the
warm surfaces at night, roofs and roads by day; docs/segmentation.md). Night frames have no RGB
for the teacher, but they have something the day pairs lack: a map and a track. Where the first
pass's closed loop is confident, the map rendered at the tracked pose is a class image of the
frame, off by the track's error (a metre is 5-10 thermal pixels at 100-175 m). ``main`` writes
those pairs as a training set in the aligned set's layout (``lightsout.segmentation.align``), so
``lightsout.segmentation.train`` fine-tunes the student on them unchanged::

    OUT/images/<frame_id>.png   the night thermal frame (full size)
    OUT/labels/<frame_id>.png   the map's classes at the tracked pose (IGNORE where it has none)
    OUT/truth/<frame_id>.png    the true labels, only to score the labels (twin flights)
    OUT/manifest.csv            tile_id, source, sample_id, split, image, label, truth, weight, ...
    OUT/summary.json            conf, frames used and why the others were not, label quality

Frames are used where the filter took the frame's fix (decision ``accepted``, ``confirmed``,
``reacquired`` or ``reverted``), kept it (a later ``reverted`` undoes the fix taken just before
it), and its 1-sigma after the update is at most ``max_sigma_m``; ``pose_source:
truth`` uses every frame at its true position instead (a flight flown with GNSS, or an upper
bound). The attitude and height are always the onboard ones.
No truth enters the labels in the default; it is read only to score them.

Configuration (``default_conf``): ``pose_source`` (``track`` or ``truth``), ``max_sigma_m``,
``cell_m`` (the label grid, ``lightsout.adapt.render``), ``min_labelled_fraction`` (a frame whose
rendered labels are mostly ``IGNORE`` is dropped, with its reason), ``val_fraction`` (every
k-th used frame is validation), ``camera``.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from .. import taxonomy as tx
from ..config import ConfigError, merge_conf
from ..flight import read_flight
from ..segmentation import metrics
from ..semantic_map import read_map
from ..tracking.filter import TAKEN, kept_fixes
from .render import MapRenderer, label_raster

logger = logging.getLogger(__name__)

default_conf: dict = {
    "pose_source": "track",
    "max_sigma_m": 1.5,
    "cell_m": 1.0,
    "min_labelled_fraction": 0.5,
    "val_fraction": 0.15,
    "camera": "thermal",
}

TRACK_COLUMNS = ["frame_id", "x_m", "y_m", "sigma_m", "decision"]


class NoUsableFrames(ValueError):
    """No frame of the flight qualifies for night supervision (the message says why)."""


def read_track(path: str | Path) -> pd.DataFrame:
    """A closed-loop track (``closed_loop.csv`` of the track stage), its columns checked."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: no closed-loop track (the track stage writes it with closed_loop.enabled)"
        )
    df = pd.read_csv(path, dtype={"frame_id": str, "decision": str})
    missing = [c for c in TRACK_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"{path}: missing columns {missing}")
    return df


def select_frames(track: pd.DataFrame, max_sigma_m: float) -> tuple[pd.DataFrame, dict]:
    """The rows whose fix the filter took with 1-sigma <= ``max_sigma_m``, and why others are out."""
    taken = track.decision.isin(TAKEN).to_numpy()
    n_undone = track.n_undone.to_numpy() if "n_undone" in track else None  # older tables
    undone = taken & ~kept_fixes(track.decision.to_numpy(), n_undone)
    finite = np.isfinite(track[["x_m", "y_m", "sigma_m"]].to_numpy(float)).all(1)
    tight = finite & (track.sigma_m.to_numpy(float) <= max_sigma_m)
    reasons = {
        "fix_not_taken": int((~taken).sum()),
        "fix_reverted": int((taken & undone).sum()),
        "sigma_above_max": int((taken & ~undone & ~tight).sum()),
    }
    return track[taken & ~undone & tight].reset_index(drop=True), reasons


def main(
    conf: dict | None,
    flight_dir: str | Path,
    labelled_map_dir: str | Path,
    out_dir: str | Path,
    track_csv: str | Path | None = None,
    overwrite: bool = False,
) -> dict:
    """Write the night supervision set of one flight (module docstring); returns its summary.

    Args:
        conf: overrides of ``default_conf``.
        flight_dir: the night flight (images; truth only to score the labels, or as poses for
            ``pose_source: truth``).
        labelled_map_dir: the fused, unpruned map (``fuse``'s ``labelled/``).
        out_dir: output folder, written whole through a temporary sibling.
        track_csv: the first pass's ``closed_loop.csv`` (``pose_source: track``).
        overwrite: replace an existing ``out_dir``.

    Raises:
        ConfigError: an unknown ``pose_source``, or ``track`` without ``track_csv``.
        ValueError: ``pose_source: truth`` on a flight without truth, or a track naming frames
            the flight lacks; ``NoUsableFrames`` (a ValueError) where no frame qualifies.
    """
    c = merge_conf(default_conf, conf, "adapt.night_set")
    out = Path(out_dir)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True to rebuild it")
    flight = read_flight(flight_dir)
    cam_name = c["camera"]
    if cam_name not in flight.cameras:
        raise KeyError(f"{flight.root}: no camera {cam_name!r} (has {sorted(flight.cameras)})")
    if c["pose_source"] == "track":
        if track_csv is None:
            raise ConfigError("adapt.night_set: pose_source 'track' needs the closed-loop track")
        track = read_track(track_csv)
        unknown = sorted(set(track.frame_id) - set(flight.frames.frame_id))
        if unknown:
            raise ValueError(f"{track_csv}: frames {unknown[:3]} are not in {flight.root}")
        used, reasons = select_frames(track, float(c["max_sigma_m"]))
    elif c["pose_source"] == "truth":
        if flight.truth is None:
            raise ValueError(f"{flight.root}: pose_source 'truth' needs a flight with truth")
        used, reasons = flight.truth[["frame_id", "x_m", "y_m"]].copy(), {}
    else:
        raise ConfigError(
            f"adapt.night_set.pose_source must be 'track' or 'truth', got {c['pose_source']!r}"
        )
    smap = read_map(labelled_map_dir)
    renderer = MapRenderer(label_raster(smap, float(c["cell_m"])))
    cam = flight.cameras[cam_name]
    # attitude and height are onboard (frames.csv); only x, y come from the track
    table = flight.frames.set_index("frame_id").loc[used.frame_id].reset_index()
    table["x_m"], table["y_m"] = used.x_m.to_numpy(float), used.y_m.to_numpy(float)
    table["z_m"] = table.height_m.to_numpy(float)
    att = ["gimbal_yaw_deg", "gimbal_pitch_deg", "gimbal_roll_deg", "height_m"]
    finite = np.isfinite(table[att].to_numpy(float)).all(1)
    dropped = [
        {"frame_id": fid, "reason": "non-finite attitude or height"}
        for fid in table.frame_id[~finite]
    ]
    table = table[finite].reset_index(drop=True)
    R, C = flight.camera_pose(cam_name, table)
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    for sub in ("images", "labels", "truth"):
        (tmp / sub).mkdir(parents=True)
    rows = []
    cm = np.zeros((tx.NUM_CLASSES, tx.NUM_CLASSES), np.int64)  # truth x rendered label
    val_every = round(1 / c["val_fraction"]) if c["val_fraction"] > 0 else 0
    for i, fid in enumerate(table.frame_id):
        p = flight.image_path(cam_name, fid)
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) if p is not None else None
        if img is None:
            dropped.append({"frame_id": fid, "reason": f"unreadable image {p}"})
            continue
        lab = renderer.render(cam, R[i], C[i])
        frac = float(np.mean(lab != tx.IGNORE))
        if frac < c["min_labelled_fraction"]:
            dropped.append({"frame_id": fid, "reason": f"map labels {frac:.0%} of the frame"})
            continue
        cv2.imwrite(str(tmp / "images" / f"{fid}.png"), img)
        cv2.imwrite(str(tmp / "labels" / f"{fid}.png"), lab)
        truth = flight.truth_path("labels", cam_name, fid) if flight.truth is not None else None
        has_truth = truth is not None and truth.exists()
        if has_truth:
            t = cv2.imread(str(truth), cv2.IMREAD_UNCHANGED)
            shutil.copyfile(truth, tmp / "truth" / f"{fid}.png")
            keep = (lab != tx.IGNORE) & (t != tx.IGNORE)
            cm += metrics.confusion_matrix(t[keep], lab[keep])
        n = len(rows)
        rows.append({
            "tile_id": fid, "source": f"night:{flight.name}", "sample_id": fid,
            "split": "val" if val_every and n % val_every == val_every - 1 else "train",
            "image": f"images/{fid}.png", "label": f"labels/{fid}.png",
            "truth": f"truth/{fid}.png" if has_truth else "", "weight": 1.0,
            "valid_fraction": frac,
        })  # fmt: skip
    if not rows:
        shutil.rmtree(tmp)
        raise NoUsableFrames(
            f"{flight.root}: no frame usable for night supervision ({reasons}, dropped {dropped[:3]})"
        )
    man = pd.DataFrame(rows)
    if not (man.split == "val").any() and len(man) > 1:
        man.loc[man.index[-1], "split"] = "val"
    man.to_csv(tmp / "manifest.csv", index=False)
    summary = {
        "conf": c,
        "flight": str(flight_dir),
        "map": str(labelled_map_dir),
        "track": str(track_csv) if track_csv is not None else None,
        "frames_in_flight": len(flight.frames),
        "frames_used": len(rows),
        "not_selected": reasons,
        "dropped": dropped,
        # how good the map's labels are against the truth (twin flights only)
        "labels_vs_truth": metrics.scores(cm) if cm.sum() else None,
    }
    (tmp / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    q = summary["labels_vs_truth"]
    logger.info(
        "night set %s: %d of %d frames (%s; %d dropped); label mIoU vs truth %s",
        flight.name,
        len(rows),
        len(flight.frames),
        reasons,
        len(dropped),
        None if q is None else round(q["mean"]["iou"], 3),
    )
    return summary
