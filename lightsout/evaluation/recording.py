"""The evaluation stage's rerun recording (``report/report.rrd``): every site's errors side by side.

Entity layout, per site ``<site>`` (metres, the site's ENU frame):

- ``errors/<site>/err_2d`` and ``errors/<site>/edge_count`` (``Scalars``) on the ``frame``
  timeline: the single-frame fix's horizontal error and the frame's semantic edge count.
- ``trajectories/<site>/truth`` (``LineStrips2D``, static) and ``trajectories/<site>/estimate``
  (``Points2D``, static), each fix coloured by its error as in the paper's figures: green under
  2 m, amber 2-5 m, red over 5 m (grey: no fix).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import rerun as rr

from ..recording import open_recording

ERROR_COLOURS = {"lt2": (40, 180, 60), "2to5": (240, 170, 30), "gt5": (220, 40, 40)}


def error_colours(err: np.ndarray) -> np.ndarray:
    """(N,) errors in metres -> (N, 3) uint8 colours of the paper's bins (grey for NaN)."""
    err = np.asarray(err, float)
    out = np.full((len(err), 3), 128, np.uint8)
    out[err < 2.0] = ERROR_COLOURS["lt2"]
    out[(err >= 2.0) & (err <= 5.0)] = ERROR_COLOURS["2to5"]
    out[err > 5.0] = ERROR_COLOURS["gt5"]
    return out


def record_report(path: str | Path, joined: Mapping[str, pd.DataFrame]) -> Path:
    """Write the recording from each site's per-frame errors (``metrics.join_truth`` tables)."""
    rec = open_recording("lightsout_evaluate", path)
    for site, j in joined.items():
        for i, row in enumerate(j.itertuples()):
            rec.set_time("frame", sequence=i)
            if np.isfinite(row.err_2d):
                rec.log(f"errors/{site}/err_2d", rr.Scalars(float(row.err_2d)))
            edges = getattr(row, "edge_count", np.nan)
            if np.isfinite(edges):
                rec.log(f"errors/{site}/edge_count", rr.Scalars(float(edges)))
        truth = j[["x_true", "y_true"]].to_numpy(float)
        rec.log(
            f"trajectories/{site}/truth",
            rr.LineStrips2D([truth], colors=[(255, 255, 255)]),
            static=True,
        )
        est = j[["x_m", "y_m"]].to_numpy(float)
        ok = np.isfinite(est).all(1)
        rec.log(
            f"trajectories/{site}/estimate",
            rr.Points2D(est[ok], colors=error_colours(j.err_2d.to_numpy()[ok]), radii=1.0),
            static=True,
        )
    rec.flush()
    rec.disconnect()
    return Path(path)
