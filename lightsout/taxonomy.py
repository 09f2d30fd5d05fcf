"""The eight-class taxonomy shared by every stage (after the paper and the FLAIR taxonomy).

Class ids are fixed forever: they are written into label PNGs, point-cloud files and confusion
matrices. ``IGNORE`` marks pixels without a label (outside the RGB-thermal overlap, no-data in a
source data set); it is excluded from losses and metrics.

=====  =================  ===========  ======================================================
id     name               colour       what it covers
=====  =================  ===========  ======================================================
0      animal             magenta      animals (rare)
1      building           yellow       buildings, roofs and walls
2      impervious         grey         roads, car parks, sidewalks, paved areas
3      pervious           brown        bare soil, gravel, sand, sports clay, earth paths
4      tree               dark green   tree crowns (tree vegetation)
5      low_vegetation     light green  lawns, grass, shrubs, crops
6      water              blue         rivers, lakes, sea, pools
7      vehicle            red          cars, vans, trucks, boats on land
255    ignore             black        no label
=====  =================  ===========  ======================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SemanticClass:
    id: int
    name: str
    label: str
    color: tuple[int, int, int]


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "animal", "Animal", (255, 0, 255)),
    SemanticClass(1, "building", "Building", (255, 220, 0)),
    SemanticClass(2, "impervious", "Impervious surface", (150, 150, 150)),
    SemanticClass(3, "pervious", "Pervious surface", (150, 95, 40)),
    SemanticClass(4, "tree", "Tree vegetation", (0, 100, 0)),
    SemanticClass(5, "low_vegetation", "Low vegetation", (120, 220, 90)),
    SemanticClass(6, "water", "Water", (30, 90, 255)),
    SemanticClass(7, "vehicle", "Vehicle", (230, 20, 20)),
)
NUM_CLASSES: int = len(CLASSES)
IGNORE: int = 255
CLASS_NAMES: tuple[str, ...] = tuple(c.name for c in CLASSES)
ID = {c.name: c.id for c in CLASSES}

ANIMAL, BUILDING, IMPERVIOUS, PERVIOUS, TREE, LOW_VEGETATION, WATER, VEHICLE = range(NUM_CLASSES)

#: The classes the paper's Table III lists and averages: all but Animal, which it defines but does
#: not report (its share of pixels is too small to score). Segmentation means follow it.
TABLE_III_CLASSES: tuple[str, ...] = tuple(n for n in CLASS_NAMES if n != "animal")


def palette() -> np.ndarray:
    """(256, 3) uint8 colour table indexed by class id; ids without a class (and IGNORE) are black."""
    lut = np.zeros((256, 3), np.uint8)
    for c in CLASSES:
        lut[c.id] = c.color
    return lut


def colorize(labels: np.ndarray) -> np.ndarray:
    """Colour a (H, W) class-id image into (H, W, 3) uint8 RGB."""
    labels = np.asarray(labels)
    if labels.dtype.kind not in "ui":
        raise TypeError(f"class ids must be integers, got {labels.dtype}")
    return palette()[labels.astype(np.int64).clip(0, 255)]


def check_labels(labels: np.ndarray, where: str = "labels") -> None:
    """Raise ValueError naming ``where`` if ``labels`` holds a value that is not a class id or IGNORE."""
    labels = np.asarray(labels)
    if labels.dtype == np.uint8:  # a histogram is much cheaper than sorting
        values = np.flatnonzero(np.bincount(labels.ravel(), minlength=256))
    else:
        values = np.unique(labels)
    bad = [int(v) for v in values if not (0 <= v < NUM_CLASSES or v == IGNORE)]
    if bad:
        raise ValueError(
            f"{where}: values {bad} are not class ids 0-{NUM_CLASSES - 1} or {IGNORE} (ignore)"
        )
