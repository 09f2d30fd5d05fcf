"""Which odometry model should the filter carry? Fused tracks over simulated fixes, per prior model.

Until session 11 the twin's night prior (``lightsout.twin.flights.vio_prior``) ended its error on
a linear ramp in the distance flown, which is exactly a constant world-frame drift rate: the
filter's ``vio_drift_states`` model. A real VIO drifts mostly by heading and scale, which rotate
with the path, and so does the twin's prior since session 11. This study flies the twin's true
night routes (``<data>/sites/<site>/flights/night``) under several kinds of odometry:

* ``twin``: the flight's own prior (``frames.csv``), one draw of the twin's model;
* ``vio``: a new draw of the twin's model (``vio_prior`` at ``vio_drift_fraction``) per seed;
* ``heading``: ``lightsout.tracking.synthetic.drifting_prior``, a heading bias (1-sigma
  ``--heading-deg``), a scale error (1-sigma 1 %) and a 1 % random walk per metre: no ramp;

and fuses the same simulated fixes (``simulate_fixes``: 1 m noise, outlier runs of 3 frames
5-25 m off starting on 8 % of frames, a fifth of the frames without a fix) with each filter:
position only (the default), ``vio_drift_states`` and ``vio_bias_states``. It prints the mean
and worst RMSE_2D of the fused track over ``--seeds`` draws per site, with the ``track`` section's
filter settings of ``params.yaml`` underneath. Example (docs/tracking.md)::

    python tools/drift_model_study.py --data data --seeds 20
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from lightsout.tracking.fuse import fuse
from lightsout.tracking.synthetic import drifting_prior, simulate_fixes
from lightsout.twin.flights import ONBOARD_DEFAULTS, vio_prior

FILTERS = {
    "position only": {},
    "drift states": {"vio_drift_states": True},
    "heading/scale states": {"vio_bias_states": True},
}


def rmse(track: pd.DataFrame, truth: pd.DataFrame) -> float:
    e = track[["x_m", "y_m"]].to_numpy(float) - truth[["x_m", "y_m"]].to_numpy(float)
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--heading-deg", type=float, default=2.0)
    ap.add_argument("--models", nargs="+", default=["twin", "vio", "heading"])
    args = ap.parse_args()
    stage = (yaml.safe_load(args.params.read_text()).get("track") or {}).get("conf") or {}
    base = {k: v for k, v in (stage.get("filter") or {}).items()
            if k not in ("vio_bias_states", "vio_drift_states")}  # fmt: skip
    print(f"filter settings under each variant: {base}")
    print(
        "odometry  site  "
        + "  ".join(f"{n:>22s}" for n in FILTERS)
        + "   (mean / worst RMSE_2D, m)"
    )
    vio_conf = {"vio_drift_fraction": ONBOARD_DEFAULTS["vio_drift_fraction"]}
    for model in args.models:
        for site in args.sites:
            night = args.data / "sites" / site / "flights" / "night"
            truth = pd.read_csv(night / "truth" / "poses.csv", dtype={"frame_id": str})
            truth = truth[["frame_id", "time_s", "x_m", "y_m"]]
            own = pd.read_csv(night / "frames.csv", dtype={"frame_id": str})
            res = {n: [] for n in FILTERS}
            for seed in range(args.seeds):
                rng = np.random.default_rng([seed, 7])
                if model == "twin":
                    prior = own[["frame_id", "time_s", "x_m", "y_m"]]
                elif model == "vio":
                    xy = truth[["x_m", "y_m"]].to_numpy(float)
                    prior = truth.copy()
                    prior[["x_m", "y_m"]] = vio_prior(
                        xy, vio_conf, np.random.default_rng([seed, 11])
                    )[0]
                else:
                    prior = drifting_prior(
                        truth, rng, rng.normal(0, args.heading_deg), rng.normal(0, 0.01), 0.01
                    )
                fixes = simulate_fixes(truth, rng, sigma_m=1.0, outlier_rate=0.08,
                                       outlier_range_m=(5.0, 25.0), outlier_run=3, drop_rate=0.2)  # fmt: skip
                for n, conf in FILTERS.items():
                    res[n].append(rmse(fuse(fixes, prior, {**base, **conf}), truth))
            cells = "  ".join(f"{np.mean(v):10.2f} / {np.max(v):9.2f}" for v in res.values())
            print(f"{model:8s}  {site:5s} {cells}", flush=True)


if __name__ == "__main__":
    main()
