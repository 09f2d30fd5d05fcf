"""Site presets (after the paper's four sites) and scales.

Presets (``SITE_PRESETS``), each a set of layout knobs read by ``site.py``:

- ``pier``: waterfront. A shoreline crosses the site (sea ~30%), concrete piers, large warehouses,
  car parks, a coastal road. Night flight at 150 m AGL (the paper's Pier).
- ``vic``: park. Lawns, tree clusters, winding gravel and paved paths, a pond with an irregular
  shore, sports fields, a pavilion, a car park. 175 m AGL (Vic Park).
- ``city``: urban blocks. A road grid with sidewalks and markings, dense buildings 3-40 m with flat,
  gabled and hipped roofs and rooftop plant, car parks, street trees, small lawns. 100 m (City).
- ``west``: farmland. Large homogeneous fields of crop, bare soil and dry grass, farm tracks, a few
  buildings, tree lines. Flown at 50 m AGL: the paper's observability limit.

Scales (``SCALES``) set the site size, raster/mesh resolution, image resolution and frame counts:
``tiny`` (tests, seconds), ``default`` (``dvc repro`` on a 2-core CPU, minutes), ``paper``
(paper-scale night flights of hundreds of frames).
"""

from __future__ import annotations

SITE_PRESETS: dict[str, dict] = {
    "pier": {
        "night_agl_m": 150.0, "relief_m": 3.0, "water": "shore", "roads": "coastal", "n_buildings": 14,
        "building_size_m": (25.0, 80.0), "building_height_m": (6.0, 25.0), "parking_lots": 4,
        "tree_density": 0.25, "park_fraction": 0.15, "piers": 3, "fields": 0, "ponds": 0,
    },
    "vic": {
        "night_agl_m": 175.0, "relief_m": 5.0, "water": "pond", "roads": "perimeter", "n_buildings": 5,
        "building_size_m": (10.0, 30.0), "building_height_m": (3.0, 12.0), "parking_lots": 2,
        "tree_density": 1.0, "park_fraction": 0.8, "piers": 0, "fields": 0, "ponds": 2,
    },
    "city": {
        "night_agl_m": 100.0, "relief_m": 2.0, "water": "none", "roads": "grid", "n_buildings": 90,
        "building_size_m": (10.0, 45.0), "building_height_m": (3.0, 40.0), "parking_lots": 5,
        "tree_density": 0.35, "park_fraction": 0.1, "piers": 0, "fields": 0, "ponds": 1,
    },
    "west": {
        "night_agl_m": 50.0, "relief_m": 4.0, "water": "none", "roads": "farm", "n_buildings": 4,
        "building_size_m": (12.0, 35.0), "building_height_m": (4.0, 10.0), "parking_lots": 0,
        "tree_density": 0.12, "park_fraction": 0.0, "piers": 0, "fields": 12, "ponds": 1,
    },
}  # fmt: skip

SCALES: dict[str, dict] = {
    "tiny": {
        "extent_m": 240.0, "cell_m": 0.5, "mesh_m": 2.0, "rgb_scale": 0.12, "thermal_scale": 0.5,
        "mapping_agl_m": 90.0, "mapping_overlap": (0.7, 0.55), "n_pairs": 8, "night_length_m": 300.0,
        "night_spacing_m": 40.0,
    },
    "default": {
        "extent_m": 400.0, "cell_m": 0.25, "mesh_m": 1.0, "rgb_scale": 0.25, "thermal_scale": 1.0,
        "mapping_agl_m": 120.0, "mapping_overlap": (0.7, 0.55), "n_pairs": 30, "night_length_m": 1500.0,
        "night_spacing_m": 25.0,
    },
    "paper": {
        "extent_m": 1000.0, "cell_m": 0.25, "mesh_m": 1.0, "rgb_scale": 0.5, "thermal_scale": 1.0,
        "mapping_agl_m": 150.0, "mapping_overlap": (0.8, 0.7), "n_pairs": 400, "night_length_m": 2600.0,
        "night_spacing_m": 5.0,
    },
}  # fmt: skip
