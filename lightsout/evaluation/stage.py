"""The evaluation stage: gather every stage's outputs under ``data_root`` and write the report.

Inputs, all produced by the pipeline (``dvc.yaml`` declares each as a dependency):

- ``{data_root}/sites/<site>/flights/night``: night flights with truth (the twin's, or a real
  site's GNSS), and ``site.yaml`` (``source: real`` for a real site).
- ``{data_root}/loc/<site>/estimates.csv`` (+ ``labels/``, ``ablations/<name>/estimates.csv``).
- ``{data_root}/map/<site>/map/map``: the pruned semantic map; ``.../reconstruction/report.yaml``,
  ``.../reconstruction/evaluation.yaml`` (twin: dense cloud and cameras against the truth),
  ``.../map/fusion.yaml`` (its ``prune`` section, as ``prune_*``), ``.../map/evaluation.yaml``:
  map statistics, in the report's ``map`` section and ``metrics.json``.
- ``{data_root}/seg/{teacher,student}/metrics.json``: segmentation scores.
- ``{data_root}/track/<site>/``: the track stage: ``metrics.json`` (comparison of drift only /
  fixes only / fused / closed loop, consistency, closed-loop summary), ``yaw_study.csv`` (when the
  yaw study ran), ``trajectory.png`` and ``trajectory_closed_loop.png``.
- ``{data_root}/timings/*.json``: stage wall times.

A missing input names the stage that should have made it.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import pandas as pd
import yaml

from ..flight import read_flight
from ..semantic_map import read_map
from . import report

logger = logging.getLogger(__name__)

PRODUCER = {
    "sites": "twin (or ingest, for a real site)",
    "loc": "localize",
    "map": "reconstruct/fuse",
    "seg": "teacher/student",
    "track": "track",
    "timings": "any stage",
}


def _need(path: Path, data_root: Path) -> Path:
    if not path.exists():
        part = path.relative_to(data_root).parts[0]
        raise FileNotFoundError(
            f"{path} is missing: the '{PRODUCER.get(part, part)}' stage should have written it (run `dvc repro`)"
        )
    return path


def _site_source(site_dir: Path) -> str:
    """``real`` for a site the ingest stage wrote (``site.yaml`` says so), else ``twin``."""
    meta = site_dir / "site.yaml"
    return (_read_any(meta).get("source") or "twin") if meta.exists() else "twin"


def _read_any(path: Path) -> dict:
    return (
        json.loads(path.read_text())
        if path.suffix == ".json"
        else (yaml.safe_load(path.read_text()) or {})
    )


#: the map statistics the report gathers per site: (file under ``map/<site>``, the section
#: whose numbers it takes, prefixed with the section's name; None: the file's top level)
_MAP_STATS = (
    ("reconstruction/report.yaml", None),
    ("reconstruction/evaluation.yaml", None),  # twin only: dense cloud and cameras vs truth
    ("map/fusion.yaml", "prune"),  # the pruning's counts and kept fraction
    ("map/evaluation.yaml", None),
)


def evaluate_pipeline(
    conf: dict | None, sites: list[str], out_dir: str | Path, data_root: str | Path = "data"
) -> Path:
    """Build the report from the pipeline's outputs; returns ``out_dir``."""
    root = Path(data_root)
    results: dict[str, report.SiteResult] = {}
    for site in sites:
        loc = root / "loc" / site
        est = pd.read_csv(_need(loc / "estimates.csv", root), dtype={"frame_id": str})
        flight = read_flight(_need(root / "sites" / site / "flights" / "night", root))
        smap = read_map(_need(root / "map" / site / "map" / "map", root))
        ablations = {
            p.parent.name: pd.read_csv(p, dtype={"frame_id": str})
            for p in sorted((loc / "ablations").glob("*/estimates.csv"))
        }
        labels = loc / "segmentation" / "labels"
        results[site] = report.SiteResult(
            est, flight, smap, labels if labels.exists() else None, ablations
        )
    seg = {}
    for name, rel, key in (  # report name, the stage's metrics file, the entry in it
        ("teacher", "seg/teacher/metrics.json", "heldout"),
        ("student_day", "seg/student/metrics.json", "day"),
        ("student_night", "seg/student/metrics.json", "night"),
        ("pseudo_labels", "seg/student/metrics.json", "pseudo_labels"),
    ):
        p = _need(root / rel, root)
        m = json.loads(p.read_text())
        if key in m:
            seg[name] = m[key]
    extras: dict = {}
    map_rows = {}
    for site in sites:
        row = {}
        for rel, section in _MAP_STATS:
            p = root / "map" / site / rel
            if p.exists():
                d = _read_any(p)
                if section:
                    d = {f"{section}_{k}": v for k, v in (d.get(section) or {}).items()}
                row.update(
                    {
                        k: v
                        for k, v in d.items()
                        if isinstance(v, int | float) and not isinstance(v, bool)
                    }
                )
        map_rows[site] = row
    if any(map_rows.values()):
        extras["map"] = map_rows
    tracking = {site: read_tracking(root / "track" / site, root) for site in sites}
    timings = {
        json.loads(p.read_text())["stage"]: json.loads(p.read_text())["wall_s"]
        for p in sorted((root / "timings").glob("*.json"))
    }
    if timings:
        extras["timings"] = timings
    sources = {site: _site_source(root / "sites" / site) for site in sites}
    return report.main(conf, results, seg, extras, out_dir, tracking=tracking, sources=sources)


def read_tracking(track_dir: Path, data_root: Path) -> report.TrackingResult:
    """One site's track-stage outputs (``lightsout.tracking.fuse_track``) for the report.

    Raises:
        FileNotFoundError: no ``metrics.json`` (names the track stage).
        ValueError: a ``metrics.json`` without the comparison (the flight had no truth).
    """
    m = json.loads(_need(track_dir / "metrics.json", data_root).read_text())
    if not m.get("comparison"):
        raise ValueError(f"{track_dir}/metrics.json has no comparison: the flight needs truth")
    ys = track_dir / "yaw_study.csv"
    figures = {
        kind: track_dir / name
        for kind, name in (
            ("fused", "trajectory.png"),
            ("closed_loop", "trajectory_closed_loop.png"),
        )
        if (track_dir / name).exists()
    }
    return report.TrackingResult(
        comparison=pd.DataFrame(m["comparison"]),
        yaw_study=pd.read_csv(ys) if ys.exists() else None,
        figures=figures,
        closed_loop=m.get("closed_loop"),
        consistency=m.get("consistency"),
    )
