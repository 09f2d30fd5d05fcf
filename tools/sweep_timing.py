"""Time the CPU plane sweep on a pipeline run's reconstruction, and compare two dense clouds.

Runs ``lightsout.mapping.densify.densify`` on ``<data>/map/<site>/reconstruction/sparse`` and the
site's mapping images with the ``reconstruct`` stage's gap fill, at each ``--cell-m``, and prints
its wall time, the cells kept and filled, and the points. ``--save NPZ`` keeps the first cell's
points; ``--compare FILE`` (such an ``.npz``, or a ``dense.ply`` at the same cell) prints how many
points share a cell with it and how far their heights differ. To compare two versions of the
code, run it under each (``PYTHONPATH=OTHER_CHECKOUT``). Example (docs/mapping.md, "Dense
cloud")::

    PYTHONPATH=../old python tools/sweep_timing.py --data data --site pier --save /tmp/old.npz
    python tools/sweep_timing.py --data data --site pier --cell-m 1.0 0.6 0.5 --compare /tmp/old.npz
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from lightsout.mapping import densify
from lightsout.mapping.colmap_io import model_points
from lightsout.mapping.import_cloud import read_ply


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--site", default="pier")
    ap.add_argument("--cell-m", type=float, nargs="+", default=[1.0])
    ap.add_argument("--fill-m", type=float, default=5.0, help="the profile's gap fill")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: every core)")
    ap.add_argument("--save", type=Path, help="write the first --cell-m's points to this .npz")
    ap.add_argument("--compare", type=Path, help="an .npz from --save or a dense.ply")
    args = ap.parse_args()
    rec = args.data / "map" / args.site / "reconstruction" / "sparse"
    views = densify.image_views_from_model(
        rec, args.data / "sites" / args.site / "flights" / "day_mapping"
    )
    sparse, _ = model_points(rec)
    for k, cell in enumerate(args.cell_m):
        conf = {"method": "plane_sweep", "cell_m": cell, "fill_m": args.fill_m}
        conf["num_threads"] = args.threads
        t0 = time.perf_counter()
        xyz, _, stats = densify.densify(views, sparse, conf)
        dt = time.perf_counter() - t0
        print(
            f"{args.site} cell {cell} m: {dt:.1f} s, {stats['kept']} kept + {stats['filled']} "
            f"filled = {len(xyz)} points"
        )
        if args.save and k == 0:
            np.savez(args.save, xyz=xyz)
        if args.compare and k == 0:
            if args.compare.suffix == ".npz":
                other = np.load(args.compare)["xyz"]
            else:
                other = read_ply(args.compare)[0]
            key = {(round(x, 3), round(y, 3)): z for x, y, z in other}
            dz = np.array([abs(key[(round(x, 3), round(y, 3))] - z) for x, y, z in xyz
                           if (round(x, 3), round(y, 3)) in key])  # fmt: skip
            print(
                f"  against {args.compare}: {len(other)} points, {len(dz)} in the same cells; "
                f"height differences > 1 cm: {int((dz > 0.01).sum())}, > 10 cm: "
                f"{int((dz > 0.1).sum())}, largest {dz.max() if len(dz) else 0:.3f} m"
            )


if __name__ == "__main__":
    main()
