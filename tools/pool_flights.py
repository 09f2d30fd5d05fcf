"""Pool the per-frame errors of several ``tools/night_flights.py`` runs, and compare two of them.

Each OUT of ``tools/night_flights.py`` holds ``frames.csv`` (every frame's error per track) and
``flights.csv`` (each flight's figures). This prints, per site and for all sites together, the
flights whose closed loop meets the paper's 2.18 m, and each track's RMSE_2D / median, % of
frames under 2 m and over 5 m, pooled over every frame of every OUT given (session 30 pooled its
development and test sets so, docs/tracking.md "Session 30")::

    python tools/pool_flights.py N1 N2
    python tools/pool_flights.py N1_variant N2_variant --against N1 N2

``--against`` pairs each flight's closed loop with the same flight's in the other runs and
counts the flights better and worse by more than ``--margin`` metres.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

BAR_M = 2.18  # the paper's RMSE_2D
TRACKS = ("fixes_only", "fused", "closed_loop", "closed_loop_smoothed")


def _read(outs: list[Path], name: str) -> pd.DataFrame:
    return pd.concat([pd.read_csv(o / name, dtype={"seed": str}) for o in outs], ignore_index=True)


def _figures(e: np.ndarray) -> str:
    e = e[np.isfinite(e)]
    return (
        f"{np.sqrt(np.mean(e**2)):.2f} / {np.median(e):.2f}, {100 * np.mean(e < 2):.1f}% < 2 m, "
        f"{100 * np.mean(e > 5):.1f}% > 5 m ({len(e)} frames)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("outs", nargs="+", type=Path, help="tools/night_flights.py OUT folders")
    ap.add_argument("--against", nargs="+", type=Path, default=None, help="OUTs to pair with")
    ap.add_argument("--margin", type=float, default=0.1, help="metres that count as a change")
    args = ap.parse_args()
    frames, flights = _read(args.outs, "frames.csv"), _read(args.outs, "flights.csv")
    loops = flights[flights.track == "closed_loop"]
    for site in [*loops.site.unique(), None]:
        f = frames if site is None else frames[frames.site == site]
        loop = loops if site is None else loops[loops.site == site]
        print(f"{site or 'all'}: {len(loop)} flights, closed loop under {BAR_M} m on "
              f"{int((loop.rmse <= BAR_M).sum())}; per flight "
              + ", ".join(f"{r:.2f}" for r in loop.rmse))  # fmt: skip
        for t in TRACKS:
            print(f"    {t} {_figures(f[f.track == t].err_m.to_numpy(float))}")
    if args.against:
        base = _read(args.against, "flights.csv")
        base = base[base.track == "closed_loop"].set_index(["site", "seed"]).rmse
        d = loops.set_index(["site", "seed"]).rmse - base
        if d.isna().any():
            raise SystemExit(f"flights missing from --against: {d[d.isna()].index.tolist()}")
        for site in [*loops.site.unique(), None]:
            x = d if site is None else d[d.index.get_level_values(0) == site]
            print(f"paired {site or 'all'}: better by > {args.margin} m on "
                  f"{int((x < -args.margin).sum())}, worse on {int((x > args.margin).sum())} of "
                  f"{len(x)}; median change {x.median():+.3f} m")  # fmt: skip


if __name__ == "__main__":
    main()
