"""Segmentation sources in their published layouts, mapped onto the eight classes.

Each source is a ``SourceSpec``: how to find (image, label) pairs under a user's download folder,
how to decode a label file (index PNG/TIFF or colour PNG), and a mapping table from the source's
classes onto ``lightsout.taxonomy`` (following the FLAIR taxonomy, as the paper does). A label
value that is not in a source's table is an error naming the file and the value; corrupt or
unreadable files are collected (``LoadError``) so the aggregation can count and report them.

Mapping tables (source value -> our class; ``ignore`` = 255, excluded from losses and metrics):

FLAIR (IGN FLAIR #1, ``MSK_*.tif``, values 1-19):
    1 building -> building; 2 pervious surface -> pervious; 3 impervious surface -> impervious;
    4 bare soil -> pervious; 5 water -> water; 6 coniferous -> tree; 7 deciduous -> tree;
    8 brushwood -> low_vegetation; 9 vineyard -> low_vegetation; 10 herbaceous vegetation ->
    low_vegetation; 11 agricultural land -> low_vegetation; 12 plowed land -> pervious;
    13 swimming pool -> water; 14 snow -> ignore; 15 clear cut -> pervious; 16 mixed -> tree;
    17 ligneous -> tree; 18 greenhouse -> building; 19 other -> ignore.
UAVid (colour PNGs, RGB):
    (0,0,0) clutter -> ignore; (128,0,0) building -> building; (128,64,128) road -> impervious;
    (0,128,0) tree -> tree; (128,128,0) low vegetation -> low_vegetation; (64,0,128) moving car
    -> vehicle; (192,0,192) static car -> vehicle; (64,64,0) human -> animal.
VDD (index PNGs 0-6):
    0 other -> ignore; 1 wall -> building; 2 road -> impervious; 3 vegetation -> ignore (VDD merges
    trees and grass; override with ``mapping: {3: 5}`` to call it low vegetation); 4 vehicle ->
    vehicle; 5 roof -> building; 6 water -> water.
Semantic Drone (TU Graz; index PNGs 0-23 ``label_images_semantic`` or the colour PNGs of the
official release, colours from its ``class_dict.csv``):
    0 unlabeled -> ignore; 1 paved-area -> impervious; 2 dirt -> pervious; 3 grass ->
    low_vegetation; 4 gravel -> pervious; 5 water -> water; 6 rocks -> pervious; 7 pool -> water;
    8 vegetation -> low_vegetation; 9 roof, 10 wall, 11 window, 12 door -> building; 13 fence,
    14 fence-pole -> ignore; 15 person -> animal; 16 dog -> animal; 17 car -> vehicle; 18 bicycle
    -> vehicle; 19 tree, 20 bald-tree -> tree; 21 ar-marker, 22 obstacle, 23 conflicting -> ignore.
ISPRS Potsdam / Vaihingen (mmsegmentation's converted layout ``img_dir``/``ann_dir``; on disk
0 = boundary, then 1-6; mmseg applies ``reduce_zero_label`` at load time):
    0 boundary -> ignore; 1 impervious surfaces -> impervious; 2 building -> building; 3 low
    vegetation -> low_vegetation; 4 tree -> tree; 5 car -> vehicle; 6 clutter -> ignore.
    Vaihingen tiles are IRRG false colour (near-infrared in the red channel), not RGB.
LoveDA (index PNGs 0-7, mmseg layout or the original ``images_png``/``masks_png``):
    0 no-data -> ignore; 1 background -> ignore; 2 building -> building; 3 road -> impervious;
    4 water -> water; 5 barren -> pervious; 6 forest -> tree; 7 agriculture -> low_vegetation.
twin (a flight folder, or a site folder whose ``flights/day_mapping`` is used): images under
    ``images/<camera>/`` and labels under ``truth/labels/<camera>/`` already hold our class ids.

Tiling (``tile_image``): an image (after an optional per-source resize) is cut into a grid of
non-overlapping ``tile_size`` tiles, ``floor(W / s) x floor(H / s)``, centred so the margins are
split evenly; an image smaller than a tile is padded (image 0, label ignore) into one tile.
"""

from __future__ import annotations

import logging
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .. import taxonomy as tx
from ..flight import has_truth_layer

