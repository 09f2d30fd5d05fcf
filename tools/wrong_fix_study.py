"""What should the filter do after it accepts a wrong fix? Fused tracks over simulated fixes.

Session 23 found the filter's one failure mode on the twin (docs/tracking.md, "Session 23"): a
wrong fix close enough to pass the gate (3-6 m off) is accepted, and the good fixes that follow
are gated until ``reacquire_n`` of them re-initialise the track. Session 24 read why from the
`quick` run's pier track: the heading and scale states hardly moved, but the prediction erred
1-3 m per frame where the filter's 1-sigma said about 1 m (its ``drift_per_m`` 0.03 against the
twin's VIO, which errs 0.040 per metre per axis), so a track pulled 4.6 m off could not take the
fixes that would have brought it back.

This study flies the twin's true night routes (``<data>/sites/<site>/flights/night``) under new
draws of the twin's odometry model (``vio_prior``, as ``drift_model_study.py --models vio``) and
fuses simulated fixes that contain such wrong fixes:

* inliers: Gaussian, 1-sigma ``--sigma`` per axis, claiming ``--claimed`` (the closed loop's
  fixes claim about their true spread once ``model_sigma_m`` is added);
* near misses: single frames displaced 3-8 m (``--near-range``) on ``--near-rate`` of the frames,
  with an inlier's covariance: the wrong fixes that pass the gate; with ``--near-run N``, runs of
  N frames displaced alike (one ambiguous region seen N times, as city's closed loop met at 0.5 m
  cells, docs/tracking.md "Session 26"); ``--near-run 1`` draws exactly what the tool drew before;
* far outliers: runs of 3 frames (``--far-run``) displaced 5-25 m (``--far-range``) starting on
  ``--far-rate`` of the frames (a compact ambiguous region, as ``drift_model_study.py`` plants);
  with ``--far-spread S`` each frame of a run is displaced, besides, by its own Gaussian offset
  of 1-sigma S m per axis (an ambiguous stretch whose wrong optima wander, as vic's closed loop
  met on the octave-0 map, docs/tracking.md "Session 27"); ``--far-spread 0`` draws exactly what
  the tool drew before;
* a fifth of the frames without a fix (``low_evidence``).

The fixes are fed in closed loop: each frame's search is the square about the filter's
prediction, and a fix outside it is reported ``ambiguous`` (the localiser flags an optimum on the
border of its grid). Each variant is the ``track`` section's filter of ``params.yaml`` with the
keys shown changed (``VARIANTS``; ``--variants`` picks some). It prints, over ``--seeds`` draws
per site: the mean and worst RMSE_2D of the causal track, the mean share of frames over 5 m,
and the mean number of frames over 5 m right after a near miss (frames k..k+10 of a near miss
at k). Example (docs/tracking.md, "Session 24")::

    python tools/wrong_fix_study.py --data data --seeds 40
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from lightsout.tracking.filter import Fix, FixFusionFilter
from lightsout.tracking.synthetic import fixes_table
from lightsout.twin.flights import ONBOARD_DEFAULTS, vio_prior

#: variants of the ``track`` section's filter: the odometry noise the filter assumes (the twin's
#: VIO errs 0.040 per metre per axis, ``tools/prior_roughness.py``) and the revert rule's window
VARIANTS: dict[str, dict] = {"params.yaml": {}}
for _d in (0.03, 0.04, 0.05):
    for _r in (0, 1, 3, 5):
        VARIANTS[f"drift {_d} revert {_r}"] = {"drift_per_m": _d, "revert_window": _r}
VARIANTS["drift 0.04 revert 3 nis 9.21"] = {
    "drift_per_m": 0.04,
    "revert_window": 3,
    "revert_nis": 9.21,
}
#: the revert rule's depth (how many of the latest accepted fixes one revert may undo)
for _w in (3, 5):
    for _n in (1, 2, 3):
        VARIANTS[f"revert {_w} depth {_n}"] = {"revert_window": _w, "revert_depth": _n}
#: how many mutually consistent gated fixes re-initialise the track (session 28)
for _n in (3, 4, 5):
    VARIANTS[f"reacquire {_n}"] = {"reacquire_n": _n}


def simulate(
    truth: pd.DataFrame, rng: np.random.Generator, args
) -> tuple[pd.DataFrame, np.ndarray]:
    """Fixes about ``truth`` with near misses and far outlier runs; also the near misses' mask."""
    n = len(truth)
    xy = truth[["x_m", "y_m"]].to_numpy(float) + rng.normal(size=(n, 2)) * args.sigma
    near = np.zeros(n, bool)
    k = 0
    while k < n:
        u = rng.random()
        a = rng.uniform(0, 2 * np.pi)
        direction = np.array([np.cos(a), np.sin(a)])
        if u < args.near_rate:
            xy[k : k + args.near_run] += rng.uniform(*args.near_range) * direction
            near[k : k + args.near_run] = True
            k += args.near_run
        elif u < args.near_rate + args.far_rate:
            run = xy[k : k + args.far_run]
            run += rng.uniform(*args.far_range) * direction
            if args.far_spread > 0:
                run += rng.normal(size=run.shape) * args.far_spread
            k += args.far_run
        else:
            k += 1
    fixes, drop = fixes_table(truth, xy, args.claimed, rng, drop_rate=0.2)
    return fixes, near & ~drop


