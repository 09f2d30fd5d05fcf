"""The evaluation report: the paper's tables reproduced on the twin, figures, and DVC metrics.

``main(conf, inputs, out_dir) -> Path`` writes into ``out_dir``:

- ``report.md``: Table II (raw and bias-corrected, gated), Table III, the ablations, the
  segmentation tables, the map summary, each beside the paper's figures, and the tracking section
  (beyond the paper, ``tracking_section``): per site drift only / fixes only (the paper) / fused /
  closed loop side by side, the yaw-injection study and the trajectory plots.
- ``metrics.json``: the headline numbers for ``dvc metrics show`` (``tracking``: per site and track
  RMSE_2D, median, % > 5 m, longest excursion; ``yaw_study``: per site and injected level).
- ``plots/``: ``errors/<site>.csv`` (per-frame error and edge count, for ``dvc plots``),
  ``trajectory_<site>.png`` (trajectory on the semantic map coloured by error),
  ``error_vs_edges.png`` and ``triplets_<site>.png`` (thermal / segmentation / map at truth),
  ``track_fused_<site>.png`` and ``track_closed_loop_<site>.png`` (the track stage's plots).
- ``trajectories/<site>_{estimate,truth,prior}.tum``: TUM files (``evo_ape tum truth est``).
- ``report.rrd``: every site's per-frame errors and trajectories (``lightsout.evaluation.recording``).
"""

from __future__ import annotations

import json
import logging
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ..config import jsonable, merge_conf  # noqa: E402
from ..flight import Flight  # noqa: E402
from ..semantic_map import SemanticMap  # noqa: E402
from ..taxonomy import CLASSES, colorize, palette  # noqa: E402
from .metrics import accuracy_row, edge_bins_table, join_truth, table_two  # noqa: E402
from .recording import record_report  # noqa: E402

logger = logging.getLogger(__name__)

default_conf = {
    "gates": [8000, 10000],  # the paper's edge-count thresholds (at 512x512)
    "our_gates": [4000],  # ours, reported beside
    "gate_reference_pixels": 512 * 512,  # gates scale with the frame's pixel count
    "edge_bins": 5,
    "triplets": 3,  # best and worst frames shown per site
}

#: The paper's Table II (bias-corrected), for side-by-side comparison.
PAPER_TABLE2 = pd.DataFrame(
    [
        ("City Park", 402, 1.151, 1.526, 2.126, 1.499, 2.162, 70, 5),
        ("Vic Park", 482, 1.472, 1.779, 2.589, 1.815, 2.666, 56, 8),
        ("Pier", 489, 1.265, 1.020, 1.831, 1.334, 1.884, 55, 6),
        ("Total", 1373, 1.305, 1.435, 2.184, 1.519, 2.299, 68, 6),
        ("Total (gated 8000, 90%)", 1247, 1.216, 1.357, 2.053, 1.493, 2.186, 70, 5),
        ("Total (gated 10000, 70%)", 1102, 1.171, 1.309, 1.979, 1.465, 2.141, 72, 5),
    ],
    columns=[
        "site",
        "frames",
        "rmse_x",
        "rmse_y",
        "rmse_2d",
        "median_2d",
        "p75_2d",
        "pct_lt_2m",
        "pct_gt_5m",
    ],
)
#: The paper's Table III (segmentation IoU %, RGB teacher and thermal student).
PAPER_IOU = {
    "teacher": {
        "building": 85.9,
        "impervious": 73.0,
        "pervious": 85.4,
        "tree": 83.2,
        "low_vegetation": 84.2,
        "water": 84.1,
        "vehicle": 85.6,
        "mean": 83.1,
    },
    "student": {
        "building": 57.9,
        "impervious": 68.2,
        "pervious": 45.3,
        "tree": 77.6,
        "low_vegetation": 66.7,
        "water": 61.2,
        "vehicle": 31.3,
        "mean": 58.3,
    },
}


@dataclass
class SiteResult:
    """What the report needs from one night flight."""

    estimates: pd.DataFrame  # frame_id, status, x_m, y_m, edge_count, ...
    flight: Flight
    semantic_map: SemanticMap | None = None
    labels_dir: Path | None = None  # per-frame class maps <frame_id>.png used by the localiser
    ablations: dict[str, pd.DataFrame] = field(default_factory=dict)  # name -> estimates


