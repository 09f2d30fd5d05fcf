"""Pipeline stage: fuse a night flight's semantic fixes with its onboard prior into one track.

``main(conf, fixes_csv, flight_dir, out_dir, overwrite=False, map_dir=None, labels_dir=None,
confusion_path=None) -> out_dir`` reads the fixes table (``lightsout.tracking.fuse.FIX_COLUMNS``)
and the flight (``frames.csv`` = drifting prior, and ``truth/poses.csv`` when present), runs
``fuse`` and writes, all or nothing::

    out_dir/fused.csv          one row per frame (FUSED_COLUMNS)
    out_dir/comparison.csv     drift_only / fixes_only / fused / fused_smoothed (and closed_loop,
                               closed_loop_fixes, closed_loop_smoothed) metrics (only with truth);
                               ``*_smoothed``: the filter's run smoothed after the flight
                               (``lightsout.tracking.smooth``), not what the aircraft knew in flight
    out_dir/metrics.json       resolved conf, decision counts, consistency verdict, comparison
    out_dir/trajectory.png     top-down plot (conf ``plot``)
    out_dir/track.rrd          rerun recording of the fused track (conf ``write_rrd``), and of the
                               closed loop's when it ran (``world/trajectory/{fused,closed_loop}``,
                               and static ``world/trajectory/closed_loop_smoothed``)

With ``closed_loop.enabled`` (needs ``map_dir``) it also localises the flight in closed loop
(``lightsout.tracking.closed_loop``: every search centred on the filter's prediction, radius from
its covariance), with the class maps of ``labels_dir`` (None = the flight's true labels) and the
confusion matrix ``confusion_path``, and writes ``closed_loop.csv`` and
``trajectory_closed_loop.png``; the comparison gains rows ``closed_loop`` (the filter's track) and
``closed_loop_fixes`` (the fixes its searches produced). With ``yaw_study.max_frames > 0`` it runs
``lightsout.tracking.yaw.yaw_injection_study`` on the first frames and writes ``yaw_study.csv``
and ``yaw_study_frames.csv``.

Config keys: ``filter`` (overrides of ``lightsout.tracking.filter.default_conf``), ``plot`` (bool),
``write_rrd`` (bool), ``threshold_m`` (error threshold of the metrics), ``consistency_prob``
(two-sided probability of the NIS interval), ``closed_loop`` (``closed_loop.default_conf``; its
``filter`` section is applied over this conf's ``filter``; ``enabled`` false by default here),
``yaw_study`` (``levels_deg``, ``max_frames``: 0 = off). Presets in ``confs``: ``position`` (2D
position only) and ``vio_bias`` (also the odometry heading offset and scale error, for systematic
drift).
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..config import jsonable, merge_conf
from ..flight import read_flight
from . import closed_loop as cl
from .filter import default_conf as filter_default_conf
from .fuse import check_fixes, consistency, fuse
from .metrics import compare_tracks, track_rows
from .smooth import smoothed_track

logger = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "filter": dict(filter_default_conf),
    "plot": True,
    "write_rrd": False,
    "threshold_m": 5.0,
    "consistency_prob": 0.99,
    "closed_loop": {**cl.default_conf, "enabled": False, "filter": {}},
    "yaw_study": {"levels_deg": [0.0, 1.0, 2.0, 4.0], "max_frames": 0},
}

confs: dict[str, dict[str, Any]] = {
    "position": {},
    "vio_bias": {"filter": {"vio_bias_states": True}},
    "vio_drift": {"filter": {"vio_drift_states": True}},
}


def read_fixes(path: Path) -> pd.DataFrame:
    """Read a fixes CSV (``frame_id`` kept as a string) and validate it."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"fixes table {path} does not exist")
    return check_fixes(pd.read_csv(path, dtype={"frame_id": str, "status": str}), where=str(path))


