"""A/B timing of the fast localiser in one process, where the machine's drift between runs
(about +-5% here) cannot bias the comparison.

A variants module defines ``VARIANTS = {name: apply}``; ``apply()`` patches the library (for
example swaps in an older version of a function) and returns a function that undoes it. The
bench's synthetic paper-scale frames are made once; each round runs every variant over all
frames, three rounds in all. Prints each variant's median latency (and per round) and the largest
difference of its estimates from the first variant's. Example (docs/localization.md)::

    python tools/ab_localize.py tools/ab_variants_pool.py --frames 30
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time

import numpy as np

from lightsout.bench import localize as bench
from lightsout.geometry.camera import camera_preset
from lightsout.localization.search import Localizer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variants", help="a Python file defining VARIANTS")
    ap.add_argument("--rounds", type=int, default=3)
    bench.add_arguments(ap)
    args = ap.parse_args()
    spec = importlib.util.spec_from_file_location("ab_variants", args.variants)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    variants = mod.VARIANTS
    rng = np.random.default_rng(args.seed)
    scene, smap = bench.bench_scene(args.size_m, args.seed)
    frames = bench._frames(scene, camera_preset("h20t_thermal"), args.frames, args, rng)
    loc = Localizer(smap, bench._confusion(args.seed), {"search_radius_m": args.radius_m})
    loc.localize(frames[0][0])  # warm-up
    times = {n: [] for n in variants}
    xy = {n: [] for n in variants}
    for r in range(args.rounds):
        for name, apply in variants.items():
            undo = apply()
            try:
                for fr, _ in frames:
                    t0 = time.perf_counter()
                    res = loc.localize(fr)
                    times[name].append(1e3 * (time.perf_counter() - t0))
                    if r == 0:
                        xy[name].append(res.xy)
            finally:
                undo()
    first = next(iter(variants))
    n = len(frames)
    for name in variants:
        rounds = [float(np.median(times[name][i * n : (i + 1) * n])) for i in range(args.rounds)]
        diff = float(np.nanmax(np.abs(np.array(xy[name]) - np.array(xy[first]))))
        print(  # noqa: T201
            f"{name:16s} median {np.median(times[name]):6.1f} ms, per round "
            f"{', '.join(f'{x:.1f}' for x in rounds)}; max |xy - {first}| {diff:.2g} m"
        )


if __name__ == "__main__":
    sys.exit(main())