@dataclass
class TrackingResult:
    """What the report needs from one site's track stage (``lightsout.tracking.fuse_track``)."""

    comparison: pd.DataFrame  # comparison.csv: track, rmse_2d_m, median_2d_m, pct_gt_5m, ...
    yaw_study: pd.DataFrame | None = None  # yaw_study.csv (YAW_STUDY_COLUMNS), None = not run
    figures: dict[str, Path] = field(default_factory=dict)  # "fused" / "closed_loop" -> PNG
    closed_loop: dict | None = None  # metrics.json "closed_loop" (decisions, radii), None = off
    consistency: dict | None = None  # metrics.json "consistency" of the batch fusion


#: Tracks of the tracking table, in column order, with their labels.
TRACK_LABELS = {
    "drift_only": "drift only (onboard prior)",
    "fixes_only": "fixes only (the paper, open loop)",
    "fused": "fused (filter over the open-loop fixes)",
    "closed_loop": "closed loop (filter; search centred on it)",
    "closed_loop_fixes": "closed-loop fixes",
    "closed_loop_smoothed": "closed loop smoothed after the flight (RTS; not known in flight)",
}
#: Headline metrics of a track: column of comparison.csv -> row label.
TRACK_METRICS = {
    "rmse_2d_m": "RMSE_2D (m)",
    "median_2d_m": "median (m)",
    "pct_gt_5m": "% > 5 m",
    "longest_excursion": "longest excursion > 5 m (frames / m of track)",
    "coverage": "coverage",
}


def finite_or_nan(v) -> float:
    """A float, NaN for None or a non-finite value."""
    return float(v) if v is not None and np.isfinite(float(v)) else float("nan")


def cell(v, digits: int = 2) -> str:
    """A number for a report cell; "n/a" when there is none (e.g. no frame had a position)."""
    v = finite_or_nan(v)
    return "n/a" if not np.isfinite(v) else f"{v:.{digits}f}"