def main(
    conf: Mapping[str, Any] | None,
    fixes_csv: Path,
    flight_dir: Path,
    out_dir: Path,
    overwrite: bool = False,
    map_dir: Path | None = None,
    labels_dir: Path | None = None,
    confusion_path: Path | None = None,
) -> Path:
    """Run the fusion stage (see the module docstring).

    Args:
        conf: overrides of ``default_conf`` (or a ``confs`` preset).
        fixes_csv: the localiser's per-frame fixes.
        flight_dir: the night flight folder.
        out_dir: the stage's output folder (owned by the stage: replaced whole with ``overwrite``).
        overwrite: replace an existing ``out_dir``.
        map_dir: the semantic map folder (``map.yaml`` + ``map.ply``), for the closed loop and the
            yaw study.
        labels_dir: class maps ``<frame_id>.png`` of the night frames (None = the flight's truth).
        confusion_path: the student's ``confusion.json`` (None = identity).

    Returns:
        ``out_dir``.

    Raises:
        ValueError: closed loop or yaw study requested without ``map_dir``.
    """
    conf = merge_conf(default_conf, conf, "tracking")
    out_dir = Path(out_dir)
    if out_dir.exists() and not overwrite:
        raise FileExistsError(f"{out_dir} exists; pass overwrite=True to replace it")
    wants_map = conf["closed_loop"]["enabled"] or conf["yaw_study"]["max_frames"] > 0
    if wants_map and map_dir is None:
        raise ValueError(
            "tracking: closed_loop.enabled / yaw_study.max_frames need map_dir (the semantic map)"
        )
    logger.info("tracking conf: %s", json.dumps(conf, sort_keys=True))
    flight = read_flight(flight_dir)
    if flight.kind != "night":
        logger.warning("%s: flight kind is %r, not 'night'", flight_dir, flight.kind)
    fixes = read_fixes(fixes_csv)
    prior = flight.frames
    fused = fuse(fixes, prior, conf["filter"])
    metrics: dict[str, Any] = {
        "flight": flight.name,
        "conf": conf,
        "n_frames": len(fused),
        "n_fix_rows": len(fixes),
        "fix_status_counts": fixes.status.value_counts().to_dict(),
        "decision_counts": fused.attrs["counts"],
        "dead_reckoning_frames": int((fused.track_status == "dead_reckoning").sum()),
        "max_search_radius_m": float(fused.search_radius_m.max()),
    }
    truth = flight.truth
    comparison = None
    if truth is not None:
        comparison = pd.concat([
            compare_tracks(prior, fixes, fused, truth, conf["threshold_m"]),
            track_rows({"fused_smoothed": smoothed_track(fused)}, truth, conf["threshold_m"]),
        ], ignore_index=True)  # fmt: skip
        metrics["comparison"] = comparison.to_dict("records")
    metrics["consistency"] = consistency(fused, truth, prob=conf["consistency_prob"])
    closed = yaw_summary = yaw_frames = None
    if wants_map:
        closed, yaw_summary, yaw_frames = _closed_loop_and_yaw(
            conf, flight, map_dir, labels_dir, confusion_path
        )
    if closed is not None:
        metrics["closed_loop"] = {
            "decision_counts": closed.attrs["counts"],
            "dead_reckoning_frames": int((closed.track_status == "dead_reckoning").sum()),
            "search_radius_m": {
                "min": float(closed.search_radius_m.min()),
                "median": float(closed.search_radius_m.median()),
                "max": float(closed.search_radius_m.max()),
            },
            "localize_ms_median": float(closed.localize_ms.median()),
            "fix_status_counts": closed.fix_status.value_counts().to_dict(),
        }
        if truth is not None:
            rows = track_rows({
                "closed_loop": closed,
                "closed_loop_fixes": _finite(cl.fixes_table(closed)),
                "closed_loop_smoothed": smoothed_track(closed),
            }, truth, conf["threshold_m"])  # fmt: skip
            comparison = pd.concat([comparison, rows], ignore_index=True)
            metrics["comparison"] = comparison.to_dict("records")
    if yaw_summary is not None:
        metrics["yaw_study"] = yaw_summary.to_dict("records")

    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    fused.to_csv(tmp / "fused.csv", index=False, float_format="%.6f")
    if comparison is not None:
        comparison.to_csv(tmp / "comparison.csv", index=False, float_format="%.4f")
    (tmp / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=2, sort_keys=True))
    if closed is not None:
        closed.to_csv(tmp / "closed_loop.csv", index=False, float_format="%.6f")
    if yaw_summary is not None:
        yaw_summary.to_csv(tmp / "yaw_study.csv", index=False, float_format="%.4f")
        yaw_frames.to_csv(tmp / "yaw_study_frames.csv", index=False, float_format="%.4f")
    if conf["plot"]:
        from .plots import plot_trajectory

        plot_trajectory(
            tmp / "trajectory.png", fused, prior, fixes, truth, title=f"{flight.name}: fused track"
        )
        if closed is not None:
            plot_trajectory(
                tmp / "trajectory_closed_loop.png",
                closed,
                prior,
                cl.fixes_table(closed),
                truth,
                title=f"{flight.name}: closed loop (search centred on the filter)",
                track_label="closed loop",
            )
    if conf["write_rrd"]:
        from ..recording import open_recording
        from .plots import CLOSED_LOOP_ENTITY, log_fused_track, log_smoothed_track

        # the shared layout: class table at "/", "world" = site ENU (x east, y north, z up)
        rec = open_recording(f"lightsout-tracking-{flight.name}", tmp / "track.rrd")
        z = prior.z_m.to_numpy(float)
        log_fused_track(rec, fused, z, prior, truth)
        if closed is not None:
            log_fused_track(
                rec,
                closed,
                z[: len(closed)],
                entity=CLOSED_LOOP_ENTITY,
                search_square=True,
                line_colour=(0, 190, 110),
            )
            log_smoothed_track(rec, closed, z[: len(closed)])
        rec.flush()
        rec.disconnect()
    if out_dir.exists():
        shutil.rmtree(out_dir)
    tmp.replace(out_dir)
    if comparison is not None:
        logger.info(
            "comparison on %s:\n%s", flight.name, comparison.round(2).to_string(index=False)
        )
    return out_dir