logger = logging.getLogger(__name__)

I = tx.IGNORE  # noqa: E741
B, IMP, PER, TR, LV, W, V, A = (
    tx.BUILDING,
    tx.IMPERVIOUS,
    tx.PERVIOUS,
    tx.TREE,
    tx.LOW_VEGETATION,
    tx.WATER,
    tx.VEHICLE,
    tx.ANIMAL,
)

FLAIR_TABLE = {1: B, 2: PER, 3: IMP, 4: PER, 5: W, 6: TR, 7: TR, 8: LV, 9: LV, 10: LV, 11: LV,
               12: PER, 13: W, 14: I, 15: PER, 16: TR, 17: TR, 18: B, 19: I}  # fmt: skip
UAVID_COLOURS = {(0, 0, 0): I, (128, 0, 0): B, (128, 64, 128): IMP, (0, 128, 0): TR,
                 (128, 128, 0): LV, (64, 0, 128): V, (192, 0, 192): V, (64, 64, 0): A}  # fmt: skip
VDD_TABLE = {0: I, 1: B, 2: IMP, 3: I, 4: V, 5: B, 6: W}
SEMANTIC_DRONE_TABLE = {0: I, 1: IMP, 2: PER, 3: LV, 4: PER, 5: W, 6: PER, 7: W, 8: LV, 9: B,
                        10: B, 11: B, 12: B, 13: I, 14: I, 15: A, 16: A, 17: V, 18: V, 19: TR,
                        20: TR, 21: I, 22: I, 23: I}  # fmt: skip
#: Semantic Drone colour -> source index, from the dataset's class_dict.csv (official release).
SEMANTIC_DRONE_COLOURS = {(0, 0, 0): 0, (128, 64, 128): 1, (130, 76, 0): 2, (0, 102, 0): 3,
                          (112, 103, 87): 4, (28, 42, 168): 5, (48, 41, 30): 6, (0, 50, 89): 7,
                          (107, 142, 35): 8, (70, 70, 70): 9, (102, 102, 156): 10,
                          (254, 228, 12): 11, (254, 148, 12): 12, (190, 153, 153): 13,
                          (153, 153, 153): 14, (255, 22, 96): 15, (102, 51, 0): 16,
                          (9, 143, 150): 17, (119, 11, 32): 18, (51, 51, 0): 19,
                          (190, 250, 190): 20, (112, 150, 146): 21, (2, 135, 115): 22,
                          (255, 0, 0): 23}  # fmt: skip
ISPRS_TABLE = {0: I, 1: IMP, 2: B, 3: LV, 4: TR, 5: V, 6: I}
LOVEDA_TABLE = {0: I, 1: I, 2: B, 3: IMP, 4: W, 5: PER, 6: TR, 7: LV}
TWIN_TABLE = {i: i for i in range(tx.NUM_CLASSES)} | {I: I}

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff")


class LabelValueError(ValueError):
    """A label file holds a value that its source's mapping table does not define."""


class LoadError(OSError):
    """An image or label file that is missing, unreadable or inconsistent (counted, not fatal)."""


@dataclass
class Pair:
    """One original (image, label) sample of a source."""

    sample_id: str
    image: Path
    label: Path | None  # None: the image has no label file (reported as missing)


@dataclass
class SourceSpec:
    """How to read one source: pair discovery, label decoding and its mapping table."""

    name: str
    find_pairs: Callable[[Path], list[Pair]]
    table: dict[int, int]
    colours: dict[tuple[int, int, int], int] | None = None  # colour-coded labels -> table key
    rgb_bands: tuple[int, int, int] = (0, 1, 2)  # which image bands are R, G, B (file order)
    resize_long_side: int | None = None  # default resize before tiling (None = native)
    notes: str = ""
    extra: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------- reading


