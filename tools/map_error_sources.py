"""Where a twin site's night localisation error comes from, with the true class maps: the
pipeline's map against an oracle map (the twin's true surface pruned to class transitions,
also thinned), onboard against true attitude and height. Prints RMSE_2D, median, the share
of frames > 5 m and the mean error vector of the frames within 5 m per combination. Example (docs/mapping.md, "Gap fill")::

    python tools/map_error_sources.py data/sites/pier data/map/pier/map/map
    python tools/map_error_sources.py data/sites/vic data/map/vic/map/map --thin   # no thinning
    python tools/map_error_sources.py data/sites/vic data/map/vic/map/map --label-offsets
"""

from __future__ import annotations

import argparse

import numpy as np
import yaml
from scipy.spatial import cKDTree

from lightsout import taxonomy as tx
from lightsout.flight import read_flight
from lightsout.geometry.geodesy import LocalFrame
from lightsout.localization.localize import frame_inputs
from lightsout.localization.search import Localizer, thin_points
from lightsout.semantic_map import SemanticMap, read_map
from lightsout.twin import sample_surface_points


def oracle_map(site: str) -> SemanticMap:
    xyz, cls = sample_surface_points(site, spacing_m=0.25)
    edge = np.any(cls[cKDTree(xyz).query(xyz, k=9)[1]] != cls[:, None], axis=1)
    o = yaml.safe_load(open(f"{site}/site.yaml"))["origin"]
    return SemanticMap(xyz[edge], cls[edge], LocalFrame(o["lat0"], o["lon0"], o["h0"]))


def label_offsets(m: SemanticMap, site: str) -> str:
    """Where the map's mislabelled points lie: per class, the mean vector (east, north) from each
    map point that class whose true class differs to the nearest true point of it (one line)."""
    xyz, cls = sample_surface_points(site, spacing_m=0.25)
    true = cls[cKDTree(xyz[:, :2]).query(m.xyz[:, :2])[1]]
    wrong = m.cls != true
    out = [f"{wrong.mean():.1%} of the map's points are mislabelled;"]
    for c in np.unique(m.cls):
        sel = wrong & (m.cls == c)
        if sel.sum() < 50 or not (cls == c).any():
            continue
        ref = xyz[cls == c, :2]
        d, k = cKDTree(ref).query(m.xyz[sel, :2])
        v = (ref[k] - m.xyz[sel, :2]).mean(0)
        out.append(f"{tx.CLASSES[c].name}: {sel.sum()} to the true class {v[0]:+.2f} east"
                   f" {v[1]:+.2f} north m (median distance {np.median(d):.2f} m)")  # fmt: skip
    return " ".join(out)


def run(m: SemanticMap, flight, true_attitude: bool) -> np.ndarray:
    R_t, C_t = flight.camera_pose("thermal", flight.truth)
    truth = flight.truth[["x_m", "y_m"]].to_numpy(float)
    loc = Localizer(m, None, {})
    errs = []
    for i, fr in enumerate(frame_inputs(flight, "thermal", None)):
        if true_attitude:
            fr.R_enu_from_cam, fr.height_m = R_t[i], C_t[i, 2]
        xy = loc.localize(fr).xy
        errs.append(xy - truth[i] if np.all(np.isfinite(xy)) else np.full(2, np.nan))
    return np.array(errs)  # (n, 2) error vectors, east and north


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", help="a twin site folder")
    ap.add_argument("map", help="the pipeline's map folder for it (map.yaml + map.ply)")
    ap.add_argument("--thin", type=float, nargs="*", default=[2.0, 8.0], help="oracle voxels (m)")
    ap.add_argument("--label-offsets", action="store_true",
                    help="only where the map's mislabelled points lie, per class")  # fmt: skip
    a = ap.parse_args()
    if a.label_offsets:
        print(label_offsets(read_map(a.map), a.site))  # noqa: T201
        return
    flight = read_flight(f"{a.site}/flights/night")
    oracle = oracle_map(a.site)
    maps = [("pipeline", read_map(a.map)), ("oracle", oracle)]
    for v in a.thin:
        keep = thin_points(oracle.xyz, oracle.cls, v)
        maps.append(
            (f"oracle/{v:g}m", SemanticMap(oracle.xyz[keep], oracle.cls[keep], oracle.frame))
        )
    for name, m in maps:
        for true_att in (False, True):
            ev = run(m, flight, true_att)
            e = np.linalg.norm(ev, axis=1)
            # the mean error vector over the frames within 5 m: an error the frames share
            near = ev[e < 5]
            print(  # noqa: T201
                f"{name:12s} map ({len(m):6d} points), {'true' if true_att else 'onboard'} attitude: "
                f"RMSE_2D {np.sqrt(np.nanmean(e**2)):5.2f} m, median {np.nanmedian(e):5.2f} m, "
                f"> 5 m {np.mean(e > 5):.0%}, mean error within 5 m east {near[:, 0].mean():+.2f}"
                f" north {near[:, 1].mean():+.2f} m"
            )


if __name__ == "__main__":
    main()
