"""Aggregate segmentation sources into one tiled training set with a manifest (stage A data).

``main(conf, sources, out_dir)`` reads every source folder in its published layout (see
``lightsout.segmentation.datasets``), maps labels onto the eight classes, resizes where the source's
preset says so, cuts ``tile_size`` tiles, splits train/val by original image (a hash of source and
sample id, so tiles of one image never straddle the split) and writes::

    OUT/images/<tile_id>.png     # RGB (or one-band) 8-bit tiles
    OUT/labels/<tile_id>.png     # uint8 class ids, 255 = ignore
    OUT/manifest.csv             # one row per tile (MANIFEST_COLUMNS)
    OUT/summary.json             # resolved conf, per-source counts, absent sources, bad files
    OUT/aggregate.rrd            # rerun: a few tiles and the class histogram of each source

Augmentation is applied inversely to source size (as the paper does): each source gets an
``augment_factor = min(max_augment_factor, n_tiles(largest) / n_tiles(source))`` written into
the manifest's ``weight`` column; training samples tiles with these weights, each draw randomly
flipped/rotated, so a small source is seen as more augmented copies per epoch.

Config keys (``default_conf``):
    tile_size: tile side in pixels (512 as in the paper; CPU presets use less).
    val_fraction: share of original images held out for validation.
    seed: salt of the split hash.
    max_ignore_fraction: tiles with more ignore pixels than this are dropped (counted).
    max_augment_factor: cap on the inverse-size factor.
    max_images_per_source: 0 = all; otherwise the first N originals (sorted) of each source.
    expected_sources: sources reported as absent when not given (the paper's four by default).
    sources.<name>.resize_long_side: resize before tiling (null = the source's preset).
    sources.<name>.mapping: overrides of the mapping table, e.g. ``{3: 5}`` (null = none).
    twin_camera: camera id used from twin flights.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
from tqdm import tqdm

from .. import taxonomy as tx
from ..config import merge_conf
from . import datasets as ds

logger = logging.getLogger(__name__)

PAPER_SOURCES = ("flair", "vdd", "uavid", "semantic_drone")
MANIFEST_COLUMNS = [
    "tile_id",
    "source",
    "sample_id",
    "split",
    "image",
    "label",
    "y0",
    "x0",
    "weight",
    "origin",
]

default_conf = {
    "tile_size": 512,
    "val_fraction": 0.1,
    "seed": 0,
    "max_ignore_fraction": 0.9,
    "max_augment_factor": 8.0,
    "max_images_per_source": 0,
    "expected_sources": list(PAPER_SOURCES),
    "sources": {name: {"resize_long_side": None, "mapping": None} for name in ds.SOURCES},
    "twin_camera": "rgb",
}

confs = {
    "paper": {},
    "cpu": {"tile_size": 256},
    "twin": {"tile_size": 256, "expected_sources": ["twin"], "val_fraction": 0.2},
}


def split_of(source: str, sample_id: str, val_fraction: float, seed: int) -> str:
    """'train' or 'val' from a stable hash of (seed, source, sample id)."""
    h = hashlib.sha256(f"{seed}:{source}:{sample_id}".encode()).digest()
    return "val" if int.from_bytes(h[:8], "big") / 2**64 < val_fraction else "train"


def _write_png(path: Path, arr: np.ndarray) -> None:
    if arr.ndim == 3:
        arr = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), arr):
        raise OSError(f"could not write {path}")


def main(
    conf: dict | None,
    sources: dict[str, str | Path | None],
    out_dir: str | Path,
    overwrite: bool = False,
    recording: bool = True,
) -> Path:
    """Aggregate ``sources`` into tiles under ``out_dir``.

    Args:
        conf: overrides of ``default_conf``.
        sources: source name (a key of ``datasets.SOURCES``) -> its download folder, or a list of
            folders (their sample ids are prefixed by the folder name), None = absent.
        out_dir: output folder (written whole, via a temporary sibling).
        recording: write ``OUT/aggregate.rrd`` (sample tiles and class histograms per source).
        overwrite: replace an existing output.

    Returns:
        ``out_dir``.

    Raises:
        KeyError: an unknown source name. FileExistsError: ``out_dir`` exists and not ``overwrite``.
        RuntimeError: no source yielded a tile. datasets.LabelValueError: a value outside a table.
    """
    conf = merge_conf(default_conf, conf, "aggregate")
    out_dir = Path(out_dir)
    logger.info("aggregate conf: %s", json.dumps(conf))
    for name in sources:
        if name not in ds.SOURCES:
            raise KeyError(f"unknown segmentation source {name!r}; known: {sorted(ds.SOURCES)}")
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} exists; pass overwrite=True to rebuild it")
    tmp = out_dir.with_name(out_dir.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "images").mkdir(parents=True)
    (tmp / "labels").mkdir()

    tile = int(conf["tile_size"])
    rows: list[dict] = []
    report: dict[str, dict] = {}
    bad_files: list[dict] = []
    for name in sorted(set(sources) | set(conf["expected_sources"])):
        given = sources.get(name)
        # a source may be one folder or several (e.g. one twin site per folder)
        roots = (
            [Path(r) for r in given]
            if isinstance(given, list | tuple)
            else ([] if given is None else [Path(given)])
        )
        entry: dict = {
            "root": None
            if given is None
            else ([str(r) for r in roots] if len(roots) > 1 else str(roots[0]))
        }
        report[name] = entry
        if not roots:
            entry.update(status="absent", reason="not given")
            logger.warning("source %s: absent (no folder given)", name)
            continue
        missing_roots = [r for r in roots if not r.is_dir()]
        if missing_roots:
            entry.update(status="absent", reason=f"folder {missing_roots[0]} does not exist")
            logger.warning("source %s: absent (folder %s does not exist)", name, missing_roots[0])
            continue
        if name == "twin":
            # a real site (ingested DJI flights) sits beside the twin sites with no true labels:
            # it cannot teach the teacher, so it is reported and left out
            unlabelled = [
                r
                for r in roots
                if ds.twin_flight_dirs(r) and not ds.twin_has_labels(r, conf["twin_camera"])
            ]
            if unlabelled:
                entry["skipped_folders"] = {
                    str(r): "no true labels (a real site, or a flight without truth/labels)"
                    for r in unlabelled
                }
                logger.warning(
                    "source twin: %d folder(s) without true labels left out: %s",
                    len(unlabelled),
                    ", ".join(str(r) for r in unlabelled),
                )
                roots = [r for r in roots if r not in unlabelled]
            if not roots:
                entry.update(status="absent", reason="no folder holds true labels")
                continue
        spec = ds.SOURCES[name]
        sconf = conf["sources"][name]
        table = ds.source_table(name, sconf["mapping"])
        pairs = []
        for root in roots:
            found = (
                spec.find_pairs(root, conf["twin_camera"])
                if name == "twin"
                else spec.find_pairs(root)
            )
            if len(roots) > 1:  # keep sample ids unique across folders
                found = [ds.Pair(f"{root.name}_{p.sample_id}", p.image, p.label) for p in found]
            pairs += found
        if conf["max_images_per_source"]:
            pairs = pairs[: int(conf["max_images_per_source"])]
        if not pairs:
            entry.update(status="absent", reason=f"no images in {spec.notes} layout under {root}")
            logger.warning(
                "source %s: absent (no images found in its published layout under %s)", name, root
            )
            continue
        long_side = sconf["resize_long_side"] or spec.resize_long_side
        n_bad = n_missing = n_tiles = n_dropped = 0
        class_pixels = np.zeros(tx.NUM_CLASSES, np.int64)
        for pair in tqdm(pairs, desc=f"aggregate {name}", unit="img", leave=False):
            try:
                img, lab = ds.read_sample(spec, pair, table)
            except ds.LoadError as e:
                if pair.label is None:
                    n_missing += 1
                else:
                    n_bad += 1
                bad_files.append({"source": name, "sample_id": pair.sample_id, "reason": str(e)})
                logger.warning("source %s: skipping %s: %s", name, pair.sample_id, e)
                continue
            img, lab = ds.resize_pair(img, lab, long_side)
            split = split_of(name, pair.sample_id, conf["val_fraction"], conf["seed"])
            for y0, x0, ti, tl in ds.tile_image(img, lab, tile):
                if np.mean(tl == tx.IGNORE) > conf["max_ignore_fraction"]:
                    n_dropped += 1
                    continue
                tid = f"{name}_{pair.sample_id}_{y0:05d}_{x0:05d}"
                _write_png(tmp / "images" / f"{tid}.png", ti)
                _write_png(tmp / "labels" / f"{tid}.png", tl)
                class_pixels += np.bincount(tl[tl != tx.IGNORE].ravel(), minlength=tx.NUM_CLASSES)
                rows.append(
                    dict(
                        tile_id=tid,
                        source=name,
                        sample_id=pair.sample_id,
                        split=split,
                        image=f"images/{tid}.png",
                        label=f"labels/{tid}.png",
                        y0=y0,
                        x0=x0,
                        weight=1.0,
                        origin=str(pair.image),
                    )
                )
                n_tiles += 1
        entry.update(
            status="ok" if n_tiles else "empty",
            originals=len(pairs),
            tiles=n_tiles,
            dropped_tiles=n_dropped,
            corrupt_files=n_bad,
            missing_labels=n_missing,
            long_side=long_side,
            class_pixels=dict(zip(tx.CLASS_NAMES, class_pixels.tolist(), strict=True)),
        )
        logger.info(
            "source %s: %d originals -> %d tiles (%d dropped, %d corrupt, %d missing labels)",
            name,
            len(pairs),
            n_tiles,
            n_dropped,
            n_bad,
            n_missing,
        )
    if not rows:
        shutil.rmtree(tmp)
        raise RuntimeError(f"no source yielded a tile: {json.dumps(report)}")
    man = pd.DataFrame(rows, columns=MANIFEST_COLUMNS)
    _ensure_val(man)
    counts = man.source.value_counts()
    for name, n in counts.items():
        f = min(float(conf["max_augment_factor"]), counts.max() / n)
        man.loc[man.source == name, "weight"] = f
        report[name]["augment_factor"] = f
    man.to_csv(tmp / "manifest.csv", index=False)
    summary = {
        "conf": conf,
        "tiles": len(man),
        "train": int((man.split == "train").sum()),
        "val": int((man.split == "val").sum()),
        "sources": report,
        "bad_files": bad_files,
    }
    (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
    if recording:
        from .recording import record_dataset

        record_dataset(tmp / "aggregate.rrd", tmp)
    if out_dir.exists():
        shutil.rmtree(out_dir)
    tmp.rename(out_dir)
    logger.info(
        "aggregate: %d tiles (%d train, %d val) -> %s; absent: %s; bad files: %d",
        len(man),
        summary["train"],
        summary["val"],
        out_dir,
        [k for k, v in report.items() if v.get("status") == "absent"],
        len(bad_files),
    )
    return out_dir


def _ensure_val(man: pd.DataFrame) -> None:
    """Make sure both splits hold at least one original when there are two or more originals."""
    keys = man[["source", "sample_id"]].drop_duplicates()
    if len(keys) < 2:
        return
    for want, other in (("val", "train"), ("train", "val")):
        if not (man.split == want).any():
            src, sid = keys.iloc[-1] if want == "val" else keys.iloc[0]
            man.loc[(man.source == src) & (man.sample_id == sid), "split"] = want
            logger.info(
                "aggregate: no %s original by hash; moved %s/%s from %s", want, src, sid, other
            )


def read_manifest(data_dir: str | Path) -> pd.DataFrame:
    """Read ``data_dir/manifest.csv``, checking its columns and that every file exists.

    Raises:
        FileNotFoundError / ValueError naming the manifest and the missing column or file.
    """
    data_dir = Path(data_dir)
    path = data_dir / "manifest.csv"
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: no manifest (is {data_dir} an aggregated or aligned set?)"
        )
    man = pd.read_csv(path, dtype={"tile_id": str, "sample_id": str})
    missing = [c for c in ("tile_id", "split", "image", "label", "weight") if c not in man.columns]
    if missing:
        raise ValueError(f"{path}: missing columns {missing}")
    for col in ("image", "label"):
        absent = [p for p in man[col] if not (data_dir / p).exists()]
        if absent:
            raise FileNotFoundError(
                f"{path}: {len(absent)} {col} files are missing, e.g. {absent[0]}"
            )
    return man