def closed_loop(
    fixes: pd.DataFrame, prior: pd.DataFrame, txy: np.ndarray, conf: dict
) -> tuple[np.ndarray, int, int]:
    """The closed loop over simulated fixes: each frame's fix exists only inside the square search
    about the filter's prediction (one outside it is reported ``ambiguous``, as the localiser
    flags an optimum on the border of its grid); returns the causal track's error per frame, how
    many times the track re-initialised, and how many of those were onto a fix over 5 m off."""
    filt = FixFusionFilter(conf)
    pxy = prior[["x_m", "y_m"]].to_numpy(float)
    t = prior.time_s.to_numpy(float)
    filt.initialise(pxy[0])
    err = np.zeros(len(pxy))
    n_reacq = n_wrong = 0
    for k, row in enumerate(fixes.to_dict("records")):
        if k == 0:
            centre, radius = filt.position, filt.search_radius()
        else:
            centre, radius = filt.predict(pxy[k] - pxy[k - 1], t[k] - t[k - 1])
        fix = Fix.from_row(row)
        if fix.status == "ok" and np.max(np.abs(fix.xy - centre)) > radius:
            fix = Fix(fix.frame_id, "ambiguous", np.full(2, np.nan), np.full((2, 2), np.nan))
        if filt.update(fix).decision == "reacquired":
            n_reacq += 1
            n_wrong += int(np.linalg.norm(fix.xy - txy[k]) > 5.0)
        err[k] = float(np.linalg.norm(filt.position - txy[k]))
    return err, n_reacq, n_wrong


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city"])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--sigma", type=float, default=0.5, help="inlier 1-sigma per axis, m")
    ap.add_argument("--claimed", type=float, default=0.8, help="sigma the fixes claim, m")
    ap.add_argument("--near-rate", type=float, default=0.03)
    ap.add_argument("--near-range", type=float, nargs=2, default=[3.0, 8.0])
    ap.add_argument("--near-run", type=int, default=1, help="frames per near miss")
    ap.add_argument("--far-rate", type=float, default=0.01)
    ap.add_argument("--far-run", type=int, default=3, help="frames per far outlier run")
    ap.add_argument("--far-range", type=float, nargs=2, default=[5.0, 25.0])
    ap.add_argument("--far-spread", type=float, default=0.0, help="per-frame 1-sigma, m")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    args = ap.parse_args()
    stage = (yaml.safe_load(args.params.read_text()).get("track") or {}).get("conf") or {}
    base = dict(stage.get("filter") or {})
    print(f"base filter (params.yaml track.conf.filter): {base}")
    print(f"fixes: {vars(args)}")
    vio_conf = {"vio_drift_fraction": ONBOARD_DEFAULTS["vio_drift_fraction"]}
    rows = []
    for site in args.sites:
        night = args.data / "sites" / site / "flights" / "night"
        truth = pd.read_csv(night / "truth" / "poses.csv", dtype={"frame_id": str})
        truth = truth[["frame_id", "time_s", "x_m", "y_m"]]
        txy = truth[["x_m", "y_m"]].to_numpy(float)
        for seed in range(args.seeds):
            prior = truth.copy()
            prior[["x_m", "y_m"]] = vio_prior(txy, vio_conf, np.random.default_rng([seed, 11]))[0]
            fixes, near = simulate(truth, np.random.default_rng([seed, 23]), args)
            after = np.zeros(len(truth), bool)
            for k in np.flatnonzero(near):
                after[k : k + 11] = True
            for name in args.variants:
                err, n_reacq, n_wrong = closed_loop(fixes, prior, txy, {**base, **VARIANTS[name]})
                rows.append(
                    {
                        "site": site,
                        "variant": name,
                        "rmse": float(np.sqrt(np.mean(err**2))),
                        "over5": float(np.mean(err > 5.0)),
                        "over5_after_near": int(np.sum((err > 5.0) & after)),
                        "n_near": int(near.sum()),
                        "n_reacq": n_reacq,
                        "n_wrong_reacq": n_wrong,
                    }
                )
    df = pd.DataFrame(rows)
    g = df.groupby(["site", "variant"], sort=False)
    table = pd.DataFrame(
        {
            "mean RMSE": g.rmse.mean(),
            "worst RMSE": g.rmse.max(),
            "% > 5 m": 100 * g.over5.mean(),
            ">5 m after near miss": g.over5_after_near.mean(),
            "near misses": g.n_near.mean(),
            "re-inits": g.n_reacq.mean(),
            "onto wrong fixes": g.n_wrong_reacq.mean(),
        }
    )
    with pd.option_context(
        "display.width", 200, "display.max_columns", 12, "display.float_format", "{:.2f}".format
    ):
        print(table)


if __name__ == "__main__":
    main()
