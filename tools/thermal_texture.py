"""Per-class texture and brightness of a twin site's 8-bit thermal frames, by day and by night.

For each flight (``day_pairs`` and ``night``) of each site folder given, prints per class the local
texture (the standard deviation over 5x5 pixels, inside the class's true mask eroded by 7 pixels
so that class edges do not count) and the mean grey level, both averaged over the frames where the
eroded mask keeps more than 50 pixels. docs/twin.md ("Foliage texture") compares a site made with
and without ``thermal.foliage_texture_K``::

    python tools/thermal_texture.py data/sites/vic W/vic_without_foliage_texture
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from lightsout.flight import read_flight
from lightsout.taxonomy import CLASS_NAMES, NUM_CLASSES


def class_texture(flight_dir: Path) -> dict[str, tuple[float, float]]:
    """Class name -> (mean local 5x5 standard deviation, mean grey level) over a flight's frames."""
    fl = read_flight(flight_dir)
    sd_by, mean_by = {k: [] for k in range(NUM_CLASSES)}, {k: [] for k in range(NUM_CLASSES)}
    kernel = np.ones((7, 7), np.uint8)
    for fid in fl.frames.frame_id:
        img = cv2.imread(str(fl.image_path("thermal", fid)), cv2.IMREAD_UNCHANGED)
        lab = cv2.imread(str(fl.truth_path("labels", "thermal", fid)), cv2.IMREAD_UNCHANGED)
        if img is None or lab is None:
            raise OSError(f"{flight_dir}: frame {fid} has no readable thermal image or labels")
        img = img.astype(np.float32)
        m1, m2 = cv2.blur(img, (5, 5)), cv2.blur(img * img, (5, 5))
        sd = np.sqrt(np.maximum(m2 - m1 * m1, 0))
        for k in range(NUM_CLASSES):
            mask = cv2.erode((lab == k).astype(np.uint8), kernel).astype(bool)
            if mask.sum() > 50:
                sd_by[k].append(float(sd[mask].mean()))
                mean_by[k].append(float(img[mask].mean()))
    return {
        CLASS_NAMES[k]: (float(np.mean(sd_by[k])), float(np.mean(mean_by[k])))
        for k in range(NUM_CLASSES)
        if sd_by[k]
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sites", nargs="+", type=Path, help="twin site folders")
    args = ap.parse_args()
    for site in args.sites:
        for flight in ("day_pairs", "night"):
            stats = class_texture(site / "flights" / flight)
            cells = ", ".join(f"{c} {sd:.1f} ({m:.0f})" for c, (sd, m) in stats.items())
            print(f"{site} {flight}: {cells}")


if __name__ == "__main__":
    main()