def tracking_section(
    tracking: Mapping[str, TrackingResult], out_dir: Path
) -> tuple[list[str], dict, dict, list[str]]:
    """The tracking section of the report (beyond the paper).

    Per site, one table with the tracks of ``TRACK_LABELS`` side by side (rows ``TRACK_METRICS``),
    a line on the closed loop's decisions and search radii, the yaw-injection study (per injected
    level: translation-only against yaw-search position error, the remaining yaw error and the
    measured cost factor = median time per frame with the yaw search / translation only), and the
    track stage's trajectory plots, copied to ``out_dir/plots/track_<kind>_<site>.png`` and
    embedded.

    Args:
        tracking: site -> ``TrackingResult``.
        out_dir: the report folder (its ``plots/`` receives the figures).

    Returns:
        (markdown lines, ``tracking`` metrics {site: {track: {metric: value}}}, ``yaw_study``
        metrics {site: {"<level>deg": {...}}}, names of the figures embedded).
    """
    lines = [
        "## Tracking: fixes fused with the drifting onboard prior (beyond the paper)",
        "",
        "Errors against the truth over every frame of the night flight (a track without a position "
        "at a frame counts in `coverage`, not in the errors). *drift only*: the onboard VIO-like "
        "prior; *fixes only*: the localiser's single-frame fixes, each searched about the prior "
        "(the paper); *fused*: the Kalman filter over those fixes; *closed loop*: every search "
        "centred on the filter's prediction and sized by its covariance; *smoothed after the "
        "flight*: the closed loop's filter run smoothed backwards (Rauch-Tung-Striebel), so that "
        "each frame also uses the later fixes: a post-flight trajectory, not what the aircraft "
        "knew in flight (`docs/tracking.md`).",
        "",
    ]
    summary = []
    for site, tr in tracking.items():
        comp = tr.comparison.set_index("track")
        summary.append(
            {"site": site}
            | {
                label: f"{cell(comp.rmse_2d_m[t])} / {cell(comp.median_2d_m[t])}"
                if t in comp.index
                else "not run"
                for t, label in TRACK_LABELS.items()
            }
        )
    lines += [
        "All sites, RMSE_2D / median (m):",
        "",
        pd.DataFrame(summary).to_markdown(index=False, disable_numparse=True),
        "",
    ]
    metrics: dict = {}
    yaw_metrics: dict = {}
    figures: list[str] = []
    for site, tr in tracking.items():
        comp = tr.comparison.set_index("track")
        tracks = [t for t in TRACK_LABELS if t in comp.index]
        table = {"metric": list(TRACK_METRICS.values())}
        metrics[site] = {}
        for t in tracks:
            r = comp.loc[t]
            frames, metres = (
                finite_or_nan(r.get("longest_excursion_frames")),
                finite_or_nan(r.get("longest_excursion_m")),
            )
            table[TRACK_LABELS[t]] = [
                cell(r.get("rmse_2d_m")),
                cell(r.get("median_2d_m")),
                cell(r.get("pct_gt_5m"), 1),
                f"{cell(frames, 0)} / {cell(metres, 1)}",
                cell(r.get("coverage")),
            ]
            metrics[site][t] = {
                k: finite_or_nan(r.get(k))
                for k in (
                    "rmse_2d_m",
                    "median_2d_m",
                    "pct_gt_5m",
                    "longest_excursion_frames",
                    "longest_excursion_m",
                    "coverage",
                )
            }
        lines += [
            f"### {site}",
            "",
            pd.DataFrame(table).to_markdown(index=False, disable_numparse=True),
            "",
        ]
        if tr.closed_loop:
            cl = tr.closed_loop
            rad = cl.get("search_radius_m", {})
            dec = ", ".join(f"{k} {v}" for k, v in cl.get("decision_counts", {}).items() if v)
            lines += [
                f"Closed loop: filter decisions {dec}; search radius "
                f"{finite_or_nan(rad.get('min')):.1f} / {finite_or_nan(rad.get('median')):.1f} / "
                f"{finite_or_nan(rad.get('max')):.1f} m (min / median / max); "
                f"{cl.get('dead_reckoning_frames', 0)} frames in dead reckoning.",
                "",
            ]
        else:
            lines += ["Closed loop: not run (`track.conf.closed_loop.enabled` is false).", ""]
        if tr.consistency:
            c = tr.consistency
            lines += [f"Filter consistency (fused): {c.get('verdict')} ({c.get('reason')}).", ""]
        if tr.yaw_study is not None and len(tr.yaw_study):
            ys = tr.yaw_study
            rows = []
            yaw_metrics[site] = {}
            for lv, g in ys.groupby("yaw_error_deg", sort=True):
                g = g.set_index("search")
                if not {"translation", "yaw"} <= set(g.index):
                    raise ValueError(f"{site}: yaw study level {lv} lacks a translation/yaw row")
                tr_, yw = g.loc["translation"], g.loc["yaw"]
                cost = finite_or_nan(yw.time_ms_median) / finite_or_nan(tr_.time_ms_median)
                rows.append(
                    {
                        "injected yaw (deg)": f"{lv:g}",
                        "frames (ok: translation / yaw)": f"{int(yw.n_frames)} "
                        f"({int(tr_.n_ok)} / {int(yw.n_ok)})",
                        "translation only: RMSE_2D / median (m)": f"{cell(tr_.rmse_2d_m)} / "
                        f"{cell(tr_.median_2d_m)}",
                        "translation only: % > 5 m": cell(tr_.pct_gt_5m, 1),
                        "yaw search: RMSE_2D / median (m)": f"{cell(yw.rmse_2d_m)} / "
                        f"{cell(yw.median_2d_m)}",
                        "yaw search: % > 5 m": cell(yw.pct_gt_5m, 1),
                        "remaining yaw error, median (deg)": cell(yw.yaw_residual_median_deg),
                        "cost factor (x)": cell(cost, 1),
                    }
                )
                yaw_metrics[site][f"{lv:g}deg"] = {
                    "translation_rmse_2d_m": finite_or_nan(tr_.rmse_2d_m),
                    "translation_median_2d_m": finite_or_nan(tr_.median_2d_m),
                    "yaw_rmse_2d_m": finite_or_nan(yw.rmse_2d_m),
                    "yaw_median_2d_m": finite_or_nan(yw.median_2d_m),
                    "yaw_residual_median_deg": finite_or_nan(yw.yaw_residual_median_deg),
                    "cost_factor": cost,
                }
            lines += [
                "Yaw-injection study (a yaw error of +-level, alternating, injected into each "
                "frame's attitude; every frame searched about its own prior, translation only "
                "and with the joint yaw search; cost factor = median time per frame, yaw search "
                "over translation only):",
                "",
                pd.DataFrame(rows).to_markdown(index=False, disable_numparse=True),
                "",
            ]
        else:
            lines += ["Yaw-injection study: not run (`track.conf.yaw_study.max_frames` is 0).", ""]
        for kind, png in tr.figures.items():
            name = f"track_{kind}_{site}.png"
            shutil.copyfile(png, out_dir / "plots" / name)
            figures.append(name)
            lines += [f"![{site}: {kind} track](plots/{name})", ""]
    return lines, metrics, yaw_metrics, figures


