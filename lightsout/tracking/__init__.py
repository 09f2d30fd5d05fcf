"""Fusing single-frame semantic fixes with the drifting onboard prior (issue 7, beyond the paper).

* ``filter``: ``FixFusionFilter``, the causal Kalman filter with chi-square gating, track status
  and recommended search region (``predict(increment) -> (centre, radius)``, ``update(fix)``);
* ``fuse``: the batch ``fuse(fixes, prior, conf)`` over a flight and the ``consistency`` check;
* ``metrics``: drift-only / fixes-only / fused error tables;
* ``smooth``: ``rts_smooth(filter.steps)``, the Rauch-Tung-Striebel pass over a recorded filter run
  (after the flight: each frame also uses the later fixes);
* ``closed_loop``: ``run_closed_loop(localizer, frames, prior, conf)``, every frame's semantic search
  centred on the filter's prediction with a radius from its covariance (and ``open_loop``);
* ``yaw``: ``yaw_search(localizer, frame)``, yaw searched jointly with translation, and
  ``yaw_injection_study`` (what it buys under injected heading errors);
* ``attitude``: what an attitude (yaw) error does to a translation-only fix;
* ``plots``: the trajectory PNG and the rerun logging of the fused track;
* ``fuse_track``: the pipeline stage (``main(conf, fixes_csv, flight_dir, out_dir)``);
* ``synthetic``: seeded tracks, priors and fixes with planted outliers.
"""

from .filter import FIX_STATUSES, TRACK_STATUSES, Fix, FixFusionFilter, UpdateOutcome
from .fuse import FIX_COLUMNS, FUSED_COLUMNS, FixTableError, consistency, fuse
from .metrics import compare_tracks, error_summary, longest_excursion, position_errors

__all__ = [
    "FIX_COLUMNS", "FIX_STATUSES", "FUSED_COLUMNS", "TRACK_STATUSES", "Fix", "FixFusionFilter",
    "FixTableError", "UpdateOutcome", "compare_tracks", "consistency", "error_summary", "fuse",
    "longest_excursion", "position_errors",
]  # fmt: skip
