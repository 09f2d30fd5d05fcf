"""How much of the closed loop's grid belief lies near right and near wrong fixes.

Reads the closed-loop tables that ``tools/night_flights.py`` wrote with the belief enabled
(``closed_loop.belief``; with ``veto_below: 0`` and ``take_above: 1`` it only watches, and the
track is the profile's), and the flights' truth. For the fixes the localiser called ``ok`` or
``ambiguous`` it prints the belief's mass within ``support_m`` of the fix (``belief_fix_mass``)
by the fix's error, and, for a range of veto thresholds, the share of right fixes (under 2 m)
and of wrong ones (4 m or more) that the veto would hand the filter as ambiguous; and likewise
how often the prediction held little mass while a right fix held much (the re-anchoring rule).

    python tools/night_flights.py --data data --out W --flights-from N1 --seeds 1 2 3 4 5 6 \\
        --own --track '{"closed_loop": {"belief": {"enabled": true, "veto_below": 0, "take_above": 1}}}'
    python tools/belief_study.py --data data --flights N1 --runs W --seeds 1 2 3 4 5 6 --own
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from lightsout.flight import read_flight


def _rows(data: Path, flights: Path, runs: Path, site: str, seed: str) -> pd.DataFrame:
    night = (
        data / "sites" / site / "flights" / "night"
        if seed == "own"
        else flights / site / f"night_{seed}"
    )
    truth = read_flight(night).truth.astype({"frame_id": str}).set_index("frame_id")
    cl = pd.read_csv(runs / site / f"track_{seed}" / "closed_loop.csv", dtype={"frame_id": str})
    t = truth.loc[cl.frame_id, ["x_m", "y_m"]].to_numpy(float)
    return cl.assign(
        site=site,
        seed=seed,
        fix_err_m=np.hypot(cl.fix_x_m - t[:, 0], cl.fix_y_m - t[:, 1]),
        pred_err_m=np.hypot(cl.pred_x_m - t[:, 0], cl.pred_y_m - t[:, 1]),
        track_err_m=np.hypot(cl.x_m - t[:, 0], cl.y_m - t[:, 1]),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"))
    ap.add_argument("--flights", type=Path, required=True, help="night_flights' OUT with flights")
    ap.add_argument("--runs", type=Path, required=True, help="night_flights' OUT with the tracks")
    ap.add_argument("--sites", nargs="+", default=["pier", "vic", "city"])
    ap.add_argument("--seeds", nargs="+", default=["1", "2", "3", "4", "5", "6"])
    ap.add_argument("--own", action="store_true")
    args = ap.parse_args()
    seeds = (["own"] if args.own else []) + [str(s) for s in args.seeds]
    df = pd.concat(
        [_rows(args.data, args.flights, args.runs, s, k) for s in args.sites for k in seeds],
        ignore_index=True,
    )
    if df.belief_fix_mass.isna().all():
        raise SystemExit("no belief columns: run the closed loop with closed_loop.belief enabled")
    fx = df[df.fix_status.isin(["ok", "ambiguous"])]
    right, wrong = fx[fx.fix_err_m < 2.0], fx[fx.fix_err_m >= 4.0]
    print(f"{len(df)} frames on {df.groupby(['site', 'seed']).ngroups} flights; fixes ok or "
          f"ambiguous: {len(fx)} ({len(right)} under 2 m, {len(wrong)} 4 m or more)")  # fmt: skip
    for name, g in (("under 2 m", right), ("2-4 m", fx[fx.fix_err_m.between(2.0, 4.0, "left")]),
                    ("4 m or more", wrong)):  # fmt: skip
        for status in ("ok", "ambiguous"):
            m = g[g.fix_status == status].belief_fix_mass.to_numpy(float)
            if m.size:
                q = np.quantile(m, [0.1, 0.25, 0.5, 0.75, 0.9])
                print(f"  {name}, {status}: {m.size} fixes, mass near the fix p10-p90 "
                      + " / ".join(f"{v:.2f}" for v in q))  # fmt: skip
    ok_right, ok_wrong = right[right.fix_status == "ok"], wrong[wrong.fix_status == "ok"]
    taken_wrong = ok_wrong[ok_wrong.decision.isin(["accepted", "confirmed", "reverted"])]
    print("\nveto: ok fixes with less mass than v near them handed on as ambiguous")
    for v in (0.02, 0.05, 0.1, 0.2, 0.3, 0.5):
        print(f"  v = {v:.2f}: right ones vetoed {100 * np.mean(ok_right.belief_fix_mass < v):.1f}%"
              f", wrong ones {100 * np.mean(ok_wrong.belief_fix_mass < v):.1f}%, wrong ones the "
              f"filter took {100 * np.mean(taken_wrong.belief_fix_mass < v):.1f}% "
              f"(of {len(ok_right)}, {len(ok_wrong)}, {len(taken_wrong)})")  # fmt: skip
    print("\nre-anchoring: the prediction 4 m or more off, the fix right")
    lost = ok_right[ok_right.pred_err_m >= 4.0]
    for take in (0.5, 0.6, 0.8):
        for veto in (0.1, 0.2):
            hit = (lost.belief_fix_mass >= take) & (lost.belief_pred_mass < veto)
            bad = (ok_wrong.belief_fix_mass >= take) & (ok_wrong.belief_pred_mass < veto)
            print(f"  take {take:.1f}, prediction under {veto:.1f}: {int(hit.sum())} of "
                  f"{len(lost)} such right fixes would re-anchor; {int(bad.sum())} wrong fixes "
                  "would too")  # fmt: skip


if __name__ == "__main__":
    main()
