"""The SfM of a twin flight with and without the RTK position priors, scored against the truth.

Reuses the features and matches of a finished reconstruction (its ``database.db``) and reruns
only the incremental mapping and the georeferencing, once with each setting of
``reconstruction.prior_position_std_m.rtk`` given, then scores every model's cameras against the
twin's true poses (``lightsout.mapping.evaluate.camera_accuracy``) and prints the mapping time.
Example, after ``dvc repro`` (docs/mapping.md, "Session 18")::

    python tools/priors_ab.py data/sites/pier/flights/day_mapping data/map/pier/reconstruction \\
        --out W --std none 0.02,0.02,0.03
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from lightsout.mapping import reconstruction as R
from lightsout.mapping.evaluate import cameras_vs_truth


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("flight", type=Path, help="a twin flight folder (with truth/poses.csv)")
    p.add_argument("reconstruction", type=Path, help="a finished reconstruction (its database.db)")
    p.add_argument("--out", type=Path, required=True, help="work folder (one subfolder per run)")
    p.add_argument("--std", nargs="+", default=["none", "0.02,0.02,0.03"],
                   help="rtk prior stds to try: 'none' or E,N,U in metres")  # fmt: skip
    a = p.parse_args()
    images = R.image_set_from_flight(a.flight)
    base = R.merge_conf(R.default_conf, None, "reconstruction")
    for spec in a.std:
        std = None if spec == "none" else [float(x) for x in spec.split(",")]
        conf = {**base, "prior_position_std_m": {**base["prior_position_std_m"], "rtk": std}}
        run = a.out / f"std_{spec.replace(',', '_')}"
        if run.exists():
            shutil.rmtree(run)
        (run / "sfm").mkdir(parents=True)
        db = run / "database.db"
        shutil.copy(a.reconstruction / "database.db", db)
        popt = R.mapping_options(conf)
        priors = R.write_position_priors(db, images, conf["prior_position_std_m"], popt)
        tick = time.perf_counter()
        rec = R.incremental_mapping(db, images, run / "sfm", popt, conf)
        seconds = time.perf_counter() - tick
        R.georeference_reconstruction(rec, images, conf)
        (run / "sparse").mkdir()
        rec.write(str(run / "sparse"))
        acc = cameras_vs_truth(a.flight, run)
        acc = {k: round(v, 4) if isinstance(v, float) else v for k, v in acc.items()}
        print(json.dumps({"rtk_std_m": std, "priors": priors["num_images"],
                          "points": rec.num_points3D(), "map_s": round(seconds, 1),
                          "reprojection_px": round(rec.compute_mean_reprojection_error(), 3),
                          **acc}))  # fmt: skip


if __name__ == "__main__":
    main()
