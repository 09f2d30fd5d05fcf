"""Run a thermal student on real thermal frames and measure what can be measured without dense labels.

Real night thermal data sets with pixel labels do not exist in this project; what the fixtures hold
are real frames with object boxes (HIT-UAV: Pascal-VOC ``<image stem>.xml`` beside each image) and
DJI R-JPEGs without any annotation. ``main`` segments every image of a folder with a student
checkpoint (``models.load_checkpoint``, ``torch.load(weights_only=True)``) and writes:

- ``labels/<stem>.png``: uint8 class ids (``lightsout.taxonomy``) at the image's own size;
- ``boxes.csv``: one row per annotated box: its name, bounds, pixel area, its **coverage** (the
  fraction of the box's pixels, VOC inclusive bounds clipped to the image, predicted ``vehicle``),
  the fraction predicted ``animal``, and its majority class;
- ``per_image.csv``: per image: status, input statistics, box counts, mean vehicle coverage, mean
  confidence, and the predicted pixel fraction of every class;
- ``metrics.json``: the totals: vehicle boxes covered at each of ``coverage_thresholds``, their mean
  and median coverage, the *lift* (the vehicle rate inside vehicle boxes over the vehicle rate
  outside every box: 1 means the model does not tell cars from background; null when no vehicle is
  predicted outside the boxes), the class mix inside
  the boxes of each name, person boxes against ``animal`` (the taxonomy's class for people and
  animals; the twin has no people, so a twin-trained student has never seen it), the overall
  predicted class distribution next to a reference (e.g. the twin's night truth) with their total
  variation distance, and every frame that failed with its reason;
- ``sheet.png``: a contact sheet, image as fed to the model | prediction in the taxonomy colours with
  the boxes (vehicles magenta, persons cyan, others white), and a colour legend, for a person to
  judge.

The input a frame is given (``input``):

- ``display``: the luma of the displayed 8-bit image (what ``lightsout ingest`` writes for thermal
  frames). For palette R-JPEGs (ironbow, rainbow) this luma is not monotonic in temperature.
- ``display_agc``: that luma re-stretched with the twin's automatic gain control (the
  ``agc_percentiles`` stretch of ``lightsout.twin.render``), so its contrast matches the twin's.
- ``raw_agc``: the R-JPEG's raw 16-bit counts (monotonic in radiance, palette-free) through the
  twin's stretch. A frame without a DJI raw block fails with that reason (HIT-UAV JPEGs have none).

The student normalises its 8-bit input by ``x / 255``, then ``(x - 0.5) / 0.25``
(``models.normalize``), so a frame's contrast reaches the network unchanged; the twin's frames are
stretched to the 1st-99th percentile, real cameras' displayed frames usually are not.

Config keys: ``input`` (above), ``scale`` (resample factor applied before inference, e.g. to bring
the real ground sampling distance to the twin's; the prediction is resized back with nearest
neighbour so boxes are measured at the image's own size; 1 = native), ``vehicle_names`` and
``person_names`` (box names), ``coverage_thresholds``, ``min_box_area_px`` (boxes made from true
labels, ``boxes_from``), ``agc_percentiles`` (null = the twin
renderer's), ``device``, ``num_threads`` (0 = leave torch's default), ``sheet_max_images``,
``sheet_tile_px``.

CLI: ``lightsout realcheck IMAGES --checkpoint best.pt --out OUT [--reference LABEL_DIR]
[--set input=raw_agc] [--set scale=0.5] [--boxes-from-labels TRUTH_DIR]``.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from ..config import merge_conf
from ..ingest.real_thermal import (
    Box,
    box_class_fraction,
    class_distribution,
    read_voc_boxes,
    reference_distribution,
    total_variation,
)
from ..taxonomy import ANIMAL, CLASS_NAMES, CLASSES, NUM_CLASSES, VEHICLE, colorize

logger = logging.getLogger(__name__)

INPUT_MODES = ("display", "display_agc", "raw_agc")

default_conf: dict = {
    "input": "display",
    "scale": 1.0,
    "vehicle_names": ["Car", "OtherVehicle", "Truck", "Bus", "Van"],
    "person_names": ["Person"],
    "coverage_thresholds": [0.25, 0.5],
    "min_box_area_px": 20,
    "agc_percentiles": None,
    "device": "cpu",
    "num_threads": 1,
    "sheet_max_images": 24,
    "sheet_tile_px": 256,
}

_IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


class FrameError(ValueError):
    """A frame that cannot be given to the model (its reason is reported per frame)."""


def agc_stretch(values: np.ndarray, percentiles: tuple[float, float]) -> np.ndarray:
    """The twin's automatic gain control: stretch the percentile range to 0-255.

    Args:
        values: (H, W) array of any numeric type (8-bit luma or raw counts).
        percentiles: (low, high) percentiles mapped to 0 and 255.

    Returns:
        (H, W) uint8, ``clip((v - lo) / max(hi - lo, 1e-3), 0, 1) * 255`` rounded, as
        ``lightsout.twin.render.render_thermal`` does.
    """
    v = np.asarray(values, np.float32)
    lo, hi = np.percentile(v, percentiles)
    return (np.clip((v - lo) / max(hi - lo, 1e-3), 0, 1) * 255 + 0.5).astype(np.uint8)


def read_thermal_input(path: str | Path, mode: str, percentiles: tuple[float, float]) -> np.ndarray:
    """One real thermal frame as the (H, W) uint8 image fed to the student (``input`` modes above).

    Raises:
        FrameError: unreadable image, or (``raw_agc``) no or malformed DJI raw block.
        ValueError: an unknown mode.
    """
    import cv2

    from ..ingest.metadata import MetadataError, read_jpeg_segments
    from ..ingest.rjpeg import RawThermalError, read_thermal_raw

    if mode not in INPUT_MODES:
        raise ValueError(f"realcheck.input must be one of {INPUT_MODES}, got {mode!r}")
    path = Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FrameError("unreadable image")
    if mode == "display":
        return img
    if mode == "display_agc":
        return agc_stretch(img, percentiles)
    if path.suffix.lower() not in (".jpg", ".jpeg"):
        raise FrameError("raw_agc needs an R-JPEG; this is not a JPEG")
    try:
        raw = read_thermal_raw(read_jpeg_segments(path), img.shape[1], img.shape[0])
    except (MetadataError, RawThermalError) as e:
        raise FrameError(f"raw block not read: {e}") from e
    if raw is None:
        raise FrameError("no DJI raw (APP3) block")
    return agc_stretch(raw, percentiles)


def box_stats(
    class_map: np.ndarray, boxes: list[Box], vehicle_names: list[str]
) -> tuple[list[dict], dict[str, float]]:
    """Per-box measurements on one class map, and the vehicle rates inside and outside the boxes.

    Args:
        class_map: (H, W) uint8 class ids.
        boxes: annotated boxes (VOC inclusive bounds; clipped to the image).
        vehicle_names: box names counted as vehicles.

    Returns:
        (rows, rates): one dict per box (``name``, bounds, ``area_px`` inside the image,
        ``vehicle_coverage``, ``animal_fraction``, ``majority_class``; coverages NaN for a box
        wholly outside the image), and the pixel counts ``vehicle_in_vehicle_boxes``,
        ``pixels_in_vehicle_boxes``, ``vehicle_outside_boxes``, ``pixels_outside_boxes`` (outside
        means outside every box, of any name).
    """
    H, W = class_map.shape
    in_vehicle = np.zeros((H, W), bool)
    in_any = np.zeros((H, W), bool)
    rows = []
    for b in boxes:
        x0, y0, x1, y1 = max(b.xmin, 0), max(b.ymin, 0), min(b.xmax, W - 1), min(b.ymax, H - 1)
        area = max(x1 - x0 + 1, 0) * max(y1 - y0 + 1, 0)
        majority = ""
        if area:
            in_any[y0 : y1 + 1, x0 : x1 + 1] = True
            if b.name in vehicle_names:
                in_vehicle[y0 : y1 + 1, x0 : x1 + 1] = True
            counts = np.bincount(class_map[y0 : y1 + 1, x0 : x1 + 1].ravel(), minlength=256)
            majority = CLASS_NAMES[int(np.argmax(counts[:NUM_CLASSES]))]
        rows.append(
            {
                "name": b.name,
                "xmin": b.xmin,
                "ymin": b.ymin,
                "xmax": b.xmax,
                "ymax": b.ymax,
                "area_px": int(area),
                "vehicle_coverage": box_class_fraction(class_map, b, VEHICLE),
                "animal_fraction": box_class_fraction(class_map, b, ANIMAL),
                "majority_class": majority,
            }
        )
    veh = class_map == VEHICLE
    rates = {
        "vehicle_in_vehicle_boxes": int(np.count_nonzero(veh & in_vehicle)),
        "pixels_in_vehicle_boxes": int(np.count_nonzero(in_vehicle)),
        "vehicle_outside_boxes": int(np.count_nonzero(veh & ~in_any)),
        "pixels_outside_boxes": int(np.count_nonzero(~in_any)),
    }
    return rows, rates


def boxes_from_labels(labels: np.ndarray, class_id: int, name: str, min_area_px: int) -> list[Box]:
    """Boxes around the connected components (8-connected) of ``class_id`` in a true label map.

    Gives a rendered twin frame the same box annotations a real data set has, so the box measures
    can be taken in-domain too. Components smaller than ``min_area_px`` pixels are dropped.

    Args:
        labels: (H, W) uint8 true class ids.
        class_id: the class to box. name: the box name to give.
        min_area_px: smallest component kept.

    Returns:
        The boxes, VOC inclusive bounds, in component order.
    """
    import cv2

    n, _, stats, _ = cv2.connectedComponentsWithStats(
        (labels == class_id).astype(np.uint8), connectivity=8
    )
    out = []
    for x, y, w, h, area in stats[1:n]:
        if area >= min_area_px:
            out.append(Box(name, int(x), int(y), int(x + w - 1), int(y + h - 1)))
    return out


def coverage_summary(coverages: np.ndarray, thresholds: list[float]) -> dict:
    """Summary of per-box coverages: count, mean, median, and the fraction at or above each threshold.

    NaN coverages (boxes outside the image) are not counted. Values are None when no box counts.
    """
    c = np.asarray(coverages, float)
    c = c[np.isfinite(c)]
    out: dict = {"n_boxes": int(c.size)}
    out["mean"] = float(c.mean()) if c.size else None
    out["median"] = float(np.median(c)) if c.size else None
    for t in thresholds:
        out[f"covered_at_{t:g}"] = float(np.mean(c >= t)) if c.size else None
    return out


def _lift(rates: dict) -> float | None:
    if not rates["pixels_in_vehicle_boxes"] or not rates["pixels_outside_boxes"]:
        return None
    inside = rates["vehicle_in_vehicle_boxes"] / rates["pixels_in_vehicle_boxes"]
    outside = rates["vehicle_outside_boxes"] / rates["pixels_outside_boxes"]
    return float(inside / outside) if outside > 0 else None  # undefined: keep the JSON standard


def main(
    conf: dict | None,
    checkpoint: str | Path,
    images_dir: str | Path,
    out_dir: str | Path,
    reference: dict[str, float] | None = None,
    overwrite: bool = False,
    boxes_from: str | Path | None = None,
) -> Path:
    """Segment the real thermal images of ``images_dir`` and write the measurements (module docstring).

    Args:
        conf: overrides of ``default_conf``.
        checkpoint: a one-channel student ``best.pt`` from ``lightsout train --student``.
        images_dir: a folder of thermal images, with optional ``<stem>.xml`` VOC boxes.
        out_dir: output folder (replaced whole).
        reference: a class distribution to compare the predicted one with (optional).
        overwrite: replace an existing ``out_dir``.
        boxes_from: a folder of true label PNGs (``<stem>.png``); when given, the boxes are the
            connected components of its ``vehicle`` pixels (named ``Car``, ``min_box_area_px``)
            instead of VOC files: the in-domain reference of the same measures on the twin.

    Returns:
        ``out_dir``.

    Raises:
        FileExistsError: ``out_dir`` exists and ``overwrite`` is false.
        FileNotFoundError: no images in ``images_dir``.
        ValueError: a checkpoint that is not one-channel, bad config, or malformed VOC XML.
    """
    from ..threads import torch_threads

    conf = merge_conf(default_conf, conf, "realcheck")
    with torch_threads(conf["num_threads"]):  # for this run, not for the caller
        return _main(conf, checkpoint, images_dir, out_dir, reference, overwrite, boxes_from)


def _main(
    conf: dict,
    checkpoint: str | Path,
    images_dir: str | Path,
    out_dir: str | Path,
    reference: dict[str, float] | None,
    overwrite: bool,
    boxes_from: str | Path | None,
) -> Path:
    import cv2
    import torch

    from ..twin.render import THERMAL_DEFAULTS
    from . import models
    from .align import predict, resolve_device

    if conf["input"] not in INPUT_MODES:
        raise ValueError(f"realcheck.input must be one of {INPUT_MODES}, got {conf['input']!r}")
    if not conf["scale"] > 0:
        raise ValueError(f"realcheck.scale must be > 0, got {conf['scale']}")
    pct = tuple(conf["agc_percentiles"] or THERMAL_DEFAULTS["agc_percentiles"])
    logger.info("realcheck conf: %s", json.dumps(conf))
    images_dir, out_dir = Path(images_dir), Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} exists; pass overwrite=True to rebuild it")
    if not images_dir.is_dir():
        raise FileNotFoundError(f"{images_dir}: not a folder")
    files = sorted(p for p in images_dir.iterdir() if p.is_file())
    images = [p for p in files if p.suffix.lower() in _IMAGE_SUFFIXES]
    not_images = [p.name for p in files if p.suffix.lower() not in _IMAGE_SUFFIXES + (".xml",)]
    if not images:
        raise FileNotFoundError(f"{images_dir}: no images ({', '.join(_IMAGE_SUFFIXES)})")
    device = resolve_device(conf["device"])
    model, tconf = models.load_checkpoint(checkpoint, device)
    if tconf["model"]["in_channels"] != 1:
        raise ValueError(
            f"{checkpoint}: a {tconf['model']['in_channels']}-channel model, not a student"
        )

    tmp = out_dir.with_name(out_dir.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "labels").mkdir(parents=True)
    img_rows, box_rows, failures, tiles = [], [], [], []
    maps: dict[str, np.ndarray] = {}
    totals = dict.fromkeys(
        (
            "vehicle_in_vehicle_boxes",
            "pixels_in_vehicle_boxes",
            "vehicle_outside_boxes",
            "pixels_outside_boxes",
        ),
        0,
    )
    for p in images:
        xml = p.with_suffix(".xml")
        if boxes_from is not None:
            lab_path = Path(boxes_from) / f"{p.stem}.png"
            lab = cv2.imread(str(lab_path), cv2.IMREAD_UNCHANGED)
            if lab is None:
                failures.append({"image": p.name, "reason": f"no true labels {lab_path}"})
                img_rows.append({"image": p.name, "status": "failed: no true labels"})
                logger.warning("realcheck: %s: no true labels %s", p.name, lab_path)
                continue
            boxes = boxes_from_labels(lab, VEHICLE, "Car", conf["min_box_area_px"])
        else:
            boxes = read_voc_boxes(xml) if xml.exists() else []
        try:
            img = read_thermal_input(p, conf["input"], pct)
        except FrameError as e:
            failures.append({"image": p.name, "reason": str(e)})
            img_rows.append({"image": p.name, "status": f"failed: {e}"})
            logger.warning("realcheck: %s: %s", p.name, e)
            continue
        h, w = img.shape
        fed = img
        if conf["scale"] != 1.0:
            size = (max(round(w * conf["scale"]), 16), max(round(h * conf["scale"]), 16))
            interp = cv2.INTER_AREA if conf["scale"] < 1 else cv2.INTER_LINEAR
            fed = cv2.resize(img, size, interpolation=interp)
        with torch.no_grad():
            cls, prob = predict(model, fed, 1, device)
        if cls.shape != (h, w):
            cls = cv2.resize(cls, (w, h), interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(tmp / "labels" / f"{p.stem}.png"), cls)
        maps[p.name] = cls
        rows, rates = box_stats(cls, boxes, conf["vehicle_names"])
        for k in totals:
            totals[k] += rates[k]
        for r in rows:
            box_rows.append({"image": p.name, **r})
        vc = [r["vehicle_coverage"] for r in rows if r["name"] in conf["vehicle_names"]]
        frac = np.bincount(cls.ravel(), minlength=256)[:NUM_CLASSES] / cls.size
        img_rows.append(
            {
                "image": p.name,
                "status": "ok",
                "width": w,
                "height": h,
                "fed_width": fed.shape[1],
                "fed_height": fed.shape[0],
                "input_mean": float(img.mean()),
                "input_std": float(img.std()),
                "n_vehicle_boxes": len(vc),
                "n_person_boxes": sum(r["name"] in conf["person_names"] for r in rows),
                "mean_vehicle_coverage": float(np.nanmean(vc)) if vc else np.nan,
                "mean_confidence": float(prob.mean()),
                **{f"frac_{n}": float(f) for n, f in zip(CLASS_NAMES, frac, strict=True)},
            }
        )
        if len(tiles) < conf["sheet_max_images"]:
            tiles.append(_tile(img, cls, boxes, p.name, conf))

    boxes_df = pd.DataFrame(
        box_rows,
        columns=["image", "name", "xmin", "ymin", "xmax", "ymax", "area_px", "vehicle_coverage",
                 "animal_fraction", "majority_class"],
    )  # fmt: skip
    boxes_df.to_csv(tmp / "boxes.csv", index=False)
    pd.DataFrame(img_rows).to_csv(tmp / "per_image.csv", index=False)
    thr = list(conf["coverage_thresholds"])
    is_veh = boxes_df.name.isin(conf["vehicle_names"])
    is_per = boxes_df.name.isin(conf["person_names"])
    mix = {}
    for name, g in boxes_df.groupby("name"):
        counts = np.zeros(NUM_CLASSES)
        for _, r in g.iterrows():
            cm = maps[r.image]
            H, W = cm.shape
            patch = cm[
                max(r.ymin, 0) : min(r.ymax, H - 1) + 1, max(r.xmin, 0) : min(r.xmax, W - 1) + 1
            ]
            counts += np.bincount(patch.ravel(), minlength=256)[:NUM_CLASSES]
        mix[str(name)] = {
            n: float(c / max(counts.sum(), 1)) for n, c in zip(CLASS_NAMES, counts, strict=True)
        }
    dist = class_distribution(list(maps.values())) if maps else None
    overall_veh = dist["vehicle"] if dist else None
    metrics = {
        "checkpoint": str(checkpoint),
        "images_dir": str(images_dir),
        "boxes": f"vehicle components of {boxes_from}" if boxes_from else "VOC <stem>.xml",
        "input": conf["input"],
        "scale": conf["scale"],
        "n_images": len(images),
        "n_ok": len(maps),
        "n_failed": len(failures),
        "failures": failures,
        "not_images": not_images,
        "coverage_definition": "fraction of the box's pixels (VOC inclusive bounds, clipped to the "
        "image) predicted 'vehicle'",
        "vehicle_boxes": coverage_summary(boxes_df.vehicle_coverage[is_veh].to_numpy(), thr),
        "vehicle_rate_in_vehicle_boxes": (
            totals["vehicle_in_vehicle_boxes"] / totals["pixels_in_vehicle_boxes"]
            if totals["pixels_in_vehicle_boxes"]
            else None
        ),  # fmt: skip
        "vehicle_rate_outside_boxes": (
            totals["vehicle_outside_boxes"] / totals["pixels_outside_boxes"]
            if totals["pixels_outside_boxes"]
            else None
        ),  # fmt: skip
        "vehicle_lift": _lift(totals) if totals["pixels_in_vehicle_boxes"] else None,
        "vehicle_fraction_overall": overall_veh,
        "person_boxes_vs_animal": coverage_summary(
            boxes_df.animal_fraction[is_per].to_numpy(), thr
        ),
        "class_mix_in_boxes": mix,
        "class_distribution": dist,
        "reference_distribution": reference,
        "total_variation_to_reference": (
            total_variation(dist, reference) if (reference and dist) else None
        ),
        "training_input_size": tconf["model"].get("input_size"),
        "training_input_scale": tconf["model"].get("input_scale", 1.0),
        "conf": conf,
    }
    (tmp / "metrics.json").write_text(json.dumps(metrics, indent=1))
    if tiles:
        _write_sheet(tmp / "sheet.png", tiles, conf["sheet_tile_px"])
    if out_dir.exists():
        shutil.rmtree(out_dir)
    tmp.rename(out_dir)
    vb = metrics["vehicle_boxes"]
    logger.info(
        "realcheck: %d/%d frames, %d vehicle boxes, covered@0.5 %s, lift %s -> %s",
        len(maps), len(images), vb["n_boxes"], vb.get("covered_at_0.5"), metrics["vehicle_lift"],
        out_dir,
    )  # fmt: skip
    return out_dir


def _tile(img: np.ndarray, cls: np.ndarray, boxes: list[Box], title: str, conf: dict) -> np.ndarray:
    """image as fed | colourised prediction, boxes on both, title on top (RGB uint8)."""
    import cv2

    side = conf["sheet_tile_px"]
    s = side / img.shape[1]
    pair = []
    for a in (np.repeat(img[..., None], 3, -1), colorize(cls)):
        a = cv2.resize(
            np.ascontiguousarray(a),
            (side, round(img.shape[0] * s)),
            interpolation=cv2.INTER_NEAREST,
        )
        for b in boxes:
            c = (255, 0, 255) if b.name in conf["vehicle_names"] else (
                (0, 255, 255) if b.name in conf["person_names"] else (255, 255, 255))  # fmt: skip
            cv2.rectangle(
                a, (int(b.xmin * s), int(b.ymin * s)), (int(b.xmax * s), int(b.ymax * s)), c, 1
            )
        pair.append(a)
    t = np.concatenate(pair, 1)
    head = np.zeros((16, t.shape[1], 3), np.uint8)
    cv2.putText(
        head, title, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA
    )
    return np.concatenate([head, t], 0)


def _write_sheet(path: Path, tiles: list[np.ndarray], side: int) -> None:
    import cv2

    w = 2 * side
    tiles = [np.pad(t, ((0, 0), (0, w - t.shape[1]), (0, 0))) for t in tiles]
    cols = 2
    rows = []
    for i in range(0, len(tiles), cols):
        row = tiles[i : i + cols]
        hmax = max(t.shape[0] for t in row)
        row = [np.pad(t, ((0, hmax - t.shape[0]), (0, 0), (0, 0))) for t in row]
        row += [np.zeros_like(row[0])] * (cols - len(row))
        rows.append(np.concatenate(row, 1))
    legend = np.zeros((20, rows[0].shape[1], 3), np.uint8)
    x = 4
    for c in CLASSES:
        cv2.rectangle(legend, (x, 4), (x + 12, 16), c.color, -1)
        cv2.putText(legend, c.name, (x + 16, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
        x += 22 + 8 * len(c.name)
    sheet = np.concatenate([legend, *rows], 0)
    if not cv2.imwrite(str(path), sheet[..., ::-1]):
        raise OSError(f"could not write {path}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``lightsout realcheck``."""
    from .cli_common import add_conf_arguments

    parser.add_argument(
        "images", type=Path, help="folder of real thermal images (+ VOC .xml boxes)"
    )
    parser.add_argument("--checkpoint", type=Path, required=True, help="student best.pt")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument(
        "--reference", type=Path, default=None,
        help="folder of true label PNGs whose class mix to compare with (e.g. a twin night flight's "
        "truth/labels/thermal)",
    )  # fmt: skip
    parser.add_argument(
        "--boxes-from-labels", type=Path, default=None,
        help="folder of true label PNGs: box their vehicle components instead of reading VOC XML "
        "(the same measures on a twin flight)",
    )  # fmt: skip
    add_conf_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """``lightsout realcheck``: see the module docstring."""
    from .cli_common import overrides_from_args

    ref = reference_distribution(args.reference) if args.reference else None
    main(overrides_from_args(args), args.checkpoint, args.images, args.out, reference=ref,
         overwrite=args.overwrite, boxes_from=args.boxes_from_labels)  # fmt: skip
    return 0
