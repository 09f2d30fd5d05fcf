"""Fit the localiser's ``model_sigma_m`` on a pipeline run's own night fixes, and test it held out.

The Laplace covariance (``temperature * inv(H)``) measures how sharply the loss pins the
estimate given the map and the class map; it cannot see that both are themselves off by a
fraction of a metre. This script takes the ``ok`` fixes of every site's
``data/loc/<site>/estimates.csv``, fits on the even frames the isotropic sigma that, added to each
covariance, puts the median squared Mahalanobis distance at chi^2_2's median (2 ln 2), and prints
the fraction of the odd frames' errors inside the 1- and 2-sigma ellipses (39% and 86% if
calibrated), per site, before and after. The covariances as written include the run's own
``model_sigma_m``: ``--used-sigma`` subtracts it first (``params`` reads it from the run's
``params.yaml``, ``localize.conf.model_sigma_m``). Examples (docs/localization.md)::

    python tools/calibrate_fixes.py --data data --used-sigma 0       # a run made with model_sigma_m 0
    python tools/calibrate_fixes.py --data data --used-sigma params  # the default pipeline's run
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from scipy.optimize import brentq


def _mahalanobis2(err: np.ndarray, cov: np.ndarray, extra_var: float) -> np.ndarray:
    return np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov + extra_var * np.eye(2)), err)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"), help="the pipeline's data folder")
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city", "west"])
    ap.add_argument(
        "--used-sigma",
        default="params",
        help="model_sigma_m the run used (metres), or 'params' to read it from --params",
    )
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    args = ap.parse_args()
    if args.used_sigma == "params":
        conf = yaml.safe_load(args.params.read_text())["localize"]["conf"]
        used = float(conf.get("model_sigma_m", 0.0))
    else:
        used = float(args.used_sigma)
    print(f"subtracting the run's own model_sigma_m {used:.3f} from every covariance")
    tables = []
    for site in args.sites:
        t = pd.read_csv(args.data / "loc" / site / "estimates.csv", dtype={"frame_id": str})
        tables.append(t.assign(site=site, k=np.arange(len(t))))
    fixes = pd.concat(tables)
    fixes = fixes[(fixes.status == "ok") & fixes.cov_xx.notna() & fixes.error_m.notna()]
    err = fixes[["x_m", "y_m"]].to_numpy() - fixes[["truth_x_m", "truth_y_m"]].to_numpy()
    cov = fixes[["cov_xx", "cov_xy", "cov_xy", "cov_yy"]].to_numpy().reshape(-1, 2, 2)
    cov = cov - used * used * np.eye(2)
    train = fixes.k.to_numpy() % 2 == 0
    target = 2 * np.log(2)
    if np.median(_mahalanobis2(err[train], cov[train], 0.0)) <= target:
        print("the covariances are already wide enough on the fitting frames: model_sigma_m 0")
        sigma = 0.0
    else:
        sigma = brentq(
            lambda s: np.median(_mahalanobis2(err[train], cov[train], s * s)) - target, 0.0, 100.0
        )
    print(f"model_sigma_m {sigma:.3f} (fitted on {int(train.sum())} ok fixes of even frames)")
    print("held out (odd frames), inside 1 / 2 sigma (39 / 86% if calibrated): before -> after")
    for site in [*args.sites, "all"]:
        sel = ~train & ((fixes.site == site).to_numpy() if site != "all" else True)
        if not sel.any():
            continue
        before = _mahalanobis2(err[sel], cov[sel], 0.0)
        after = _mahalanobis2(err[sel], cov[sel], sigma * sigma)
        print(
            f"  {site:5s} n={int(sel.sum()):3d}: {np.mean(before <= 1):4.0%} / {np.mean(before <= 4):4.0%}"
            f" -> {np.mean(after <= 1):4.0%} / {np.mean(after <= 4):4.0%}"
        )


if __name__ == "__main__":
    main()