def _finite(fixes: pd.DataFrame) -> pd.DataFrame:
    return fixes[np.isfinite(fixes[["x_m", "y_m"]].to_numpy(float)).all(axis=1)]


def _closed_loop_and_yaw(
    conf: Mapping[str, Any],
    flight,
    map_dir: Path,
    labels_dir: Path | None,
    confusion_path: Path | None,
) -> tuple[pd.DataFrame | None, pd.DataFrame | None, pd.DataFrame | None]:
    """Build the localiser and frames once; run the closed loop and the yaw study as configured."""
    from ..localization import search
    from ..localization.localize import frame_inputs, load_confusion
    from ..semantic_map import read_map
    from .yaw import yaw_injection_study

    c = conf["closed_loop"]
    smap = read_map(map_dir)
    loc = search.Localizer(smap, load_confusion(confusion_path), c["localize"])
    frames = frame_inputs(flight, "thermal", Path(labels_dir) if labels_dir is not None else None)
    closed = ys = yf = None
    if c["enabled"]:
        # the stage's filter conf, then the closed loop's own overrides of it
        cconf = {**c, "filter": merge_conf(conf["filter"], c["filter"], "tracking.closed_loop")}
        closed = cl.run_closed_loop(loc, frames, flight.frames, cconf)
    ns = int(conf["yaw_study"]["max_frames"])
    if ns > 0:
        if flight.truth is None:
            raise ValueError(f"{flight.root}: the yaw study needs the flight's truth")
        tr = flight.truth.astype({"frame_id": str}).set_index("frame_id")
        sub = frames[:ns]
        txy = tr.loc[[f.frame_id for f in sub], ["x_m", "y_m"]].to_numpy(float)
        ys, yf = yaw_injection_study(
            loc, sub, txy, [float(v) for v in conf["yaw_study"]["levels_deg"]], c["yaw"]
        )
        logger.info("yaw study on %s:\n%s", flight.name, ys.round(2).to_string(index=False))
    return closed, ys, yf


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--fixes", type=Path, required=True, help="fixes CSV from the localiser")
    parser.add_argument("--flight", type=Path, required=True, help="night flight folder")
    parser.add_argument("--out", type=Path, required=True, help="output folder of the stage")
    parser.add_argument("--preset", choices=sorted(confs), default="position", help="filter preset")
    parser.add_argument("--rrd", action="store_true", help="also write a rerun recording")
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--map", type=Path, default=None, help="semantic map folder (closed loop)")
    parser.add_argument(
        "--labels", type=Path, default=None, help="class maps of the night frames (default: truth)"
    )
    parser.add_argument("--confusion", type=Path, default=None, help="confusion.json")
    parser.add_argument(
        "--closed-loop", action="store_true", help="also localise in closed loop (needs --map)"
    )
    parser.add_argument("--yaw", action="store_true", help="closed loop with the yaw search")
    parser.add_argument(
        "--yaw-study-frames",
        type=int,
        default=0,
        help="frames of the yaw-injection study (0 = off)",
    )


def run(args: argparse.Namespace) -> int:
    conf = merge_conf(default_conf, confs[args.preset], "tracking")
    conf["write_rrd"] = bool(args.rrd)
    conf["closed_loop"]["enabled"] = bool(args.closed_loop)
    conf["closed_loop"]["yaw"]["enabled"] = bool(args.yaw)
    conf["yaw_study"]["max_frames"] = int(args.yaw_study_frames)
    main(
        conf,
        args.fixes,
        args.flight,
        args.out,
        overwrite=args.overwrite,
        map_dir=args.map,
        labels_dir=args.labels,
        confusion_path=args.confusion,
    )
    return 0


if __name__ == "__main__":
    from .. import setup_logging

    setup_logging()
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    raise SystemExit(run(p.parse_args()))
