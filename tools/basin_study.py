"""Where the truth lies on the closed loop's coarse loss surface when an accepted fix is wrong.

Reruns the ``track`` stage's closed loop (params' ``track.conf``) on flights that
``tools/night_flights.py`` made, and keeps, for every frame, the first (whole-region) level of
the search: its candidates and losses, the filter's prediction and predicted covariance, and the
truth. It prints, for the accepted fixes 4 m or more off and for the right ones (under 2 m):

* the rank and the gap ``(L - L_min) / (median - L_min)`` of the coarse candidate nearest the
  truth, and whether it is a local minimum of the surface;
* the prediction's squared Mahalanobis distance (``P + R``) to the chosen and to the truth's
  candidate.

It answers whether the right position is there to be chosen, and how far the prediction would
have to weigh against the loss to choose it. Writes ``OUT/basins.csv`` (one row per frame).

    python tools/basin_study.py --data data --flights N --out B --seeds 1 2 3 4 5 6 --own
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from lightsout.config import merge_conf
from lightsout.flight import read_flight
from lightsout.localization import search
from lightsout.localization.localize import frame_inputs, load_confusion
from lightsout.semantic_map import read_map
from lightsout.tracking import closed_loop as cl
from lightsout.tracking import fuse_track


def _study_flight(conf, night: Path, labels: Path, map_dir: Path, confusion: Path) -> pd.DataFrame:
    flight = read_flight(night)
    loc = search.Localizer(
        read_map(map_dir), load_confusion(confusion), conf["closed_loop"]["localize"]
    )
    frames = frame_inputs(flight, "thermal", labels)
    seen: dict[str, dict] = {}
    inner = loc._localize

    def spy(fr):
        res = inner(fr)
        if res.surfaces:
            cands, loss, n = res.surfaces[0]
            # the closed loop hands every search the prediction and its covariance
            seen[fr.frame_id] = {"cands": cands, "loss": loss, "n": n, "centre": fr.prior_xy,
                                 "P": np.asarray(fr.prior_cov, float)}  # fmt: skip
        return res

    loc._localize = spy
    c = conf["closed_loop"]
    cconf = {**c, "filter": merge_conf(conf["filter"], c["filter"], "tracking.closed_loop")}
    closed = cl.run_closed_loop(loc, frames, flight.frames, cconf)
    truth = flight.truth.astype({"frame_id": str}).set_index("frame_id")
    rows = []
    for _, r in closed.iterrows():
        fid = str(r.frame_id)
        t = truth.loc[fid, ["x_m", "y_m"]].to_numpy(float)
        row = {"frame_id": fid, "decision": r.decision, "fix_status": r.fix_status, "nis": r.nis,
               "fix_err_m": float(np.hypot(r.fix_x_m - t[0], r.fix_y_m - t[1])),
               "pred_err_m": float(np.hypot(r.pred_x_m - t[0], r.pred_y_m - t[1]))}  # fmt: skip
        s = seen.get(fid)
        if s is not None:
            cands, loss = s["cands"], s["loss"]
            fin = np.isfinite(loss)
            lmin, med = float(loss[fin].min()), float(np.median(loss[fin]))
            gap = (loss - lmin) / max(med - lmin, 1e-12)
            best = int(np.nanargmin(np.where(fin, loss, np.nan)))
            near = int(np.argmin(np.linalg.norm(cands - t, axis=1)))
            # the innovation's covariance: the prediction's plus the fix's (or, where the fix
            # has none, the localiser's model error)
            S = s["P"] + np.array([[r.fix_cov_xx, r.fix_cov_xy], [r.fix_cov_xy, r.fix_cov_yy]])
            if not np.all(np.isfinite(S)):
                S = s["P"] + loc.conf["model_sigma_m"] ** 2 * np.eye(2)
            W = np.linalg.inv(S)

            def m2(p, W=W, c=s["centre"]):
                d = p - c
                return float(d @ W @ d)

            mins = search.local_minima(np.where(fin, loss, np.inf), s["n"])
            order = np.argsort(np.where(fin, loss, np.inf), kind="stable")
            row["_surface"] = (cands, loss, s["centre"], W, t)
            row.update({
                "coarse_best_err_m": float(np.linalg.norm(cands[best] - t)),
                "truth_cell_dist_m": float(np.linalg.norm(cands[near] - t)),
                "truth_cell_rank": int(np.flatnonzero(order == near)[0]),
                "truth_cell_gap": float(gap[near]),
                "truth_cell_is_min": bool(near in set(mins.tolist())),
                "m2_best": m2(cands[best]), "m2_truth_cell": m2(cands[near]),
                "n_cands": int(fin.sum()), "sigma_pred_m": float(np.sqrt(np.linalg.eigvalsh(s["P"]).max())),
            })  # fmt: skip
        rows.append(row)
    return pd.DataFrame(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"))
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--flights", type=Path, required=True, help="a tools/night_flights.py OUT")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5, 6])
    ap.add_argument("--own", action="store_true")
    args = ap.parse_args()
    params = yaml.safe_load(args.params.read_text())
    conf = merge_conf(
        fuse_track.default_conf, (params.get("track") or {}).get("conf") or {}, "track"
    )
    d = args.data
    confusion = d / "seg" / "student" / "confusion" / "confusion.json"
    tabs = []
    for site in args.sites:
        runs = (
            [("own", d / "sites" / site / "flights" / "night", d / "loc" / site)]
            if args.own
            else []
        )
        runs += [
            (str(s), args.flights / site / f"night_{s}", args.flights / site / f"loc_{s}")
            for s in args.seeds
        ]
        for seed, night, loc in runs:
            tab = _study_flight(
                conf,
                night,
                loc / "segmentation" / "labels",
                d / "map" / site / "map" / "map",
                confusion,
            )
            tabs.append(tab.assign(site=site, seed=seed))
            print(site, seed, "frames", len(tab), flush=True)
    allt = pd.concat(tabs, ignore_index=True)
    args.out.mkdir(parents=True, exist_ok=True)
    allt.drop(columns="_surface").to_csv(args.out / "basins.csv", index=False)
    # the weight of the loss per nat, fitted on the surfaces whose region holds the truth
    surf = [v for v in allt["_surface"] if isinstance(v, tuple)]
    inside = [
        v for v in surf if np.linalg.norm(v[0] - v[4], axis=1).min() <= 2.0 * np.sqrt(2) + 1e-6
    ]
    w_fit = search.calibrate_prior_weight(
        [(v[0], v[1]) for v in inside], np.array([v[4] for v in inside])
    )
    print(f"calibrate_prior_weight on {len(inside)} first-level surfaces: {w_fit:.4f} loss per nat")
    print(
        "counterfactual first-level choice with the prior (m2 under P + R), frames whose region holds the truth:"
    )
    for w in (0.0, w_fit / 4, w_fit / 2, w_fit, 2 * w_fit, 4 * w_fit):
        errs = []
        for cands, loss, c, W, t in inside:
            d = cands - c
            post = loss + 0.5 * w * np.einsum("mi,ij,mj->m", d, W, d)
            errs.append(
                np.linalg.norm(cands[np.nanargmin(np.where(np.isfinite(post), post, np.nan))] - t)
            )
        errs = np.array(errs)
        print(
            f"  w {w:.4f}: coarse choice within 3 m of the truth {np.mean(errs < 3):.3f}, over 6 m {np.mean(errs > 6):.3f}"
        )
    acc = allt[allt.decision.isin(["accepted", "confirmed", "reacquired", "reverted"])]
    cols = [
        "truth_cell_dist_m",
        "truth_cell_rank",
        "truth_cell_gap",
        "truth_cell_is_min",
        "m2_best",
        "m2_truth_cell",
        "sigma_pred_m",
        "pred_err_m",
    ]
    for name, g in (
        ("wrong (>= 4 m)", acc[acc.fix_err_m >= 4]),
        ("right (< 2 m)", acc[acc.fix_err_m < 2]),
    ):
        print(f"\naccepted fixes {name}: {len(g)}")
        print(g[cols].describe(percentiles=[0.1, 0.5, 0.9]).round(3).to_string())
    w = acc[acc.fix_err_m >= 4]
    print("\nwrong accepted fixes, one per row:")
    print(
        w[["site", "seed", "frame_id", "fix_err_m", "nis", *cols]].round(2).to_string(index=False)
    )


if __name__ == "__main__":
    main()
