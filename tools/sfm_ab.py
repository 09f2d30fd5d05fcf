"""The whole SfM of twin mapping flights under variants of the reconstruction conf, scored.

For each site and each variant (JSON overrides of ``lightsout.mapping.reconstruction.default_conf``)
this runs ``reconstruction.main`` from scratch (import, SIFT extraction, matching, mapping,
georeferencing; no densification), then prints the wall time of each step from its
``report.yaml``, the registered images, the 3D points, the mean reprojection error and the
cameras against the twin's true poses (``lightsout.mapping.evaluate.cameras_vs_truth``).
Run it on a quiet machine: the times are the point. Example, after ``dvc repro``
(docs/mapping.md, "Session 26")::

    python tools/sfm_ab.py '{}' '{"sift_first_octave": 0}' --data data --out W --sites pier city

(the variants come first: ``--sites`` takes every name after it)
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import yaml

from lightsout.mapping import reconstruction
from lightsout.mapping.evaluate import cameras_vs_truth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", nargs="*", default=["{}"], help="JSON overrides of the conf")
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--sites", nargs="+", default=["pier", "city"])
    ap.add_argument("--out", type=Path, required=True, help="work folder (one subfolder per run)")
    args = ap.parse_args()
    for site in args.sites:
        flight = args.data / "sites" / site / "flights" / "day_mapping"
        images = reconstruction.image_set_from_flight(flight)
        for i, text in enumerate(args.variants or ["{}"]):
            out = args.out / site / f"v{i}"
            reconstruction.main(json.loads(text), images, out, overwrite=True)
            rep = yaml.safe_load((out / "report.yaml").read_text())
            cams = cameras_vs_truth(flight, out)
            print(
                f"{site} {text}: seconds {rep['seconds']}; registered "
                f"{rep['num_registered_images']}/{rep['num_input_images']}, "
                f"{rep['num_points3D']} points, reprojection "
                f"{rep['mean_reprojection_error_px']:.3f} px; cameras horizontal RMSE "
                f"{1000 * cams['horizontal_rmse_m']:.1f} mm, vertical "
                f"{1000 * cams['vertical_rmse_m']:.1f} mm, rotation median "
                f"{cams['rotation_median_deg']:.4f} deg, max {cams['rotation_max_deg']:.4f} deg",
                flush=True,
            )


if __name__ == "__main__":
    main()
