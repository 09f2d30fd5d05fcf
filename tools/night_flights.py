"""The single-frame fixes, the fused and the closed-loop tracks on more night flights per site.

A pipeline run scores each site on one night flight (60 frames at the default scale), so each of
its closed-loop figures rests on one route and one draw of the prior's drift. This tool flies
``--seeds`` more night flights over each site of a run (``lightsout.twin.fly_night``: the same
world, night and camera, a new route, new onboard errors and frame noise), and runs on each what
the pipeline runs on its own: the ``localize`` stage (the run's student and map, params'
``localize.conf``; no ablations, no recording) and the ``track`` stage (params' ``track.conf``; no
yaw study, no recording). It writes

    OUT/<site>/night_<seed>/    the flight;  OUT/<site>/loc_<seed>/  fixes and class maps;
    OUT/<site>/track_<seed>/    the tracks;  OUT/flights.csv  one row per flight and track;
    OUT/frames.csv              each frame's error per track

and prints, per flight, RMSE_2D / median (m) and frames over 5 m of the prior, the single-frame
fixes, the fused and the closed-loop tracks, then per site the flights whose closed loop meets
the paper's 2.18 m, and the figures of all the site's frames pooled. ``--own`` adds the run's
own night flight (``data/track/<site>``) as seed ``own``. A flight whose tracks are already in
OUT is read back, not rerun (a new OUT reruns everything). To A/B the tracking on the same
flights and fixes, ``--flights-from`` an earlier OUT reads its flights and fixes from there and
writes only the tracks to OUT, with ``--track`` JSON overrides of ``track.conf`` (with ``--own``
the run's own flight is then tracked anew too). Examples (docs/tracking.md, "Session 29")::

    python tools/night_flights.py --data data --params params.yaml --out /tmp/nights \\
        --seeds 1 2 3 4 5 6 --own --sites pier vic city
    python tools/night_flights.py --data data --out /tmp/nights_gate --flights-from /tmp/nights \\
        --seeds 1 2 3 4 5 6 --own --track '{"filter": {"gate_prob": 0.99}}'
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from lightsout.config import merge_conf
from lightsout.flight import read_flight
from lightsout.localization import stage as loc_stage
from lightsout.tracking import fuse_track
from lightsout.tracking.metrics import position_errors
from lightsout.tracking.smooth import smoothed_track
from lightsout.twin import fly_night

#: the tracks compared, as ``comparison.csv`` names them
TRACKS = ("drift_only", "fixes_only", "fused", "closed_loop", "closed_loop_smoothed")
BAR_M = 2.18  # the paper's RMSE_2D


def _track_tables(track_dir: Path, fixes_csv: Path, flight) -> dict[str, pd.DataFrame]:
    """Each track's positions (``frame_id, x_m, y_m``) as the ``track`` stage scored them."""
    fixes = pd.read_csv(fixes_csv, dtype={"frame_id": str})
    fused = pd.read_csv(track_dir / "fused.csv", dtype={"frame_id": str})
    loop = pd.read_csv(track_dir / "closed_loop.csv", dtype={"frame_id": str})
    out = {
        "drift_only": flight.frames[["frame_id", "x_m", "y_m"]],
        "fixes_only": fixes[np.isfinite(fixes[["x_m", "y_m"]].to_numpy(float)).all(axis=1)],
        "fused": fused,
        "closed_loop": loop,
        "closed_loop_smoothed": smoothed_track(loop),  # as the stage smooths it
    }
    return out


def _one_flight(site: str, seed: str, flight_dir: Path, loc: Path, trk: Path) -> pd.DataFrame:
    """Per-frame errors of every track of one flight (long table)."""
    flight = read_flight(flight_dir)
    rows = []
    for name, tab in _track_tables(trk, loc / "estimates.csv", flight).items():
        e = position_errors(tab, flight.truth)
        rows.append(e.assign(site=site, seed=seed, track=name))
    return pd.concat(rows, ignore_index=True)


