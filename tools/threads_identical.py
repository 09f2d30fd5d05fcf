"""Do the threaded SfM extraction, matching and densification give one thread's results, byte for byte?

Runs ``reconstruction.main`` on a flight with ``extraction_threads`` and ``matching_threads`` 1
and then N (mapping keeps its one thread), and ``densify.main`` on each result with
``num_threads`` 1 and N. Prints each run's wall time and its steps' (``report.yaml``), whether
every table of the two COLMAP databases is equal row by row (matches and two-view geometries
included), whether the sparse models and the dense clouds are the same bytes (docs/mapping.md).
Example, on a default-scale site of a pipeline run::

    python tools/threads_identical.py data/sites/pier/flights/day_mapping --out /tmp/threads
"""

from __future__ import annotations

import argparse
import sqlite3
import time
from pathlib import Path

import yaml

from lightsout.mapping import densify, reconstruction

TABLES = ["cameras", "rigs", "rig_sensors", "frames", "frame_data", "images", "keypoints",
          "descriptors", "matches", "two_view_geometries"]  # fmt: skip


SPARSE = ["cameras.bin", "rigs.bin", "frames.bin", "images.bin", "points3D.bin"]


def _tables(db: Path) -> dict:
    con = sqlite3.connect(db)
    try:
        return {t: con.execute(f"select * from {t} order by 1, 2").fetchall() for t in TABLES}
    finally:
        con.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("flight", type=Path, help="a flight folder (e.g. a twin's day_mapping)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--cell", type=float, default=1.0, help="densify cell_m (the pipeline's)")
    args = ap.parse_args()
    images = reconstruction.image_set_from_flight(args.flight)
    runs = {}
    for n in (1, args.threads):
        out = args.out / f"threads_{n}"
        t0 = time.perf_counter()
        conf = {"extraction_threads": n, "matching_threads": n}
        reconstruction.main(conf, images, out, overwrite=True)
        t1 = time.perf_counter()
        steps = yaml.safe_load((out / "report.yaml").read_text())["seconds"]
        dense = densify.main({"cell_m": args.cell, "num_threads": n}, out, images.image_dir,
                             overwrite=True)  # fmt: skip
        t2 = time.perf_counter()
        print(f"{n} thread(s): reconstruction {t1 - t0:.1f} s {steps}, densify {t2 - t1:.1f} s")
        sparse = b"".join((out / "sparse" / f).read_bytes() for f in SPARSE)
        runs[n] = (_tables(out / "database.db"), sparse, Path(dense).read_bytes())
    (a_db, a_sp, a_ply), (b_db, b_sp, b_ply) = runs[1], runs[args.threads]
    for t in TABLES:
        print(f"  {t:19s} equal: {a_db[t] == b_db[t]} ({len(a_db[t])} rows)")
    print(f"  {'sparse model':19s} equal: {a_sp == b_sp}")
    print(f"  {'dense.ply':19s} equal: {a_ply == b_ply}")


if __name__ == "__main__":
    main()