def _fmt_table(df: pd.DataFrame, digits: int = 3) -> str:
    return df.to_markdown(index=False, floatfmt=f".{digits}f")


def write_tum(path: Path, times: np.ndarray, xyz: np.ndarray) -> Path:
    """TUM trajectory (``t x y z qx qy qz qw``) with identity orientation (positions are evaluated)."""
    ok = np.all(np.isfinite(xyz), axis=1)
    rows = np.column_stack([times[ok], xyz[ok], np.zeros((ok.sum(), 3)), np.ones(ok.sum())])
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, fmt="%.6f")
    return path


def evo_ape_rmse(truth_tum: Path, estimate_tum: Path) -> float | None:
    """evo's absolute trajectory error (translation RMSE, frames matched by timestamp), computed by
    the evo package itself as an independent check of our RMSE; None if evo is not installed or a
    file holds no pose."""
    try:
        from evo.core import metrics as evo_metrics
        from evo.core import sync
        from evo.tools import file_interface
    except ImportError:
        return None
    if min(np.loadtxt(p, ndmin=2).shape[0] for p in (truth_tum, estimate_tum)) == 0:
        return None
    ref = file_interface.read_tum_trajectory_file(str(truth_tum))
    est = file_interface.read_tum_trajectory_file(str(estimate_tum))
    ref, est = sync.associate_trajectories(ref, est, max_diff=1e-3)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return float(ape.get_statistic(evo_metrics.StatisticsType.rmse))


def project_map(
    smap: SemanticMap, camera, R_world_from_cam: np.ndarray, centre: np.ndarray, radius_px: int = 1
) -> np.ndarray:
    """Class image of the map seen from a pose (z-buffered splats); 255 where no point lands."""
    X = (smap.xyz - centre) @ R_world_from_cam
    uv, valid = camera.project(X)
    order = np.argsort(-X[valid, 2])  # far first, near points overwrite
    px = np.round(uv[valid][order]).astype(int)
    cls = smap.cls[valid][order]
    img = np.full((camera.height, camera.width), 255, np.uint8)
    for dy in range(-radius_px, radius_px + 1):
        for dx in range(-radius_px, radius_px + 1):
            u, v = px[:, 0] + dx, px[:, 1] + dy
            ok = (u >= 0) & (u < camera.width) & (v >= 0) & (v < camera.height)
            img[v[ok], u[ok]] = cls[ok]
    return img


