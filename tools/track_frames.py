"""Per frame of a closed-loop track: errors of the track, its prediction and the fix, and decisions.

Reads a ``closed_loop.csv`` (the ``track`` stage's, or one written by ``tools/ab_track.py``) and
the night flight's truth, and prints per frame: the track's error, the prediction's error (where
the search was centred), the fix's error, the fix's status, the filter's decision, the fix's NIS,
the track's sigma and the drift-rate estimate (0 without ``vio_drift_states``), the error of the
track smoothed after the flight where the file has it, and last a line on the fixes the filter
used (mean error vector, RMS, lag-1 autocorrelation). With
``--prior`` it first prints the onboard prior's step errors: along and across the true step,
mean and 1-sigma per step, and their lag-one autocorrelation (consecutive steps erring alike is
what ``vio_drift_states`` models; docs/tracking.md, "Session 10"). Example::

    python tools/track_frames.py data/track/vic/closed_loop.csv data/sites/vic/flights/night --prior
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from lightsout.tracking.filter import kept_fixes


def prior_steps(flight: Path) -> str:
    """The prior's step errors along and across the true steps (one line)."""
    prior = pd.read_csv(flight / "frames.csv", dtype={"frame_id": str})
    truth = pd.read_csv(flight / "truth" / "poses.csv", dtype={"frame_id": str})
    dp = np.diff(prior[["x_m", "y_m"]].to_numpy(float), axis=0)
    dt = np.diff(truth[["x_m", "y_m"]].to_numpy(float), axis=0)
    e = dp - dt
    u = dt / np.linalg.norm(dt, axis=1, keepdims=True)
    along = (e * u).sum(1)
    across = (e * np.stack([-u[:, 1], u[:, 0]], 1)).sum(1)

    def ac(x: np.ndarray) -> float:
        return float(np.corrcoef(x[:-1], x[1:])[0, 1])

    return (
        f"prior step error, m per step (median step {np.median(np.linalg.norm(dt, axis=1)):.1f} m):"
        f" along {along.mean():+.2f} +- {along.std():.2f} (lag-1 autocorrelation {ac(along):.2f}),"
        f" across {across.mean():+.2f} +- {across.std():.2f} ({ac(across):.2f})"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("closed_loop", type=Path, help="a closed_loop.csv")
    ap.add_argument("flight", type=Path, help="the night flight folder (frames.csv, truth/)")
    ap.add_argument("--prior", action="store_true", help="also the prior's step errors")
    args = ap.parse_args()
    if args.prior:
        print(prior_steps(args.flight))
    cl = pd.read_csv(args.closed_loop, dtype={"frame_id": str})
    truth = pd.read_csv(args.flight / "truth" / "poses.csv", dtype={"frame_id": str})
    m = cl.merge(truth[["frame_id", "x_m", "y_m"]], on="frame_id", suffixes=("", "_true"))
    tx, ty = m.x_m_true, m.y_m_true
    out = pd.DataFrame({
        "frame": m.frame_id,
        "track_m": np.hypot(m.x_m - tx, m.y_m - ty),
        "pred_m": np.hypot(m.pred_x_m - tx, m.pred_y_m - ty),
        "fix_m": np.hypot(m.fix_x_m - tx, m.fix_y_m - ty),
        "fix_status": m.fix_status,
        "decision": m.decision,
        "nis": m.nis,
        "sigma_m": m.sigma_m,
        "rate_x": m.get("drift_rate_x", 0.0),
        "rate_y": m.get("drift_rate_y", 0.0),
    })  # fmt: skip
    if "smooth_x_m" in m:  # the after-flight smoothed track (lightsout.tracking.smooth)
        out.insert(2, "smooth_m", np.hypot(m.smooth_x_m - tx, m.smooth_y_m - ty))
    print(out.to_string(index=False, float_format=lambda v: f"{v:.2f}"))
    print(used_fixes(m))


def used_fixes(m: pd.DataFrame) -> str:
    """The fixes the filter used and kept (``lightsout.tracking.filter.kept_fixes``): their mean
    error vector, RMS and the lag-1 autocorrelation of their errors per axis, in frame order (one
    line)."""
    used = kept_fixes(m.decision.to_numpy(), m.n_undone.to_numpy() if "n_undone" in m else None)
    e = np.stack([m.fix_x_m - m.x_m_true, m.fix_y_m - m.y_m_true], 1)[used]
    if len(e) < 3:
        return f"fixes used: {len(e)}"
    ac = [float(np.corrcoef(e[:-1, i], e[1:, i])[0, 1]) for i in range(2)]
    return (
        f"fixes used: {len(e)}; error mean east {e[:, 0].mean():+.2f} north {e[:, 1].mean():+.2f} m,"
        f" RMS {np.sqrt((e**2).sum(1).mean()):.2f} m, lag-1 autocorrelation east {ac[0]:.2f}"
        f" north {ac[1]:.2f}"
    )


if __name__ == "__main__":
    main()