def read_tiff(path: Path) -> np.ndarray:
    """Read a TIFF (any band count) into (H, W) or (H, W, C) in file band order.

    OpenCV reads 1-4 bands; FLAIR's 5-band (R, G, B, NIR, elevation) patches are read by a small
    baseline reader (uncompressed, 8-bit, strips, chunky or planar).

    Raises:
        LoadError: the file is unreadable, compressed with more than 4 bands, or not 8-bit.
    """
    data = path.read_bytes() if path.exists() else None
    if data is None:
        raise LoadError(f"{path}: file is missing")
    try:
        tags = _tiff_tags(data)
    except (struct.error, ValueError, IndexError) as e:
        raise LoadError(f"{path}: not a readable TIFF ({e})") from e
    spp = int(tags.get(277, [1])[0])
    if spp <= 4:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise LoadError(f"{path}: OpenCV could not decode this TIFF")
        if img.ndim == 3:  # OpenCV returns BGR(A); give file band order back
            img = img[..., [2, 1, 0, 3][: img.shape[2]]] if img.shape[2] >= 3 else img
        return img
    compression = int(tags.get(259, [1])[0])
    bps = set(int(b) for b in tags.get(258, [8]))
    if compression != 1 or bps != {8}:
        raise LoadError(
            f"{path}: {spp}-band TIFF with compression={compression}, bits={sorted(bps)}; only "
            "uncompressed 8-bit is supported for more than 4 bands (convert with gdal_translate)"
        )
    w, h = int(tags[256][0]), int(tags[257][0])
    planar = int(tags.get(284, [1])[0])
    offsets, counts = tags[273], tags[279]
    raw = b"".join(data[o : o + c] for o, c in zip(offsets, counts, strict=True))
    arr = np.frombuffer(raw, np.uint8)
    if arr.size != w * h * spp:
        raise LoadError(f"{path}: TIFF strips hold {arr.size} bytes, expected {w * h * spp}")
    if planar == 2:
        return np.ascontiguousarray(arr.reshape(spp, h, w).transpose(1, 2, 0))
    return arr.reshape(h, w, spp).copy()


def _tiff_tags(data: bytes) -> dict[int, list[int]]:
    """Tags of the first IFD of a TIFF as lists of ints (types BYTE/SHORT/LONG only)."""
    order = {b"II": "<", b"MM": ">"}.get(data[:2])
    if order is None or struct.unpack(order + "H", data[2:4])[0] != 42:
        raise ValueError("bad TIFF header")
    (ifd,) = struct.unpack(order + "I", data[4:8])
    (n,) = struct.unpack(order + "H", data[ifd : ifd + 2])
    sizes = {1: ("B", 1), 3: ("H", 2), 4: ("I", 4)}
    tags: dict[int, list[int]] = {}
    for i in range(n):
        e = data[ifd + 2 + 12 * i : ifd + 14 + 12 * i]
        tag, typ, count = struct.unpack(order + "HHI", e[:8])
        if typ not in sizes:
            continue
        fmt, size = sizes[typ]
        if count * size <= 4:
            buf = e[8 : 8 + count * size]
        else:
            (off,) = struct.unpack(order + "I", e[8:12])
            buf = data[off : off + count * size]
        tags[tag] = list(struct.unpack(order + fmt * count, buf))
    return tags


def read_image(path: Path, rgb_bands: tuple[int, int, int] = (0, 1, 2)) -> np.ndarray:
    """Read an image as (H, W, 3) uint8 RGB (or (H, W) for one-band images, e.g. thermal).

    Raises:
        LoadError: missing, unreadable, or not 8-bit.
    """
    path = Path(path)
    if path.suffix.lower() in (".tif", ".tiff"):
        img = read_tiff(path)
        if img.ndim == 3:
            img = img[..., list(rgb_bands)]
    else:
        if not path.exists():
            raise LoadError(f"{path}: file is missing")
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise LoadError(f"{path}: could not decode the image (corrupt or not an image)")
        if img.ndim == 3:
            img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)[..., list(rgb_bands)]
    if img.dtype != np.uint8:
        raise LoadError(f"{path}: expected an 8-bit image, got {img.dtype}")
    return np.ascontiguousarray(img)


def read_raw_label(path: Path) -> np.ndarray:
    """Read a label file without mapping: (H, W) ints, or (H, W, 3) RGB for colour labels."""
    path = Path(path)
    if path.suffix.lower() in (".tif", ".tiff"):
        lab = read_tiff(path)
    else:
        if not path.exists():
            raise LoadError(f"{path}: label file is missing")
        lab = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if lab is None:
            raise LoadError(f"{path}: could not decode the label file")
        if lab.ndim == 3:
            lab = cv2.cvtColor(lab[..., :3], cv2.COLOR_BGR2RGB)
    return lab