def _trajectory_figure(
    path: Path, site: str, joined: pd.DataFrame, smap: SemanticMap | None
) -> None:
    fig, ax = plt.subplots(figsize=(7, 7))
    if smap is not None and len(smap):
        sel = np.random.default_rng(0).choice(len(smap), min(len(smap), 200_000), replace=False)
        ax.scatter(
            smap.xyz[sel, 0],
            smap.xyz[sel, 1],
            c=palette()[smap.cls[sel]] / 255.0,
            s=0.2,
            linewidths=0,
        )
    ax.plot(joined.x_true, joined.y_true, "-", color="white", lw=3, alpha=0.7)
    ax.plot(joined.x_true, joined.y_true, "-", color="k", lw=0.8, label="truth (RTK)")
    e = joined.err_2d.to_numpy()
    for lo, hi, colour, name in (
        (0, 2, "#1a9850", "0-2 m"),
        (2, 5, "#fdae61", "2-5 m"),
        (5, np.inf, "#d73027", "> 5 m"),
    ):
        s = (e >= lo) & (e < hi)
        ax.scatter(
            joined.x_m[s],
            joined.y_m[s],
            c=colour,
            s=14,
            edgecolors="k",
            linewidths=0.3,
            label=f"estimate {name}",
            zorder=3,
        )
    ax.set_aspect("equal")
    ax.set_title(f"{site}: night trajectory on the semantic map, coloured by error")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _triplets_figure(path: Path, site: str, res: SiteResult, joined: pd.DataFrame, n: int) -> None:
    if res.semantic_map is None or res.labels_dir is None:
        return
    ok = joined[np.isfinite(joined.err_2d)].sort_values("err_2d")
    picks = [("best", r) for _, r in ok.head(n).iterrows()] + [
        ("worst", r) for _, r in ok.tail(n).iloc[::-1].iterrows()
    ]
    if not picks:
        return
    cam = res.flight.cameras["thermal"]
    R, C = res.flight.camera_pose("thermal", res.flight.truth)
    index = {fid: i for i, fid in enumerate(res.flight.truth.frame_id)}
    fig, axes = plt.subplots(len(picks), 3, figsize=(9, 2.4 * len(picks)))
    axes = np.atleast_2d(axes)
    for row, (kind, r) in enumerate(picks):
        fid = str(r.frame_id)
        img = cv2.imread(str(res.flight.image_path("thermal", fid)), cv2.IMREAD_GRAYSCALE)
        lab = cv2.imread(str(res.labels_dir / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
        i = index[fid]
        proj = project_map(res.semantic_map, cam, R[i], C[i])
        for ax, im, title in zip(
            axes[row], (img, lab, proj), ("thermal", "segmentation", "map at truth"), strict=True
        ):
            ax.imshow(im if im is img else colorize(im), cmap="gray" if im is img else None)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(
                f"{kind} {fid}: {title}" + (f" ({r.err_2d:.2f} m)" if title == "thermal" else ""),
                fontsize=7,
            )
    fig.suptitle(f"{site}: best and worst frames (map reprojected at the true pose)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(
    conf: dict | None,
    sites: Mapping[str, SiteResult],
    segmentation: Mapping[str, dict],
    extras: Mapping[str, dict],
    out_dir: str | Path,
    tracking: Mapping[str, TrackingResult] | None = None,
    sources: Mapping[str, str] | None = None,
) -> Path:
    """Write the report (see module docstring).

    Args:
        conf: overrides of ``default_conf``.
        sites: site name -> ``SiteResult``.
        segmentation: name (``teacher``, ``student_day``, ``student_night``, ``pseudo_labels``: the
            teacher's labels of the aligned day pairs, which the student learns from) -> metrics dict with
            ``per_class`` {class: {precision, recall, f1, iou}} and ``mean`` {...} (values in [0, 1]).
        extras: free-form sections (``map``, ``tracking``, ``timings``, ...) -> dict, reported as tables
            and merged into metrics.json.
        out_dir: output folder (rewritten whole).
        tracking: site -> ``TrackingResult`` (the track stage's outputs), reported by
            ``tracking_section``; None or empty = no tracking section.
        sources: site -> ``twin`` or ``real`` (a site ingested from DJI folders, whose truth is
            the aircraft's GNSS); None = every site is a twin site.
    """
    c = merge_conf(default_conf, conf, "evaluate")
    out = Path(out_dir)
    (out / "plots" / "errors").mkdir(parents=True, exist_ok=True)
    joined = {}
    metrics: dict = {"localisation": {}, "segmentation": {}}
    for name, res in sites.items():
        j = join_truth(res.estimates, res.flight.truth)
        joined[name] = j
        pix = res.flight.cameras["thermal"].width * res.flight.cameras["thermal"].height
        j["edge_count_512"] = (
            j.get("edge_count", pd.Series(np.nan, index=j.index)) * c["gate_reference_pixels"] / pix
        )
        j[["frame_id", "err_2d", "edge_count"] + [k for k in ("status",) if k in j]].to_csv(
            out / "plots" / "errors" / f"{name}.csv", index=False
        )
        t = res.flight.truth
        tt = t.time_s.to_numpy()
        write_tum(
            out / "trajectories" / f"{name}_truth.tum", tt, t[["x_m", "y_m", "z_m"]].to_numpy()
        )
        est_t = t.set_index("frame_id").loc[j.frame_id.astype(str), "time_s"].to_numpy()
        write_tum(
            out / "trajectories" / f"{name}_estimate.tum",
            est_t,
            np.column_stack(
                [j.x_m, j.y_m, t.set_index("frame_id").loc[j.frame_id.astype(str), "z_m"]]
            ),
        )
        write_tum(
            out / "trajectories" / f"{name}_prior.tum",
            tt,
            res.flight.frames[["x_m", "y_m", "height_m"]].to_numpy(),
        )
        _trajectory_figure(out / "plots" / f"trajectory_{name}.png", name, j, res.semantic_map)
        _triplets_figure(out / "plots" / f"triplets_{name}.png", name, res, j, int(c["triplets"]))
        raw = accuracy_row(j[["err_x", "err_y"]].to_numpy())
        statuses = j["status"].value_counts().to_dict() if "status" in j else {}
        metrics["localisation"][name] = {
            "rmse_2d": raw["rmse_2d"],
            "median_2d": raw["median_2d"],
            "pct_lt_2m": raw["pct_lt_2m"],
            "pct_gt_5m": raw["pct_gt_5m"],
            "frames": raw["frames"],
            "statuses": {str(k): int(v) for k, v in statuses.items()},
            # the estimate's TUM file carries the true height, so evo's 3D error is the 2D error
            "evo_ape_rmse": evo_ape_rmse(
                out / "trajectories" / f"{name}_truth.tum",
                out / "trajectories" / f"{name}_estimate.tum",
            ),
        }

    # Table II, raw and bias-corrected; gates in 512x512-equivalent edge pixels
    for_gates = {k: v.assign(edge_count=v["edge_count_512"]) for k, v in joined.items()}
    gates = [*c["gates"], *c["our_gates"]]
    t2_corr = table_two(for_gates, gates=gates, corrected=True)
    t2_raw = table_two(for_gates, gates=gates, corrected=False)
    real = sorted(k for k, v in (sources or {}).items() if v == "real")
    twin = [k for k in sites if k not in real]
    title = "on the digital twin" if not real else "on the twin and on real sites"
    lines = [f"# lightsout {title}: the paper's evaluation, reproduced", ""]
    lines += [
        "Every number below was produced by `dvc repro`; rerun it to regenerate this file.",
        "",
    ]
    if real:
        metrics["sources"] = {k: ("real" if k in real else "twin") for k in sites}
        lines += [
            f"Twin sites (exact truth): {', '.join(twin) or 'none'}. Real sites: "
            f"{', '.join(real)}; their truth is the aircraft's own GNSS/RTK (errors include its "
            "error), and they have no true labels or surface, so the segmentation and map scores "
            "below come from the twin sites alone.",
            "",
        ]
    lines += [
        "## Table II: horizontal localisation accuracy (metres)",
        "",
        "### Ours, bias-corrected (per flight, the mean error vector is subtracted)",
        "",
        _fmt_table(t2_corr),
        "",
    ]
    lines += [
        "### Ours, raw (no correction)",
        "",
        _fmt_table(t2_raw),
        "",
        "### The paper (bias-corrected, real flights)",
        "",
        _fmt_table(PAPER_TABLE2),
        "",
    ]
    evo_rows = [
        f"| {n} | {m['frames']} | {cell(m['rmse_2d'], 3)} | {cell(m['evo_ape_rmse'], 3)} |"
        for n, m in metrics["localisation"].items()
    ]
    lines += [
        "### Check with evo",
        "",
        "`evo_ape tum trajectories/<site>_truth.tum trajectories/<site>_estimate.tum` on the TUM "
        "files written here (the estimate carries the true height, so evo's translation RMSE is "
        "the raw RMSE_2D; n/a where evo is not installed):",
        "",
        "| site | frames | RMSE_2D, ours (m) | evo_ape RMSE (m) |",
        "|---|---|---|---|",
        *evo_rows,
        "",
    ]
    # Table III
    all_j = pd.concat(joined.values()) if joined else pd.DataFrame()
    if len(all_j):
        t3 = edge_bins_table(
            all_j.err_2d.to_numpy(), all_j.edge_count_512.to_numpy(), int(c["edge_bins"])
        )
        lines += [
            "## Table III: error against semantic edge count (512x512-equivalent edge pixels)",
            "",
            _fmt_table(t3),
            "",
        ]
        fig, ax = plt.subplots(figsize=(6, 4))
        for name, j in joined.items():
            ax.scatter(j.edge_count_512, j.err_2d, s=8, label=name)
        ax.set_xlabel("edge pixels (512x512-equivalent)")
        ax.set_ylabel("2D error (m)")
        ax.set_yscale("symlog", linthresh=1.0)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "plots" / "error_vs_edges.png", dpi=110)
        plt.close(fig)
    metrics["localisation"]["total"] = {
        k: v for k, v in t2_corr.iloc[len(joined)].items() if k != "site"
    }
    # ablations
    abl_names = sorted({a for r in sites.values() for a in r.ablations})
    if abl_names:
        rows = []
        # the full method on the same frames as the ablations, so the rows compare like with like
        base = []
        for r in sites.values():
            ids = (
                set().union(*[set(r.ablations[a].frame_id.astype(str)) for a in r.ablations])
                if r.ablations
                else set()
            )
            base.append(
                join_truth(r.estimates[r.estimates.frame_id.astype(str).isin(ids)], r.flight.truth)
            )
        if base:
            e = pd.concat(base)
            d = e.err_2d.to_numpy()
            rows.append(
                {
                    "variant": "symmetric + confusion (ours, same frames)",
                    **accuracy_row(e[["err_x", "err_y"]].to_numpy()),
                    "mean_2d": float(np.nanmean(d)) if len(d) else np.nan,
                    "std_2d": float(np.nanstd(d)) if len(d) else np.nan,
                }
            )
        for a in abl_names:
            errs = [
                join_truth(r.ablations[a], r.flight.truth)
                for r in sites.values()
                if a in r.ablations
            ]
            e = pd.concat(errs)
            d = e.err_2d.to_numpy()
            rows.append(
                {
                    "variant": a,
                    **accuracy_row(e[["err_x", "err_y"]].to_numpy()),
                    "mean_2d": float(np.nanmean(d)),
                    "std_2d": float(np.nanstd(d)),
                }
            )
        lines += [
            "## Ablations (raw errors over all sites)",
            "",
            _fmt_table(pd.DataFrame(rows)),
            "",
        ]
        lines += [
            "The paper: the symmetric loss reduced error dispersion by ~1.5 m against either term alone; confusion-aware weighting reduced mean error by 12.1% and its standard deviation by 17.5%.",
            "",
        ]
        metrics["ablations"] = {
            r["variant"]: {"rmse_2d": r["rmse_2d"], "mean_2d": r["mean_2d"], "std_2d": r["std_2d"]}
            for r in rows
        }
    # segmentation
    if segmentation:
        names = [cl.name for cl in CLASSES]
        rows = []
        for cl in [*names, "mean"]:
            row = {"class": cl}
            for model, m in segmentation.items():
                v = m.get("mean" if cl == "mean" else "per_class", {})
                v = v if cl == "mean" else v.get(cl, {})
                iou = v.get("iou") if v else None  # None: the class has no truth pixels
                row[f"{model} IoU"] = 100 * iou if iou is not None else np.nan
            row["paper teacher IoU"] = PAPER_IOU["teacher"].get(cl, np.nan)
            row["paper student IoU"] = PAPER_IOU["student"].get(cl, np.nan)
            rows.append(row)
        lines += [
            "## Segmentation (IoU %, against the twin's true labels)",
            "",
            "teacher: the held-out day pairs' RGB; student_day / student_night: the thermal "
            "student on the aligned day pairs / the night flights; pseudo_labels (where present): "
            "the teacher's labels of the aligned day pairs, what the student learned from.",
            "",
            _fmt_table(pd.DataFrame(rows), 1),
            "",
        ]
        for model, m in segmentation.items():
            metrics["segmentation"][model] = {"miou": m.get("mean", {}).get("iou")}
    for section, d in extras.items():
        lines += [
            f"## {section}",
            "",
            _fmt_table(
                pd.DataFrame([d])
                if not isinstance(next(iter(d.values()), None), dict)
                else pd.DataFrame(d).T.reset_index(names="name")
            ),
            "",
        ]
        metrics[section] = d
    embedded: list[str] = []
    if tracking:
        t_lines, t_metrics, y_metrics, embedded = tracking_section(tracking, out)
        lines += t_lines
        metrics["tracking"] = t_metrics
        if y_metrics:
            metrics["yaw_study"] = y_metrics
    figs = sorted(p.name for p in (out / "plots").glob("*.png") if p.name not in embedded)
    lines += ["## Figures", ""] + [f"![{f}](plots/{f})" for f in figs] + [""]
    (out / "report.md").write_text("\n".join(lines))
    record_report(out / "report.rrd", joined)
    (out / "metrics.json").write_text(
        json.dumps(jsonable(metrics), indent=1, sort_keys=True) + "\n"
    )
    logger.info("report: wrote %s", out / "report.md")
    return out