def _deep_update(base: dict, over: dict) -> dict:
    """``base`` with ``over``'s values, nested dicts merged (neither is modified)."""
    out = dict(base)
    for k, v in over.items():
        out[k] = (
            _deep_update(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        )
    return out


def _summary(e: np.ndarray) -> dict:
    """RMSE_2D, median and % over 5 m of the frames' errors; a missing position counts as a miss
    in the coverage, not in the error figures."""
    ok = e[np.isfinite(e)]
    if ok.size == 0:
        return {"rmse": np.nan, "median": np.nan, "gt5": np.nan, "cov": 0.0}
    return {
        "rmse": float(np.sqrt(np.mean(ok**2))),
        "median": float(np.median(ok)),
        "gt5": float(100 * np.mean(ok > 5.0)),
        "cov": ok.size / e.size,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5])
    ap.add_argument("--own", action="store_true", help="add the run's own night flight")
    ap.add_argument("--out", type=Path, required=True, help="folder for the flights and tracks")
    ap.add_argument(
        "--flights-from",
        type=Path,
        default=None,
        help="an earlier OUT whose flights and fixes to reuse (only tracks are made)",
    )
    ap.add_argument("--track", default="{}", help="JSON overrides of params' track.conf")
    args = ap.parse_args()
    params = yaml.safe_load(args.params.read_text())
    loc_conf = {**((params.get("localize") or {}).get("conf") or {}), "record": False}
    # the profile's overrides with --track's over them, merged once over the stage's defaults:
    # sections the defaults leave open (closed_loop.localize) take any key their own code knows
    track_conf = _deep_update((params.get("track") or {}).get("conf") or {}, json.loads(args.track))
    track_conf = merge_conf(
        merge_conf(fuse_track.default_conf, track_conf, "track"),
        {"write_rrd": False, "yaw_study": {"max_frames": 0}},
        "track",
    )
    d = args.data
    student = d / "seg" / "student" / "train" / "best.pt"
    confusion = d / "seg" / "student" / "confusion" / "confusion.json"
    frames = []
    for site in args.sites:
        map_dir = d / "map" / site / "map" / "map"
        runs = [(seed, args.flights_from) for seed in args.seeds]
        if args.own:
            runs.insert(0, ("own", None))
        for seed, src in runs:
            trk = args.out / site / f"track_{seed}"
            if seed == "own":
                night, loc = d / "sites" / site / "flights" / "night", d / "loc" / site
                if args.flights_from is None:
                    trk = d / "track" / site  # the run's own tracks
            else:
                night, loc = ((src or args.out) / site / f"{k}_{seed}" for k in ("night", "loc"))
            t0 = time.perf_counter()
            if not (trk / "comparison.csv").exists():
                if src is None and seed != "own":
                    if not (night / "frames.csv").exists():
                        fly_night(d / "sites" / site, night, seed, overwrite=True)
                    loc_stage.localize_flight(loc_conf, night, map_dir, student, confusion, loc)
                fuse_track.main(
                    track_conf,
                    loc / "estimates.csv",
                    night,
                    trk,
                    overwrite=True,
                    map_dir=map_dir,
                    labels_dir=loc / "segmentation" / "labels",
                    confusion_path=confusion,
                )
            f = _one_flight(site, str(seed), night, loc, trk)
            frames.append(f)
            s = {t: _summary(g.err_m.to_numpy(float)) for t, g in f.groupby("track")}
            cells = [f"{t} {s[t]['rmse']:.2f}/{s[t]['median']:.2f}" for t in TRACKS if t in s]
            print(f"{site} seed {seed} ({time.perf_counter() - t0:.0f} s): " + " | ".join(cells),
                  flush=True)  # fmt: skip
    allf = pd.concat(frames, ignore_index=True)
    args.out.mkdir(parents=True, exist_ok=True)
    allf.to_csv(args.out / "frames.csv", index=False)
    per = [
        {"site": k[0], "seed": k[1], "track": k[2], **_summary(g.err_m.to_numpy(float))}
        for k, g in allf.groupby(["site", "seed", "track"], sort=False)
    ]
    per = pd.DataFrame(per)
    per.to_csv(args.out / "flights.csv", index=False)
    print("\nper site: RMSE_2D / median (m), % of frames over 5 m, pooled over its flights")
    for site in args.sites:
        loop = per[(per.site == site) & (per.track == "closed_loop")]
        line = [
            f"{site}: {len(loop)} flights, closed loop under {BAR_M} m on "
            f"{int((loop.rmse <= BAR_M).sum())}, RMSE_2D per flight "
            + ", ".join(f"{r:.2f}" for r in loop.rmse)
        ]
        for t in TRACKS:
            g = allf[(allf.site == site) & (allf.track == t)]
            if len(g):
                s = _summary(g.err_m.to_numpy(float))
                line.append(f"  {t}: {s['rmse']:.2f} / {s['median']:.2f}, {s['gt5']:.1f}% > 5 m"
                            f" ({len(g)} frames, coverage {100 * s['cov']:.0f}%)")  # fmt: skip
        print("\n".join(line), flush=True)
    loop = per[per.track == "closed_loop"]
    print(f"all sites: {len(loop)} flights, closed loop under {BAR_M} m on "
          f"{int((loop.rmse <= BAR_M).sum())}")  # fmt: skip
    for t in TRACKS:
        s = _summary(allf[allf.track == t].err_m.to_numpy(float))
        print(f"  {t}: {s['rmse']:.2f} / {s['median']:.2f}, {s['gt5']:.1f}% > 5 m")


if __name__ == "__main__":
    main()
