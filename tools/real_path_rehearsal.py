"""What the real-data path costs: one of the pipeline's twin sites, run again as if it were real.

The site is written as DJI folders (``lightsout twin-export``), ingested as a real site
(``lightsout.ingest.site``: no labels, depth or boresight; the night flight denied its GNSS with the
twin's own drift fraction), and run through the pipeline's reconstruct, fuse, localize and track
calls with the run's own teacher, student and stage parameters. Printed beside the twin path's
figures from the same run, on the same night frames::

    python tools/real_path_rehearsal.py --run RUN --site city --out W [--boresight HOW]

``RUN`` is a repository clone where ``dvc repro`` has run (its ``params.yaml`` and ``data/``).
The real path's night flight is given the twin's own onboard prior and barometric height in place
of deny-gnss's prior and the GNSS height, so both paths localise from the same onboard data and
differ only in what the real path loses: JPEG compression, metadata rounding, a map rebuilt from
the exported photos, and the RGB-thermal boresight, which DJI metadata does not carry.
``--boresight`` says where the real path's comes from: ``calibrated`` (the export's
calibration.yaml carries the twin's mountings, as a calibrated user's would), ``clicks`` (no
mountings exported: ingest fits it to the 40 exported clicks, ``lightsout.ingest.boresight``), or
``identity`` (no mountings, nothing fitted).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from lightsout import setup_logging
from lightsout.flight import read_flight
from lightsout.ingest.dji_export import export_site, ingest_site_conf
from lightsout.ingest.site import ingest_site
from lightsout.localization import stage as loc_stage
from lightsout.mapping import stage as map_stage
from lightsout.tracking import fuse_track


def _same_prior(twin_night: Path, real_night: Path) -> None:
    """Give the real path's night flight the twin's onboard prior and barometric height.

    deny-gnss draws its own prior, and ingest takes the height from GNSS; with the twin's, the two
    paths localise from the same onboard data and differ only in what the real path loses.
    """
    twin = read_flight(twin_night).frames.reset_index(drop=True)
    real = read_flight(real_night)
    frames = real.frames.reset_index(drop=True)
    if len(frames) != len(twin):
        raise ValueError(f"{real_night}: {len(frames)} frames, the twin's night has {len(twin)}")
    for col in ("x_m", "y_m", "height_m"):
        frames[col] = twin[col].to_numpy()
    lat, lon, _ = real.frame.enu_to_geodetic(frames[["x_m", "y_m", "z_m"]].to_numpy())
    frames["lat"], frames["lon"] = lat, lon
    frames.to_csv(real_night / "frames.csv", index=False, float_format="%.10g")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, required=True, help="a clone where dvc repro has run")
    p.add_argument("--site", default="city")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--boresight", choices=("calibrated", "clicks", "identity"), default="calibrated",
                   help="the real path's boresight: calibration file, fitted to the clicks, none")  # fmt: skip
    a = p.parse_args()
    setup_logging()
    params = yaml.safe_load((a.run / "params.yaml").read_text())
    d = a.run / "data"
    twin_site = d / "sites" / a.site
    night_meta = read_flight(twin_site / "flights" / "night").meta
    t0 = time.perf_counter()
    calibrated = a.boresight == "calibrated"
    dji = export_site(twin_site, a.out / "dji", overwrite=True, boresight=calibrated)
    real = a.out / "sites" / f"{a.site}_real"
    drift = float(night_meta["vio_drift_fraction"])
    ingest_site(
        {
            **ingest_site_conf(dji),
            "deny_gnss": {"drift_per_m": drift},
            "boresight": "off" if a.boresight == "identity" else "auto",
        },
        real,
    )
    R_twin = read_flight(twin_site / "flights" / "night").mountings["thermal"].R_gimbal_from_cam
    R_real = read_flight(real / "flights" / "night").mountings["thermal"].R_gimbal_from_cam
    c = (np.trace(R_real.T @ R_twin) - 1) / 2
    axis = R_real[:, 2] @ R_twin[:, 2]
    print(
        f"boresight ({a.boresight}): {np.degrees(np.arccos(np.clip(c, -1, 1))):.3f} deg from the "
        f"twin's, optical axis {np.degrees(np.arccos(np.clip(axis, -1, 1))):.3f} deg"
    )
    _same_prior(twin_site / "flights" / "night", real / "flights" / "night")
    print(f"export + ingest: {time.perf_counter() - t0:.0f} s")
    rec = a.out / "map" / "reconstruction"
    r = params["reconstruct"]
    map_stage.reconstruct_flight(r["conf"], r["dense_conf"], real / "flights" / "day_mapping", rec)
    teacher = d / "seg" / "teacher" / "train" / "best.pt"
    student = d / "seg" / "student" / "train" / "best.pt"
    confusion = d / "seg" / "student" / "confusion" / "confusion.json"
    mp = a.out / "map" / "map"
    map_stage.fuse_flight(
        params["fuse"]["conf"], rec, real / "flights" / "day_mapping", teacher, mp
    )
    loc = a.out / "loc"
    night = real / "flights" / "night"
    loc_stage.localize_flight(
        params["localize"]["conf"], night, mp / "map", student, confusion, loc
    )
    trk = a.out / "track"
    fuse_track.main(
        params["track"]["conf"], loc / "estimates.csv", night, trk, overwrite=True,
        map_dir=mp / "map", labels_dir=loc / "segmentation" / "labels", confusion_path=confusion,
    )  # fmt: skip
    print(f"all: {time.perf_counter() - t0:.0f} s\n")

    def rec_row(path: Path) -> dict:
        rep = yaml.safe_load((path / "report.yaml").read_text())
        keys = ("num_registered_images", "mean_reprojection_error_px", "centre_residual_rmse_m")
        return dict(
            zip(("registered", "reproj_px", "gps_resid_m"), map(rep.get, keys), strict=True)
        )

    def kept(path: Path) -> float | None:
        return yaml.safe_load((path / "fusion.yaml").read_text())["prune"]["kept_fraction"]

    rows = []
    for name, base in (("twin path", None), ("real path", a.out)):
        rdir = d / "map" / a.site / "reconstruction" if base is None else rec
        mdir = d / "map" / a.site / "map" if base is None else mp
        ldir = d / "loc" / a.site if base is None else loc
        tdir = d / "track" / a.site if base is None else trk
        m = json.loads((ldir / "metrics.json").read_text())
        cmp_ = pd.read_csv(tdir / "comparison.csv").set_index("track")
        rows.append(
            {
                "path": name,
                **rec_row(rdir),
                "kept": kept(mdir),
                "fixes_rmse": m.get("rmse_2d_m"),
                "fixes_median": m.get("error_median_m"),
                **{
                    f"{t}_rmse": cmp_.loc[t, "rmse_2d_m"]
                    for t in ("drift_only", "closed_loop")
                    if t in cmp_.index
                },
                "closed_loop_median": cmp_.loc["closed_loop", "median_2d_m"]
                if "closed_loop" in cmp_.index
                else None,
            }
        )
    print(pd.DataFrame(rows).to_string(index=False, float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