def map_labels(
    raw: np.ndarray,
    table: dict[int, int],
    colours: dict[tuple[int, int, int], int] | None = None,
    where: str = "labels",
) -> np.ndarray:
    """Map a source label image onto our class ids.

    Args:
        raw: (H, W) source class values, or (H, W, 3) RGB colours when ``colours`` is given.
        table: source value -> our class id (or ``IGNORE``).
        colours: colour -> source value for colour-coded labels.
        where: file name for error messages.

    Returns:
        (H, W) uint8 class ids.

    Raises:
        LabelValueError: a value (or colour) not in the table, named with ``where``.
    """
    if raw.ndim == 3:
        grey = np.array_equal(raw[..., 0], raw[..., 1]) and np.array_equal(raw[..., 0], raw[..., 2])
        if colours is None and not grey:
            raise LabelValueError(
                f"{where}: colour label image, but this source uses class indices"
            )
        if grey and (
            colours is None or any((v, v, v) not in colours for v in np.unique(raw[..., 0]))
        ):
            # an index label stored as 3 identical channels (common for index PNGs)
            raw = raw[..., 0]
        else:
            code = (
                (raw[..., 0].astype(np.int64) << 16)
                | (raw[..., 1].astype(np.int64) << 8)
                | raw[..., 2]
            )
            keys = {(r << 16) | (g << 8) | b: v for (r, g, b), v in colours.items()}
            values, inverse = np.unique(code, return_inverse=True)
            bad = [v for v in values.tolist() if v not in keys]
            if bad:
                cols = [((v >> 16) & 255, (v >> 8) & 255, v & 255) for v in bad[:5]]
                raise LabelValueError(
                    f"{where}: colours {cols} are not in the source's colour table"
                )
            raw = np.array([keys[v] for v in values.tolist()], np.int64)[inverse].reshape(
                code.shape
            )
    raw = np.asarray(raw).astype(np.int64)
    values, inverse = np.unique(raw, return_inverse=True)
    bad = [int(v) for v in values if int(v) not in table]
    if bad:
        raise LabelValueError(
            f"{where}: label values {bad[:10]} are not in the source's mapping table "
            f"(known values {sorted(table)})"
        )
    lut = np.array([table[int(v)] for v in values], np.uint8)
    return lut[inverse].reshape(raw.shape)


