"""What a thermal pixel's own value says about its class: a per-pixel classifier, held out by site.

For each site, a lookup table from (intensity, local contrast) to class is fitted on the *other*
sites' frames of one flight kind (their true labels, class-balanced like the student's loss:
counts weighted by 1/sqrt(class frequency)) and scored on this site's frames: mIoU over the
classes present (Table III's seven, Animal excluded), per-class IoU beside it. Local contrast is
the pixel minus its 31x31 mean. No network, no shape: if the student scores no better than this,
it has learned no more than a pixel's brightness and its neighbourhood's. Example
(docs/segmentation.md)::

    python tools/pixel_classifier_bound.py --data data --flight night
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from lightsout.flight import read_flight
from lightsout.taxonomy import CLASSES, IGNORE

BINS = 32


def _features(flight_dir: Path, stride: int) -> tuple[np.ndarray, np.ndarray]:
    flight = read_flight(flight_dir)
    feats, labels = [], []
    for rel in flight.frames["image_thermal"]:
        path = flight_dir / rel
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        lab = cv2.imread(str(flight_dir / "truth" / "labels" / "thermal" / path.name), 0)
        if img is None or lab is None:
            raise OSError(f"unreadable image or label for {path}")
        if img.dtype != np.uint8:  # 16-bit AGC: its top byte
            img = (img >> 8).astype(np.uint8)
        local = cv2.blur(img.astype(np.float32), (31, 31))
        contrast = np.clip((img - local) / 2 + 128, 0, 255).astype(np.uint8)
        q = np.stack([img, contrast], -1)[::stride, ::stride] // (256 // BINS)
        feats.append(q.reshape(-1, 2).astype(np.int64))
        labels.append(lab[::stride, ::stride].reshape(-1))
    return np.concatenate(feats), np.concatenate(labels)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--flight", default="night", help="night | day_pairs")
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument("--stride", type=int, default=2, help="use every stride-th pixel")
    args = ap.parse_args()
    data = {
        s: _features(args.data / "sites" / s / "flights" / args.flight, args.stride)
        for s in args.sites
    }
    n_cls = len(CLASSES)
    scored = [k for k in range(n_cls) if CLASSES[k].name != "animal"]
    for mode, cols in (("intensity", [0]), ("intensity + local contrast", [0, 1])):
        for site in args.sites:
            counts = np.zeros((BINS ** len(cols), n_cls))
            for other in args.sites:
                if other == site:
                    continue
                x, y = data[other]
                ok = y != IGNORE
                idx = np.ravel_multi_index(tuple(x[ok][:, cols].T), (BINS,) * len(cols))
                np.add.at(counts, (idx, y[ok]), 1)
            lut = np.argmax(counts / np.sqrt(counts.sum(0) + 1), axis=1)
            x, y = data[site]
            ok = y != IGNORE
            pred = lut[np.ravel_multi_index(tuple(x[ok][:, cols].T), (BINS,) * len(cols))]
            y = y[ok]
            ious = {
                CLASSES[k].name: ((pred == k) & (y == k)).sum() / ((pred == k) | (y == k)).sum()
                for k in scored
                if (y == k).any()
            }
            per_class = ", ".join(f"{name} {100 * v:.0f}" for name, v in ious.items())
            print(f"{mode}, {site}: mIoU {100 * np.mean(list(ious.values())):.1f}% ({per_class})")


if __name__ == "__main__":
    main()
