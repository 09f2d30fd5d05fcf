"""The trajectory plot (PNG) and the rerun logging of the fused track.

Rerun entities (stable paths, static things logged once):

* ``world/trajectory/fused``: the fused track so far (``LineStrips3D``), per frame;
* ``world/trajectory/fused/position``: the current fused position (``Points3D``);
* ``world/trajectory/fused/covariance``: its ``n_sigma`` covariance ellipse (a closed line strip);
* ``world/trajectory/fused/search``: the recommended search circle of the frame;
* ``world/trajectory/closed_loop`` with the same children (``position``, ``covariance``,
  ``search``: the square the closed loop's localiser actually searched) and ``.../fixes``: the fix
  each of its searches returned, coloured by the filter's decision (when the stage ran it);
* ``world/trajectory/closed_loop_smoothed`` (static): the closed loop smoothed after the flight
  (``lightsout.tracking.smooth``), a line strip and ``.../positions`` labelled by frame id;
* ``world/trajectory/prior`` and ``world/trajectory/truth`` (static, whole tracks) when given.

Positions are logged in the site's ENU frame (x east, y north, z up); the caller sets
``rr.ViewCoordinates.RIGHT_HAND_Z_UP`` on ``world`` (the flight recording already does).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd

logger = logging.getLogger(__name__)

DECISION_COLOURS = {
    "accepted": "tab:green",
    "gated": "tab:red",
    "reacquired": "tab:purple",
    "confirmed": "tab:olive",
    "reverted": "tab:blue",
    "held": "tab:cyan",
    "skipped_status": "tab:orange",
    "invalid": "black",
}


def covariance_ellipse(cov: np.ndarray, n_sigma: float = 2.0, n_points: int = 48) -> np.ndarray:
    """Points on the ``n_sigma`` ellipse of a 2D covariance, centred on the origin.

    Args:
        cov: (2, 2) symmetric positive semi-definite covariance.
        n_sigma: Mahalanobis radius.
        n_points: points on the (closed) curve; the first is repeated at the end.

    Returns:
        (n_points + 1, 2) points.
    """
    cov = np.asarray(cov, float)
    if cov.shape != (2, 2) or not np.allclose(cov, cov.T, atol=1e-9):
        raise ValueError(f"covariance must be a symmetric (2, 2) matrix, got {cov}")
    w, V = np.linalg.eigh(cov)
    if w[0] < -1e-12:
        raise ValueError(f"covariance is not positive semi-definite (eigenvalues {w})")
    a = np.linspace(0, 2 * np.pi, n_points + 1)
    circle = np.stack([np.cos(a), np.sin(a)], -1)
    return n_sigma * (circle * np.sqrt(np.clip(w, 0, None))) @ V.T


def plot_trajectory(
    path: Path,
    fused: pd.DataFrame,
    prior: pd.DataFrame | None = None,
    fixes: pd.DataFrame | None = None,
    truth: pd.DataFrame | None = None,
    title: str = "",
    ellipse_every: int = 10,
    n_sigma: float = 2.0,
    track_label: str = "fused",
) -> Path:
    """Write a top-down PNG: truth, drift-only prior, fixes by decision, fused track and ellipses
    (and the track smoothed after the flight, dashed, where ``fused`` has its columns).

    Args:
        path: output PNG (written to a temporary name, then renamed).
        fused: output of ``fuse``.
        prior, fixes, truth: optional tables with ``frame_id, x_m, y_m``.
        title: figure title.
        ellipse_every: draw the covariance ellipse of every n-th frame (0 = none).
        n_sigma: ellipse size.
        track_label: legend name of the track (e.g. "closed loop").

    Returns:
        ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8), dpi=110)
    if truth is not None:
        ax.plot(truth.x_m, truth.y_m, "k-", lw=1.5, label="truth")
    if prior is not None:
        ax.plot(prior.x_m, prior.y_m, "-", color="tab:gray", lw=1, label="drift only (prior)")
    if fixes is not None:
        dec = fused.set_index("frame_id").decision
        fx = fixes.astype({"frame_id": str})
        fx = fx[np.isfinite(fx[["x_m", "y_m"]].to_numpy(float)).all(1)]
        d = fx.frame_id.map(dec).fillna("invalid")
        for name, colour in DECISION_COLOURS.items():
            m = d == name
            if m.any():
                ax.scatter(
                    fx.x_m[m], fx.y_m[m], s=8, color=colour, label=f"fix {name} ({int(m.sum())})"
                )
    ax.plot(fused.x_m, fused.y_m, "-", color="tab:blue", lw=1.5, label=track_label)
    if {"smooth_x_m", "smooth_y_m"} <= set(fused.columns):
        ax.plot(fused.smooth_x_m, fused.smooth_y_m, "--", color="tab:purple", lw=1,
                label=f"{track_label}, smoothed after the flight")  # fmt: skip
    dr = fused.track_status == "dead_reckoning"
    if dr.any():
        ax.scatter(
            fused.x_m[dr], fused.y_m[dr], s=10, marker="x", color="tab:blue", label="dead reckoning"
        )
    if ellipse_every > 0:
        for k in range(0, len(fused), ellipse_every):
            r = fused.iloc[k]
            e = covariance_ellipse(np.array([[r.cov_xx, r.cov_xy], [r.cov_xy, r.cov_yy]]), n_sigma)
            ax.plot(r.x_m + e[:, 0], r.y_m + e[:, 1], "-", color="tab:blue", lw=0.5, alpha=0.6)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title or f"{track_label} track ({n_sigma:g}-sigma ellipses)")
    ax.legend(loc="best", fontsize=7)
    ax.grid(True, lw=0.3)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)
    return path