def read_sample(
    spec: SourceSpec, pair: Pair, table: dict[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Read one pair as (image (H, W, 3) uint8, labels (H, W) uint8 class ids).

    Raises:
        LoadError: missing/corrupt files or image and label sizes that differ.
        LabelValueError: a label value outside the source's table.
    """
    if pair.label is None:
        raise LoadError(f"{pair.image}: no label file found for this image")
    img = read_image(pair.image, spec.rgb_bands)
    raw = read_raw_label(pair.label)
    lab = map_labels(raw, spec.table if table is None else table, spec.colours, str(pair.label))
    if img.shape[:2] != lab.shape[:2]:
        raise LoadError(
            f"{pair.label}: label size {lab.shape[:2]} differs from image {pair.image} {img.shape[:2]}"
        )
    return img, lab


# ----------------------------------------------------------------------------- pair discovery


def _images_in(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _pair_folders(
    root: Path, img_dir: str, lab_dir: str, lab_name: Callable[[Path], str] | None = None
) -> list[Pair]:
    """Pairs from every ``.../<img_dir>/`` folder under ``root`` with a sibling ``<lab_dir>/``.

    ``img_dir``/``lab_dir`` may be multi-part (``gt/semantic/label_images``), relative to the parent.
    """
    pairs: list[Pair] = []
    first = img_dir.split("/")[-1]
    cands = [root] if root.name == first and (root.parent / lab_dir).is_dir() else []
    for d in sorted(set(cands) | set(p for p in root.rglob(first) if p.is_dir())):
        base = d
        for _ in img_dir.split("/"):
            base = base.parent
        if (base / img_dir) != d or not (base / lab_dir).is_dir():
            continue
        labs = {p.stem: p for p in _images_in(base / lab_dir)}
        for img in _images_in(d):
            key = lab_name(img) if lab_name else img.stem
            rel = d.relative_to(root) if d != root else Path(".")
            sid = "_".join(
                [*[x for x in rel.parts if x not in (".", *img_dir.split("/"))], img.stem]
            )
            pairs.append(Pair(sid, img, labs.get(key)))
    return pairs


def _mmseg_pairs(root: Path) -> list[Pair]:
    """mmsegmentation layout: ``img_dir[/split]/*.png`` with ``ann_dir[/split]/*.png``."""
    pairs: list[Pair] = []
    for img_root in sorted(p for p in [root / "img_dir", *root.rglob("img_dir")] if p.is_dir()):
        ann_root = img_root.parent / "ann_dir"
        if not ann_root.is_dir():
            continue
        for img in sorted(p for p in img_root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES):
            rel = img.relative_to(img_root)
            lab = ann_root / rel.with_suffix(".png")
            sid = "_".join([*img_root.parent.relative_to(root).parts, *rel.with_suffix("").parts])
            pairs.append(Pair(sid, img, lab if lab.exists() else None))
    # dedupe (root/img_dir also matched by rglob)
    seen: dict[Path, Pair] = {}
    for p in pairs:
        seen.setdefault(p.image, p)
    return list(seen.values())


def _flair_pairs(root: Path) -> list[Pair]:
    """FLAIR #1: ``.../img/IMG_<n>.tif`` with ``.../msk/MSK_<n>.tif`` (any nesting)."""
    pairs = []
    masks = {re.sub(r"^MSK_", "", p.stem): p for p in root.rglob("MSK_*.tif")}
    for img in sorted(root.rglob("IMG_*.tif")):
        n = re.sub(r"^IMG_", "", img.stem)
        pairs.append(Pair(f"flair_{n}", img, masks.get(n)))
    return pairs


def _uavid_pairs(root: Path) -> list[Pair]:
    return _pair_folders(root, "Images", "Labels")


def _vdd_pairs(root: Path) -> list[Pair]:
    return _pair_folders(root, "src", "gt")


def _semantic_drone_pairs(root: Path) -> list[Pair]:
    pairs = _pair_folders(root, "original_images", "label_images_semantic")
    if not pairs:  # the official TU Graz release
        pairs = _pair_folders(root, "images", "gt/semantic/label_images")
    return pairs


def _loveda_pairs(root: Path) -> list[Pair]:
    pairs = _mmseg_pairs(root)
    return pairs or _pair_folders(root, "images_png", "masks_png")


def twin_flight_dirs(root: Path) -> list[Path]:
    """Flight folders for the twin source: ``root`` itself, or ``root/flights/day_mapping``."""
    if (root / "flight.yaml").exists():
        return [root]
    if (root / "flights" / "day_mapping" / "flight.yaml").exists():
        return [root / "flights" / "day_mapping"]
    return []


def twin_has_labels(root: Path, camera: str = "rgb") -> bool:
    """Whether a twin-source folder holds true labels (a real site's flights do not)."""
    dirs = twin_flight_dirs(Path(root))
    return bool(dirs) and all(has_truth_layer(d, "labels", camera) for d in dirs)


def _twin_pairs(root: Path, camera: str = "rgb") -> list[Pair]:
    pairs = []
    for fl in twin_flight_dirs(root):
        img_dir = fl / "images" / camera
        if not img_dir.is_dir():
            continue
        for img in _images_in(img_dir):
            lab = fl / "truth" / "labels" / camera / f"{img.stem}.png"
            pairs.append(Pair(f"{fl.name}_{img.stem}", img, lab if lab.exists() else None))
    return pairs


SOURCES: dict[str, SourceSpec] = {
    "flair": SourceSpec(
        "flair", _flair_pairs, FLAIR_TABLE, notes="IGN FLAIR #1, 5-band 512x512 tiffs"
    ),
    "uavid": SourceSpec(
        "uavid",
        _uavid_pairs,
        {v: v for v in set(UAVID_COLOURS.values())},
        colours=UAVID_COLOURS,
        notes="UAVid colour-coded labels",
    ),  # fmt: skip
    "vdd": SourceSpec("vdd", _vdd_pairs, VDD_TABLE, notes="Varied Drone Dataset, 4000x3000"),
    "semantic_drone": SourceSpec(
        "semantic_drone",
        _semantic_drone_pairs,
        SEMANTIC_DRONE_TABLE,
        colours=SEMANTIC_DRONE_COLOURS,
        resize_long_side=1024,
        notes="TU Graz, 6000x4000 -> 1024 x 683",
    ),  # fmt: skip
    "potsdam": SourceSpec(
        "potsdam", _mmseg_pairs, ISPRS_TABLE, notes="ISPRS Potsdam, mmseg layout"
    ),
    "vaihingen": SourceSpec("vaihingen", _mmseg_pairs, ISPRS_TABLE, notes="ISPRS Vaihingen (IRRG)"),
    "loveda": SourceSpec("loveda", _loveda_pairs, LOVEDA_TABLE, notes="LoveDA"),
    "twin": SourceSpec("twin", _twin_pairs, TWIN_TABLE, notes="twin daytime RGB flight"),
}


def source_table(name: str, overrides: dict | None = None) -> dict[int, int]:
    """The mapping table of source ``name`` with ``overrides`` (source value -> our id) applied.

    Raises:
        KeyError: unknown source; ValueError: an override to a value that is not a class id.
    """
    if name not in SOURCES:
        raise KeyError(f"unknown segmentation source {name!r}; known: {sorted(SOURCES)}")
    spec = SOURCES[name]
    table = dict(spec.table)
    for k, v in (overrides or {}).items():
        k, v = int(k), int(v)
        if k not in table:
            raise ValueError(f"mapping override for source {name!r}: value {k} is not in its table")
        if not (0 <= v < tx.NUM_CLASSES or v == tx.IGNORE):
            raise ValueError(f"mapping override for source {name!r}: {k} -> {v} is not a class id")
        table[k] = v
    return table


# ------------------------------------------------------------------------------------ tiling


def resize_pair(
    img: np.ndarray, lab: np.ndarray, long_side: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """Resize so the longer side is ``long_side`` (area for images, nearest for labels)."""
    if long_side is None:
        return img, lab
    h, w = lab.shape
    s = long_side / max(h, w)
    if abs(s - 1) < 1e-9:
        return img, lab
    size = (max(1, round(w * s)), max(1, round(h * s)))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    return cv2.resize(img, size, interpolation=interp), cv2.resize(
        lab, size, interpolation=cv2.INTER_NEAREST
    )


def tile_grid(height: int, width: int, tile: int) -> list[tuple[int, int]]:
    """Top-left corners (y0, x0) of the non-overlapping tiles of an image (centred grid).

    Returns ``[(0, 0)]`` when the image is smaller than a tile in either direction (it is padded).
    """
    if tile <= 0:
        raise ValueError(f"tile size must be positive, got {tile}")
    ny, nx = height // tile, width // tile
    if ny == 0 or nx == 0:
        return [(0, 0)]
    oy, ox = (height - ny * tile) // 2, (width - nx * tile) // 2
    return [(oy + i * tile, ox + j * tile) for i in range(ny) for j in range(nx)]


def tile_image(
    img: np.ndarray, lab: np.ndarray, tile: int
) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    """Cut (H, W[, C]) image and (H, W) labels into tiles.

    Returns:
        list of (y0, x0, image tile (tile, tile[, C]), label tile (tile, tile)); padding is image 0
        and label ``IGNORE``.
    """
    h, w = lab.shape
    out = []
    for y0, x0 in tile_grid(h, w, tile):
        ti = img[y0 : y0 + tile, x0 : x0 + tile]
        tl = lab[y0 : y0 + tile, x0 : x0 + tile]
        if tl.shape != (tile, tile):
            pi = np.zeros((tile, tile, *img.shape[2:]), img.dtype)
            pl = np.full((tile, tile), tx.IGNORE, np.uint8)
            pi[: ti.shape[0], : ti.shape[1]] = ti
            pl[: tl.shape[0], : tl.shape[1]] = tl
            ti, tl = pi, pl
        out.append((y0, x0, np.ascontiguousarray(ti), np.ascontiguousarray(tl)))
    return out
