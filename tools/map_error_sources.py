"""Where a twin site's night localisation error comes from, with the true class maps: the
pipeline's map against an oracle map (the twin's true surface pruned to class transitions,
also thinned), onboard against true attitude and height. Prints RMSE_2D, median and the share
of frames > 5 m per combination. Example (docs/mapping.md, "Gap fill")::

    python tools/map_error_sources.py data/sites/pier data/map/pier/map/map
"""

from __future__ import annotations

import argparse

import numpy as np
import yaml
from scipy.spatial import cKDTree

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


def run(m: SemanticMap, flight, true_attitude: bool) -> np.ndarray:
    R_t, C_t = flight.camera_pose("thermal", flight.truth)
    truth = flight.truth[["x_m", "y_m"]].to_numpy(float)
    loc = Localizer(m, None, {})
    errs = []
    for i, fr in enumerate(frame_inputs(flight, "thermal", None)):
        if true_attitude:
            fr.R_enu_from_cam, fr.height_m = R_t[i], C_t[i, 2]
        xy = loc.localize(fr).xy
        errs.append(np.linalg.norm(xy - truth[i]) if np.all(np.isfinite(xy)) else np.nan)
    return np.array(errs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("site", help="a twin site folder")
    ap.add_argument("map", help="the pipeline's map folder for it (map.yaml + map.ply)")
    ap.add_argument("--thin", type=float, nargs="*", default=[2.0, 8.0], help="oracle voxels (m)")
    a = ap.parse_args()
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
            e = run(m, flight, true_att)
            print(  # noqa: T201
                f"{name:12s} map ({len(m):6d} points), {'true' if true_att else 'onboard'} attitude: "
                f"RMSE_2D {np.sqrt(np.nanmean(e**2)):5.2f} m, median {np.nanmedian(e):5.2f} m, "
                f"> 5 m {np.mean(e > 5):.0%}"
            )


if __name__ == "__main__":
    main()
