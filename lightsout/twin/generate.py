"""Generate a digital-twin site: the world, its day and night flights, and a recording.

``main(conf, out_dir, overwrite=False) -> Path`` with ``conf`` merged over ``default_conf``:

- ``preset``: one of ``SITE_PRESETS`` (pier, vic, city, west).
- ``scale``: one of ``SCALES`` (tiny, default, paper); ``scale_overrides`` changes single keys of it.
- ``seed``: everything (layout, flights, sensor noise) follows from it and the preset.
- ``preset_overrides``: layout knobs of the preset (see ``presets.py``).
- ``thermal``, ``rgb``: sensor/appearance knobs (``render.THERMAL_DEFAULTS``, ``render.RGB_DEFAULTS``).
- ``onboard``: onboard sensor errors (``flights.ONBOARD_DEFAULTS``).
- ``times_h``: local times of the mapping, pairs and night flights.
- ``pairs_agl_m``: altitude range of the RGB-thermal pairs.
- ``night_agl_m``: override the preset's night altitude (null = the preset's).
- ``recording``: write ``twin.rrd``; ``recording_frames``: frames per flight shown in it.

Output layout: see ``lightsout.flight`` for each flight folder, and the README.
The folder is built under a temporary name and renamed when complete, so a failure never leaves a
half-written site and never destroys the previous one.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import yaml
from tqdm import tqdm

from ..config import ConfigError, merge_conf
from ..flight import FRAME_COLUMNS, Flight, Mounting, write_depth_png, write_flight
from ..geometry.camera import Camera, camera_preset
from ..geometry.geodesy import LocalFrame
from ..geometry.rotations import R_enu_from_cv_dji, small_rotation
from . import flights as fl
from .presets import SCALES, SITE_PRESETS
from .render import RGB_DEFAULTS, THERMAL_DEFAULTS, render_rgb, render_thermal
from .site import Site, generate_site
from .world import World, sample_top_surface, top_surface_height

logger = logging.getLogger(__name__)

default_conf = {
    "preset": "city",
    "scale": "tiny",
    "seed": 0,
    "scale_overrides": {},
    "preset_overrides": {},
    "thermal": {},
    "rgb": {},
    "onboard": {},
    "times_h": {"mapping": 14.0, "pairs": 16.5, "night": 22.5},
    "pairs_agl_m": [30.0, 175.0],
    "night_agl_m": None,
    "recording": True,
    "recording_frames": 4,
}

#: Site origins near the paper's sites (Kingston, Ontario); any origin works.
ORIGINS = {
    "pier": (44.2253, -76.4951, 75.0),
    "vic": (44.2291, -76.4869, 85.0),
    "city": (44.2312, -76.4806, 90.0),
    "west": (44.2500, -76.5800, 95.0),
}

#: The thermal camera's mounting relative to the RGB (reference) camera on the H20T gimbal: a 4 cm
#: baseline and a boresight offset of a few tenths of a degree (values typical of such payloads).
THERMAL_MOUNTING = Mounting(small_rotation(0.30, -0.20, 0.10), np.array([0.04, 0.0, 0.0]))


def resolve_conf(conf: dict | None) -> dict:
    c = merge_conf(default_conf, conf or {}, "twin")
    if c["preset"] not in SITE_PRESETS:
        raise ConfigError(
            f"unknown preset '{c['preset']}'; known presets: {', '.join(SITE_PRESETS)}"
        )
    if c["scale"] not in SCALES:
        raise ConfigError(f"unknown scale '{c['scale']}'; known scales: {', '.join(SCALES)}")
    c["_scale"] = merge_conf(
        SCALES[c["scale"]], c["scale_overrides"], f"twin.scale_overrides({c['scale']})"
    )
    c["_preset"] = merge_conf(
        SITE_PRESETS[c["preset"]], c["preset_overrides"], f"twin.preset_overrides({c['preset']})"
    )
    c["_thermal"] = merge_conf(THERMAL_DEFAULTS, c["thermal"], "twin.thermal")
    c["_rgb"] = merge_conf(RGB_DEFAULTS, c["rgb"], "twin.rgb")
    c["_onboard"] = merge_conf(fl.ONBOARD_DEFAULTS, c["onboard"], "twin.onboard")
    c["times_h"] = merge_conf(default_conf["times_h"], c["times_h"], "twin.times_h")
    return c


def cameras_for(scale: dict) -> dict[str, Camera]:
    rgb = camera_preset("h20t_wide").scaled(scale["rgb_scale"])
    th = camera_preset("h20t_thermal").scaled(scale["thermal_scale"])
    return {"rgb": rgb, "thermal": th}


def render_threads(threads: int | None) -> int:
    """Frames rendered at once: ``threads``, or (None, 0) the CPUs this process may use, up to 4."""
    if threads:
        if int(threads) < 0:
            raise ValueError(f"render threads must be >= 0, got {threads}")
        return int(threads)
    return max(1, min(4, len(os.sched_getaffinity(0))))


def main(
    conf: dict | None, out_dir: str | Path, overwrite: bool = False, threads: int | None = None
) -> Path:
    """Generate a site into ``out_dir`` and return it.

    ``threads``: frames rendered at once (``render_threads``); the files do not depend on it.
    """
    c = resolve_conf(conf)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(
            f"{out} exists and is not empty; pass overwrite=True (CLI: --overwrite) to replace it"
        )
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    t0 = time.perf_counter()
    public = {k: v for k, v in c.items() if not k.startswith("_")}
    logger.info("twin: %s", json.dumps(public))
    site = generate_site(c["preset"], c["_preset"], c["_scale"], c["seed"])
    save_site(site, tmp / "world")
    frame = LocalFrame(*ORIGINS[c["preset"]])
    day, night = World(site, night=False), World(site, night=True)
    t_site = time.perf_counter() - t0
    cams = cameras_for(c["_scale"])
    # The pairs' and night flights' routes and every onboard error are drawn from this stream.
    # The preset is mixed in so that the sites of one seed fly different routes with different
    # drifts: seeded by the seed alone (until session 9), all four default sites drew the same
    # VIO drift fraction (1.26 %) and night routes of one shape.
    rng = np.random.default_rng([c["seed"] + 1000, zlib.crc32(c["preset"].encode())])
    half = site.extent_m / 2
    z_takeoff = float(site.ground_height(np.array([0.0]), np.array([0.0]))[0])
    agl_night = c["night_agl_m"] or c["_preset"]["night_agl_m"]
    sc = c["_scale"]

    plans = {
        "day_mapping": (
            "mapping",
            ["rgb"],
            day,
            c["times_h"]["mapping"],
            fl.mapping_plan(half, cams["rgb"], sc["mapping_agl_m"], tuple(sc["mapping_overlap"])),
        ),
        "day_pairs": (
            "pairs",
            ["rgb", "thermal"],
            day,
            c["times_h"]["pairs"],
            fl.pairs_plan(half, cams["thermal"], int(sc["n_pairs"]), tuple(c["pairs_agl_m"]), rng),
        ),
        "night": (
            "night",
            ["thermal"],
            night,
            c["times_h"]["night"],
            fl.night_plan(
                half, cams["thermal"], agl_night, sc["night_length_m"], sc["night_spacing_m"], rng
            ),
        ),
    }
    timings = {"site_s": round(t_site, 3)}
    for name, (kind, cam_ids, world, t_h, plan) in plans.items():
        if (
            kind != "mapping"
        ):  # the mapping flight may see past the edge; thermal footprints may not
            fl.check_inside(
                plan["xy"],
                half,
                fl.footprint_half_diagonal(cams["thermal"], 1.0) * plan["agl"] * 0.999,
                name,
            )
        t1 = time.perf_counter()
        _fly(
            tmp / "flights" / name,
            name,
            kind,
            cam_ids,
            cams,
            world,
            t_h,
            plan,
            z_takeoff,
            frame,
            c,
            rng,
            render_threads(threads),
        )
        timings[f"{name}_s"] = round(time.perf_counter() - t1, 3)
    site_meta = {
        "schema_version": 1,
        "preset": c["preset"],
        "scale": c["scale"],
        "seed": c["seed"],
        "origin": frame.to_dict(),
        "extent_m": site.extent_m,
        "water_level_m": site.water_level_m,
        "take_off_z_m": z_takeoff,
        "night_agl_m": agl_night,
        "flights": list(plans),
        "conf": public,
        "timings": timings,
    }
    (tmp / "site.yaml").write_text(yaml.safe_dump(site_meta, sort_keys=False))
    if c["recording"]:
        t1 = time.perf_counter()
        from .recording import record_site

        record_site(tmp, tmp / "twin.rrd", frames_per_flight=int(c["recording_frames"]))
        timings["recording_s"] = round(time.perf_counter() - t1, 3)
    timings["total_s"] = round(time.perf_counter() - t0, 3)
    site_meta["timings"] = timings
    (tmp / "site.yaml").write_text(yaml.safe_dump(site_meta, sort_keys=False))
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    logger.info("twin: wrote %s in %.1f s (%s)", out, timings["total_s"], timings)
    return out


def _fly(
    root: Path,
    name: str,
    kind: str,
    cam_ids: list[str],
    cams: dict[str, Camera],
    world: World,
    t_h: float,
    plan: dict,
    z_takeoff: float,
    frame: LocalFrame,
    c: dict,
    rng: np.random.Generator,
    threads: int = 1,
    frame_seed: int | None = None,
    meta: dict | None = None,
) -> None:
    """Write one flight to ``root``. Each frame's temporal noise is seeded by ``frame_seed``
    (default: the site's seed) and the frame's index; the thermal camera's fixed-pattern noise by
    the site's seed alone, so every flight of a site has the same camera. ``meta`` is added to
    the flight's metadata."""
    n = len(plan["xy"])
    frame_seed = c["seed"] if frame_seed is None else int(frame_seed)
    xy = plan["xy"]
    z = z_takeoff + plan["agl"]
    dist = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    times = dist / c["_onboard"]["speed_mps"] if kind != "pairs" else np.arange(n) * 2.0
    truth = {"yaw": plan["yaw"], "pitch": plan["pitch"], "roll": plan["roll"]}
    mountings = {"rgb": Mounting(), "thermal": THERMAL_MOUNTING}
    R_gimbal = R_enu_from_cv_dji(truth["yaw"], truth["pitch"], truth["roll"])
    ob = c["_onboard"]
    if kind == "night":
        att = fl.onboard_attitude(truth, times, ob, rng)
        height = fl.onboard_height(z, ob, rng)
        prior, drift = fl.vio_prior(xy, ob, rng)
        onboard_xyz = np.column_stack([prior, height])
        source = "vio"
    else:
        att = {k: v + rng.normal(0, ob["attitude_white_deg"], n) for k, v in truth.items()}
        onboard_xyz = np.column_stack([xy, z]) + rng.normal(0, 1, (n, 3)) * ob["rtk_sigma_m"]
        height = onboard_xyz[:, 2]
        drift = 0.0
        source = "rtk"
    ids = [f"{i:05d}" for i in range(n)]

    def table(xyz, a, h):
        lat, lon, alt = frame.enu_to_geodetic(xyz)
        return pd.DataFrame({
            "frame_id": ids, "time_s": times, "lat": lat, "lon": lon, "alt_m": alt,
            "x_m": xyz[:, 0], "y_m": xyz[:, 1], "z_m": xyz[:, 2], "height_m": h,
            "aircraft_yaw_deg": a["yaw"] % 360, "aircraft_pitch_deg": np.full(n, -4.0 if kind != "pairs" else 0.0),
            "aircraft_roll_deg": np.zeros(n), "gimbal_yaw_deg": a["yaw"] % 360, "gimbal_pitch_deg": a["pitch"],
            "gimbal_roll_deg": a["roll"],
        })  # fmt: skip

    frames = table(onboard_xyz, att, height)
    frames["position_source"] = source
    true_tab = table(np.column_stack([xy, z]), truth, z)
    true_tab["position_source"] = "truth"
    for cid in cam_ids:
        ext = "png"
        frames[f"image_{cid}"] = [f"images/{cid}/{i}.{ext}" for i in ids]
    flight = Flight(root, name, kind, frame, {k: cams[k] for k in cam_ids}, {k: mountings[k] for k in cam_ids}, frames[FRAME_COLUMNS + [f"image_{k}" for k in cam_ids]], true_tab[FRAME_COLUMNS],
                    {"source": "twin", "time_of_day_h": t_h, "vio_drift_fraction": drift, "agl_m": [float(plan["agl"].min()), float(plan["agl"].max())], **(meta or {})})  # fmt: skip
    write_flight(flight)
    fpn_seed = c["seed"] + 77

    def render_frame(i: int) -> None:
        for cid in cam_ids:
            m = mountings[cid]
            R = R_gimbal[i] @ m.R_gimbal_from_cam
            C = np.array([xy[i, 0], xy[i, 1], z[i]]) + R_gimbal[i] @ m.t_gimbal_from_cam
            t_frame = t_h + times[i] / 3600.0
            seed = int(frame_seed * 100003 + i * 7 + (cid == "thermal"))
            if cams[cid].modality == "rgb":
                f = render_rgb(world, cams[cid], R, C, t_frame, seed, c["rgb"])
                img = f.image[..., ::-1]
            else:
                f = render_thermal(
                    world, cams[cid], R, C, t_frame, seed, c["thermal"], fpn_seed=fpn_seed
                )
                img = f.image
            _write_png(root / "images" / cid / f"{ids[i]}.png", img)
            _write_png(root / "truth" / "labels" / cid / f"{ids[i]}.png", f.labels)
            write_depth_png(root / "truth" / "depth" / cid / f"{ids[i]}.png", f.depth)

    # Each frame is a pure function of its pose and seed, so frames render on `threads` threads
    # with the same result as one by one: numpy's array loops and open3d's ray casts release the
    # GIL. The first frame renders alone, so the ray-casting scene is built and the cameras' ray
    # tables are cached (under a lock) before threads share them.
    bar = tqdm(total=n, desc=f"twin {name}", leave=False,
               disable=not logger.isEnabledFor(logging.INFO))  # fmt: skip
    render_frame(0)
    bar.update()
    with ThreadPoolExecutor(max(1, threads)) as pool:
        for _ in pool.map(render_frame, range(1, n)):
            bar.update()
    bar.close()


#: the last word of ``night_rng``'s seed: never zero, so numpy keeps every word before it
NIGHT_STREAM_TAG = 0x4E494748  # "NIGH"


def night_rng(preset: str, site_seed: int, seed: int) -> np.random.Generator:
    """The stream an extra night flight (``fly_night``) draws its route and onboard errors from.

    The site's own flights draw from ``default_rng([site_seed + 1000, crc32(preset)])``. In
    session 29 this was ``[seed + 1000, crc32(preset), site_seed]``: numpy drops trailing zero
    words of a seed, so over a seed-0 site the night flight of seed ``K`` drew the very numbers a
    seed-``K`` site of that preset draws its own flights from, and seed 0 this site's own. The
    non-zero tag word last keeps every (preset, site seed, seed) on a stream of its own.
    """
    return np.random.default_rng(
        [int(seed) + 1000, zlib.crc32(preset.encode()), int(site_seed), NIGHT_STREAM_TAG]
    )


def fly_night(
    site_dir: str | Path,
    out_dir: str | Path,
    seed: int,
    overwrite: bool = False,
    threads: int | None = None,
    length_m: float | None = None,
    agl_m: float | None = None,
) -> Path:
    """Fly another night flight over a generated site and write it to ``out_dir`` (a flight
    folder, ``lightsout.flight``'s layout, like the site's own ``flights/night``).

    ``length_m``, ``agl_m``: the route's length and the flight's height above take-off
    (default: the site's; a height whose footprint does not fit the site is refused).

    The world, the night's time, the thermal camera (its fixed-pattern noise included) and the
    onboard error model are the site's (``site.yaml``), and so are the altitude and route length
    unless given; the route, the onboard errors (attitude, height, the VIO-like prior and its
    drift fraction) and each frame's temporal noise are drawn from ``seed``. Use it to measure a
    localiser on many flights of one map. Same site and seed, same files.

    The route and onboard errors come from ``night_rng``: a stream of its own, apart from the
    site's (session 30; session 29's seven-flight figures were made on streams that coincided
    with another site's on seed-0 sites, see ``night_rng``).
    """
    site_dir, out = Path(site_dir), Path(out_dir)
    meta_path = site_dir / "site.yaml"
    if not meta_path.exists():
        raise FileNotFoundError(
            f"{site_dir} is not a twin site: {meta_path} is missing (run `lightsout twin`)"
        )
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(
            f"{out} exists and is not empty; pass overwrite=True (CLI: --overwrite) to replace it"
        )
    if int(seed) < 0:
        raise ValueError(f"night flight seed must be >= 0, got {seed}")
    site = load_site(site_dir)  # a real site's folder has no world/: refused here, by name
    site_meta = yaml.safe_load(meta_path.read_text())
    c = resolve_conf(site_meta["conf"])
    if (site.preset, site.seed) != (c["preset"], c["seed"]):
        raise ValueError(
            f"{site_dir}: world/ holds {site.preset} seed {site.seed} but site.yaml says "
            f"{c['preset']} seed {c['seed']}"
        )
    cams = cameras_for(c["_scale"])
    sc = c["_scale"]
    site_agl = c["night_agl_m"] or c["_preset"]["night_agl_m"]
    agl = float(site_agl if agl_m is None else agl_m)
    length = float(sc["night_length_m"] if length_m is None else length_m)
    if agl <= 0 or length <= 0:
        raise ValueError(f"night flight: agl_m and length_m must be > 0, got {agl}, {length}")
    rng = night_rng(c["preset"], c["seed"], int(seed))
    half = site.extent_m / 2
    plan = fl.night_plan(half, cams["thermal"], agl, length, sc["night_spacing_m"], rng)
    fl.check_inside(
        plan["xy"], half, fl.footprint_half_diagonal(cams["thermal"], 1.0) * plan["agl"] * 0.999,
        "night",
    )  # fmt: skip
    frame_seed = int(np.random.SeedSequence([c["seed"], int(seed), 7]).generate_state(1)[0])
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    t0 = time.perf_counter()
    _fly(
        tmp,
        "night",
        "night",
        ["thermal"],
        cams,
        World(site, night=True),
        c["times_h"]["night"],
        plan,
        float(site_meta["take_off_z_m"]),
        LocalFrame(**site_meta["origin"]),
        c,
        rng,
        render_threads(threads),
        frame_seed=frame_seed,
        meta={"site_preset": c["preset"], "site_seed": c["seed"], "night_seed": int(seed)},
    )
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    logger.info(
        "twin: night flight %d over %s to %s in %.1f s", seed, site_dir, out,
        time.perf_counter() - t0,
    )  # fmt: skip
    return out


def _write_png(path: Path, img: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")


def save_site(site: Site, world_dir: Path) -> None:
    """Store the site's ground truth: rasters (npz) and objects (json)."""
    world_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        world_dir / "site.npz", material=site.material, patch=site.patch, height=site.height
    )
    objs = [
        {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in o.items()}
        for o in site.objects
    ]
    meta = {
        "preset": site.preset,
        "seed": site.seed,
        "extent_m": site.extent_m,
        "cell_m": site.cell_m,
        "mesh_m": site.mesh_m,
        "water_level_m": site.water_level_m,
    }
    (world_dir / "objects.json").write_text(json.dumps({"site": meta, "objects": objs}))


def load_site(site_dir: str | Path) -> Site:
    """Read back a site's ground truth written by ``save_site`` (no pickle: npz arrays + json)."""
    wd = Path(site_dir) / "world"
    if not (wd / "site.npz").exists():
        raise FileNotFoundError(
            f"{site_dir} is not a twin site: {wd / 'site.npz'} is missing (run `lightsout twin`)"
        )
    with np.load(wd / "site.npz", allow_pickle=False) as z:
        material, patch, height = z["material"], z["patch"], z["height"]
    d = json.loads((wd / "objects.json").read_text())
    objs = [
        {k: (np.asarray(v) if k == "footprint" else v) for k, v in o.items()} for o in d["objects"]
    ]
    m = d["site"]
    return Site(
        m["preset"],
        m["seed"],
        m["extent_m"],
        m["cell_m"],
        m["mesh_m"],
        material,
        patch,
        height,
        m["water_level_m"],
        objs,
    )


def sample_surface_points(
    site_dir: str | Path, spacing_m: float = 0.5, night: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """True labelled top-surface points of a generated site (an oracle map for tests and evaluation).

    Returns:
        xyz (N, 3) float64 in the site's ENU frame, cls (N,) uint8 class ids.
    """
    return sample_top_surface(World(load_site(site_dir), night=night), spacing_m)


def surface_height_at(site_dir: str | Path, xy: np.ndarray, night: bool = False) -> np.ndarray:
    """True height of a generated site's visible top surface under each point ``xy`` (N, 2), ENU
    metres (NaN off the site), by day unless ``night``: the exact reference for a nadir-mapped
    cloud's heights."""
    return top_surface_height(World(load_site(site_dir), night=night), xy)