#: Rerun entity of the batch-fused track and of the closed loop's track.
FUSED_ENTITY = "world/trajectory/fused"
CLOSED_LOOP_ENTITY = "world/trajectory/closed_loop"
#: The closed loop smoothed after the flight (static: it exists only once the flight is over).
SMOOTHED_ENTITY = "world/trajectory/closed_loop_smoothed"

_DECISION_RGB = {
    "accepted": (44, 160, 44),
    "confirmed": (188, 189, 34),
    "reverted": (31, 119, 180),
    "gated": (214, 39, 40),
    "held": (23, 190, 207),
    "reacquired": (148, 103, 189),
    "skipped_status": (255, 127, 14),
    "invalid": (0, 0, 0),
}


def log_fused_track(
    rec,
    fused: pd.DataFrame,
    z_m: np.ndarray | float = 0.0,
    prior: pd.DataFrame | None = None,
    truth: pd.DataFrame | None = None,
    timeline: str = "frame",
    n_sigma: float = 2.0,
    entity: str = FUSED_ENTITY,
    search_square: bool = False,
    line_colour: tuple[int, int, int] = (40, 120, 255),
) -> None:
    """Log a filter track, its covariance ellipses and search regions to a rerun recording.

    Args:
        rec: a ``rerun.RecordingStream``.
        fused: output of ``fuse`` (or of ``closed_loop.run_closed_loop``: with its ``fix_x_m,
            fix_y_m`` columns the fixes are logged too, at ``<entity>/fixes``).
        z_m: height at which to draw the track (scalar or (N,) per frame, e.g. the true or
            barometric height), ENU metres.
        prior, truth: optional whole tracks, logged once as static strips.
        timeline: the sequence timeline; frame k of ``fused`` is logged at sequence k.
        n_sigma: ellipse size.
        entity: where the track goes (``FUSED_ENTITY``, ``CLOSED_LOOP_ENTITY``).
        search_square: draw the search region as the square of half-width ``search_radius_m``
            that the localiser searches (the closed loop), not the recommended circle.
        line_colour: colour of the track line.
    """
    import rerun as rr

    n = len(fused)
    z = np.broadcast_to(np.asarray(z_m, float), (n,))
    xyz = np.stack([fused.x_m.to_numpy(float), fused.y_m.to_numpy(float), z], -1)
    for name, tab, colour in (("prior", prior, (150, 150, 150)), ("truth", truth, (0, 0, 0))):
        if tab is not None:
            tz = np.broadcast_to(z.mean() if n else 0.0, (len(tab),))
            strip = np.stack([tab.x_m.to_numpy(float), tab.y_m.to_numpy(float), tz], -1)
            rec.log(
                f"world/trajectory/{name}", rr.LineStrips3D([strip], colors=[colour]), static=True
            )
    if search_square:
        outline = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0]])
    else:
        a = np.linspace(0, 2 * np.pi, 65)
        outline = np.stack([np.cos(a), np.sin(a)], -1)
    has_fixes = {"fix_x_m", "fix_y_m"} <= set(fused.columns)
    status_colour = {
        "tracking": (40, 120, 255),
        "coasting": (255, 170, 0),
        "dead_reckoning": (230, 30, 30),
    }
    for k, r in enumerate(fused.itertuples(index=False)):
        rec.set_time(timeline, sequence=k)
        colour = status_colour.get(r.track_status, (128, 128, 128))
        rec.log(entity, rr.LineStrips3D([xyz[: k + 1]], colors=[line_colour]))
        rec.log(
            f"{entity}/position",
            rr.Points3D(xyz[k : k + 1], colors=[colour], radii=[1.0], labels=[r.track_status]),
        )
        e = covariance_ellipse(np.array([[r.cov_xx, r.cov_xy], [r.cov_xy, r.cov_yy]]), n_sigma)
        ell = np.concatenate([xyz[k, :2] + e, np.full((len(e), 1), z[k])], -1)
        rec.log(f"{entity}/covariance", rr.LineStrips3D([ell], colors=[colour]))
        c = np.array([r.pred_x_m, r.pred_y_m]) + r.search_radius_m * outline
        rec.log(
            f"{entity}/search",
            rr.LineStrips3D(
                [np.concatenate([c, np.full((len(c), 1), z[k])], -1)], colors=[(255, 255, 0)]
            ),
        )
        if has_fixes and np.isfinite([r.fix_x_m, r.fix_y_m]).all():
            rec.log(
                f"{entity}/fixes",
                rr.Points3D(
                    [[r.fix_x_m, r.fix_y_m, z[k]]],
                    colors=[_DECISION_RGB.get(r.decision, (128, 128, 128))],
                    radii=[0.8],
                    labels=[f"{r.fix_status}: {r.decision}"],
                ),
            )


def log_smoothed_track(
    rec,
    track: pd.DataFrame,
    z_m: np.ndarray | float = 0.0,
    entity: str = SMOOTHED_ENTITY,
    line_colour: tuple[int, int, int] = (170, 60, 220),
) -> None:
    """Log a track's after-flight smoothed positions (``smooth_x_m, smooth_y_m``) as one static
    line strip, with each frame's position as a point labelled by its frame id."""
    import rerun as rr

    n = len(track)
    z = np.broadcast_to(np.asarray(z_m, float), (n,))
    xyz = np.stack([track.smooth_x_m.to_numpy(float), track.smooth_y_m.to_numpy(float), z], -1)
    rec.log(entity, rr.LineStrips3D([xyz], colors=[line_colour]), static=True)
    rec.log(
        f"{entity}/positions",
        rr.Points3D(
            xyz, colors=[line_colour], radii=[0.5], labels=track.frame_id.astype(str).tolist()
        ),
        static=True,
    )
