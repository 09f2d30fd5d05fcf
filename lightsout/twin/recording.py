"""The twin's rerun recording: the world coloured by class, flight paths, cameras and sample frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from ..recording import class_colors, log_site_flights, open_recording
from .generate import load_site
from .world import MATERIAL_CLASS, TERRAIN, build_mesh


def record_site(site_dir: Path, path: Path, frames_per_flight: int = 4) -> Path:
    site = load_site(site_dir)
    rec = open_recording("lightsout_twin", path)
    mesh = build_mesh(site, night=False)
    v, f, mat = mesh["vertices"], mesh["triangles"], mesh["material"]
    # per-vertex class: terrain vertices look up the raster, object vertices take their triangle's class
    vcls = np.zeros(len(v), np.uint8)
    terr = mat == TERRAIN
    tv = np.unique(f[terr])
    r, c = site.world_to_cell(v[tv, 0], v[tv, 1])
    vcls[tv] = MATERIAL_CLASS[site.material[r, c]]
    ov = f[~terr].ravel()
    vcls[ov] = np.repeat(MATERIAL_CLASS[mat[~terr]], 3)
    rec.log(
        "world/site/mesh",
        rr.Mesh3D(
            vertex_positions=v.astype(np.float32),
            triangle_indices=f.astype(np.uint32),
            vertex_colors=class_colors(vcls),
        ),
        static=True,
    )
    log_site_flights(rec, Path(site_dir), frames_per_flight)
    rec.flush()
    rec.disconnect()
    return path
