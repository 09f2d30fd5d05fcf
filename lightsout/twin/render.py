"""Rendering the twin by ray casting: daytime RGB, and thermal by day and by night.

Each render returns the image together with exact per-pixel class labels and z-depth.

RGB: albedo from the surface material, varied per object/patch and by a world-anchored texture
(stable SIFT features), lit by the sun with cast shadows (a second ray per pixel toward the sun) and
by sky light; then a camera model (exposure, vignetting, blur, noise, gamma, 8 bits).

Thermal (``THERMAL_DEFAULTS``): the surface temperature follows a per-material diurnal model
relative to the air temperature:

    dT(t) = dT_night + (dT_day - dT_night) * g(t; tau)

where ``g`` is the solar forcing (sunrise to sunset) low-pass filtered with the material's thermal
inertia ``tau`` and normalised to 1 at 15:00 and 0 at 23:00, so ``dT_day``/``dT_night`` are the
afternoon and late-night contrasts and ``tau`` sets how fast a surface follows the sun (grass fast,
pavement and water slowly). Surfaces in shadow at the time of a day flight lose part of their solar
gain. Foliage (tree crowns and shrubs) also carries ``foliage_texture_K``: a leaf-cluster texture
whose amplitude goes from its day value to its night value with the foliage's own ``g`` (by day
sunlit and self-shaded leaves of one crown differ by kelvins; at night the crown is near the air
temperature and varies less), so a crown is mottled where a lawn of the same mean is smooth.
The sensor sees the radiance ``eps * T^4 + (1 - eps) * T_sky^4`` (a cold clear sky mirrored by
low-emissivity metal), blurred by the optics, with NETD noise, fixed-pattern column and pixel noise,
vignetting ("narcissus") and automatic gain control to 8 bits (1st-99th percentile stretch) or 16
bits (centi-kelvin counts).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import merge_conf
from ..geometry.camera import Camera
from .materials import MATERIALS
from .noise import fbm
from .world import World

_ALBEDO = np.array([m.albedo for m in MATERIALS] + [(0.5, 0.6, 0.8)], np.float32)  # last: sky
_TINT = np.array([m.tint for m in MATERIALS] + [0.0], np.float32)
_TEX = np.array([m.texture for m in MATERIALS] + [0.0], np.float32)
_TEX_M = np.array([m.texture_m for m in MATERIALS] + [1.0], np.float32)
_DT_DAY = np.array([m.dT_day for m in MATERIALS] + [0.0], np.float32)
_DT_NIGHT = np.array([m.dT_night for m in MATERIALS] + [0.0], np.float32)
_TAU = np.array([m.tau_h for m in MATERIALS] + [1.0], np.float32)
_EPS = np.array([m.emissivity for m in MATERIALS] + [1.0], np.float32)
_SIGMA = np.array([m.sigma_K for m in MATERIALS] + [0.0], np.float32)
_CAR_COLOURS = np.array(
    [
        [0.8, 0.8, 0.8],
        [0.05, 0.05, 0.05],
        [0.45, 0.45, 0.47],
        [0.5, 0.05, 0.04],
        [0.05, 0.12, 0.4],
        [0.6, 0.55, 0.4],
    ],
    np.float32,
)
_SKY = len(MATERIALS)

THERMAL_DEFAULTS = {
    "air_mean_C": 17.0,  # daily mean air temperature (early summer, as in the paper's flights)
    "air_amplitude_C": 6.0,  # half the diurnal range; peak at 15:00
    "sunrise_h": 5.5,
    "sunset_h": 21.0,
    "sky_depression_K": 22.0,  # clear-sky brightness temperature below the air
    "shadow_loss": 0.55,  # fraction of solar gain lost in shadow
    "warm_engine_K": 12.0,  # a recently driven vehicle's extra warmth at night
    "texture_K": 0.35,  # within-surface variation, in units of the material's sigma_K
    # leaf-cluster texture of tree crowns and shrubs, peak amplitude (K) [by day, at night]; the
    # crowns are the paper's easiest thermal class (77.6% IoU), mottled by sunlit and shaded
    # leaves, where [0, 0] left them smoother than lawn (docs/twin.md, "Foliage texture")
    "foliage_texture_K": [4.0, 1.0],
    "blur_px": 0.8,  # optical PSF sigma at 640x512
    "netd_K": 0.05,  # NETD of the H20T: <= 50 mK
    "fpn_column_K": 0.08,
    "fpn_pixel_K": 0.05,
    "vignetting_K": 0.6,  # colder centre than corners (narcissus / lens housing)
    "agc": "8bit",  # "8bit" (percentile stretch, as displayed) or "16bit" (centi-kelvin)
    "agc_percentiles": [1.0, 99.0],
}

RGB_DEFAULTS = {
    "ambient": 0.35,  # sky light relative to direct sun
    "haze": 0.02,
    "vignetting": 0.12,
    "blur_px": 0.5,
    "noise": 0.008,
    "exposure_percentile": 97.0,
}


def sun_direction(time_h: float, conf: dict | None = None) -> tuple[np.ndarray, float]:
    """Unit vector toward the sun in ENU and its elevation (deg) for a local solar time in hours."""
    c = merge_conf(THERMAL_DEFAULTS, conf or {}, "thermal")
    day = (time_h - c["sunrise_h"]) / (c["sunset_h"] - c["sunrise_h"])
    elev = math.radians(max(2.0, 62.0 * math.sin(math.pi * min(max(day, 0.0), 1.0))))
    az = math.radians(
        60.0 + 240.0 * min(max(day, 0.0), 1.0)
    )  # from north, clockwise: NE at dawn, NW at dusk
    d = np.array([math.sin(az) * math.cos(elev), math.cos(az) * math.cos(elev), math.sin(elev)])
    return d, math.degrees(elev)


def air_temperature(time_h: float, conf: dict) -> float:
    return conf["air_mean_C"] + conf["air_amplitude_C"] * math.cos(
        2 * math.pi * (time_h - 15.0) / 24.0
    )


def _forcing(t: np.ndarray, conf: dict) -> np.ndarray:
    day = (t % 24 - conf["sunrise_h"]) / (conf["sunset_h"] - conf["sunrise_h"])
    return np.where((day > 0) & (day < 1), np.sin(np.pi * np.clip(day, 0, 1)), 0.0)


def solar_gain(time_h: float, tau_h: np.ndarray, conf: dict) -> np.ndarray:
    """g(t; tau) for each tau: filtered forcing, normalised to 1 at 15:00 and 0 at 23:00."""
    tau_h = np.atleast_1d(np.asarray(tau_h, float))
    grid = np.arange(-48.0, 0.0 + 1e-9, 0.05)  # 48 h of history, periodic forcing

    def filtered(t):
        w = np.exp(grid[None, :] / tau_h[:, None]) / tau_h[:, None]
        return (w * _forcing(t + grid, conf)[None, :]).sum(1) * 0.05

    g_day, g_night = filtered(15.0), filtered(23.0)
    return np.clip((filtered(time_h) - g_night) / np.maximum(g_day - g_night, 1e-6), -0.3, 1.5)


@dataclass
class Frame:
    """One rendered frame: image, exact labels (uint8, IGNORE = no hit) and z-depth (m, NaN = no hit)."""

    image: np.ndarray
    labels: np.ndarray
    depth: np.ndarray
    temperature_C: np.ndarray | None = None


def _rays(
    camera: Camera, R_world_from_cam: np.ndarray, centre: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d_cam = _pixel_rays_cached(camera)
    d_world = d_cam.reshape(-1, 3) @ np.asarray(R_world_from_cam).T
    origins = np.broadcast_to(np.asarray(centre, float), d_world.shape)
    return origins, d_world, d_cam.reshape(-1, 3)[:, 2]


_RAY_CACHE: dict[Camera, np.ndarray] = {}
_RAY_LOCK = threading.Lock()


def _pixel_rays_cached(camera: Camera) -> np.ndarray:
    with _RAY_LOCK:  # frames may render on several threads (twin.generate)
        rays = _RAY_CACHE.get(camera)
        if rays is None:
            if len(_RAY_CACHE) > 8:
                _RAY_CACHE.clear()
            rays = _RAY_CACHE[camera] = camera.pixel_rays()
        return rays


def _texture(world: World, hit: dict, seed_salt: int) -> np.ndarray:
    """World-anchored fbm in [0, 1) at the hit points, at each material's feature size; walls use (x+y, z)."""
    p, n, mat = hit["point"], hit["normal"], hit["material"]
    vertical = np.abs(n[:, 2]) < 0.5
    u = np.where(vertical, p[:, 0] + p[:, 1], p[:, 0])
    v = np.where(vertical, p[:, 2] * 1.7, p[:, 1])
    scale = _TEX_M[np.minimum(mat, _SKY)]
    out = np.zeros(len(p), np.float32)
    for s in np.unique(scale):
        sel = scale == s
        out[sel] = fbm(u[sel], v[sel], float(s) * 2.0, world.site.seed * 13 + seed_salt, octaves=4)
    return out


def _in_shadow(world: World, hit: dict, ok: np.ndarray, sun: np.ndarray) -> np.ndarray:
    """(N,) bool: hit points (where ``ok``) from which a ray toward the sun meets the world."""
    out = np.zeros(len(ok), bool)
    out[ok] = world.occluded(
        hit["point"][ok] + hit["normal"][ok] * 0.05, np.broadcast_to(sun, (int(ok.sum()), 3)).copy()
    )
    return out


def render_rgb(
    world: World,
    camera: Camera,
    R_world_from_cam: np.ndarray,
    centre: np.ndarray,
    time_h: float,
    seed: int,
    conf: dict | None = None,
) -> Frame:
    """Render a daytime RGB frame with sun shading and cast shadows.

    Args:
        world: the day world.
        camera: the RGB camera (any resolution).
        R_world_from_cam: (3, 3) rotation, cv camera axes to ENU.
        centre: (3,) camera centre in ENU.
        time_h: local solar time (sets the sun).
        seed: sensor-noise seed (the scene itself is fixed by the site seed).
    """
    c = merge_conf(RGB_DEFAULTS, conf or {}, "rgb")
    origins, dirs, zc = _rays(camera, R_world_from_cam, centre)
    hit = world.cast(origins, dirs)
    ok = np.isfinite(hit["t"])
    mat = np.where(ok, hit["material"], _SKY).astype(np.int64)
    key = hit["key"]
    albedo = _ALBEDO[mat].copy()
    r1 = world.object_random(key, 1)
    r2 = world.object_random(key, 2)
    r3 = world.object_random(key, 3)
    tint = np.stack([r1, r2, r3], -1) - 0.5
    albedo *= 1 + _TINT[mat][:, None] * (0.6 * tint + 1.2 * (r1[:, None] - 0.5))
    car = mat == MATERIALS_INDEX["car_body"]
    if car.any():
        albedo[car] = _CAR_COLOURS[
            (r1[car] * len(_CAR_COLOURS)).astype(int) % len(_CAR_COLOURS)
        ] * (0.8 + 0.4 * r2[car, None])
    tex = _texture(world, hit, 0)
    albedo *= (1 + _TEX[mat] * 2 * (tex - 0.5))[:, None]
    # mowing stripes on lawns and crop rows in fields: direction fixed per patch
    stripes = np.isin(mat, [MATERIALS_INDEX["lawn"], MATERIALS_INDEX["crop"]])
    if stripes.any():
        ang = r3[stripes] * np.pi
        p = hit["point"][stripes]
        period = np.where(mat[stripes] == MATERIALS_INDEX["lawn"], 6.0, 1.6)
        s = np.sin(2 * np.pi * (p[:, 0] * np.cos(ang) + p[:, 1] * np.sin(ang)) / period)
        albedo[stripes] *= (1 + 0.12 * np.sign(s))[:, None]
    sun, elev = sun_direction(time_h)
    lit = ok & ~_in_shadow(world, hit, ok, sun)
    cos_sun = np.clip(hit["normal"] @ sun, 0, 1)
    sky_view = 0.6 + 0.4 * np.clip(hit["normal"][:, 2], 0, 1)
    shade = c["ambient"] * sky_view + lit * cos_sun
    water = mat == MATERIALS_INDEX["water"]
    shade[water] = c["ambient"] + 0.5 * cos_sun[water]  # water: little diffuse light, mostly sky
    radiance = albedo * shade[:, None]
    radiance[~ok] = _ALBEDO[_SKY]
    radiance = radiance + c["haze"]
    img = radiance.reshape(camera.height, camera.width, 3)
    img = img * _vignette(camera, c["vignetting"])[..., None]
    rng = np.random.default_rng(seed)
    exposure = 0.9 / max(float(np.percentile(img, c["exposure_percentile"])), 1e-3)
    img = np.clip(img * exposure, 0, None)
    if c["blur_px"] > 0:
        img = cv2.GaussianBlur(
            img.astype(np.float32), (0, 0), c["blur_px"] * max(camera.width / 1000, 0.5)
        )
    img = np.clip(img, 0, 1) ** (1 / 2.2) + rng.normal(0, c["noise"], img.shape)
    image = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    depth = (
        np.where(ok, hit["t"] * zc, np.nan).reshape(camera.height, camera.width).astype(np.float32)
    )
    return Frame(image, hit["cls"].reshape(camera.height, camera.width), depth)


MATERIALS_INDEX = {m.name: i for i, m in enumerate(MATERIALS)}
_FOLIAGE = [MATERIALS_INDEX["tree_leaf"], MATERIALS_INDEX["shrub"]]


def _foliage_amplitudes(conf: dict) -> tuple[float, float]:
    amps = conf["foliage_texture_K"]
    if len(amps) != 2 or min(amps) < 0:
        raise ValueError(
            f"thermal.foliage_texture_K must be [day, night] amplitudes >= 0 K, got {amps}"
        )
    return float(amps[0]), float(amps[1])


def _vignette(camera: Camera, strength: float) -> np.ndarray:
    v, u = np.mgrid[0 : camera.height, 0 : camera.width].astype(np.float32)
    r2 = ((u - camera.cx) ** 2 + (v - camera.cy) ** 2) / (
        0.25 * (camera.width**2 + camera.height**2)
    )
    return 1 - strength * r2


def surface_temperature(
    world: World, hit: dict, time_h: float, conf: dict, shadowed: np.ndarray | None
) -> np.ndarray:
    """Physical surface temperature (deg C) at hit points (NaN for misses)."""
    ok = np.isfinite(hit["t"])
    mat = np.where(ok, hit["material"], _SKY).astype(np.int64)
    t_air = air_temperature(time_h, conf)
    gains = solar_gain(time_h, _TAU, conf)  # per material
    g = gains[mat]
    dT = _DT_NIGHT[mat] + (_DT_DAY[mat] - _DT_NIGHT[mat]) * g
    if shadowed is not None:
        dT -= (
            conf["shadow_loss"]
            * shadowed
            * np.clip(_DT_DAY[mat] - _DT_NIGHT[mat], 0, None)
            * np.clip(g, 0, 1)
        )
    key = hit["key"]
    u = world.object_random(key, 11)
    dT += _SIGMA[mat] * math.sqrt(3) * (2 * u - 1)  # between-object spread, std = sigma_K
    tex = _texture(world, hit, 5)
    dT += conf["texture_K"] * _SIGMA[mat] * 2 * (tex - 0.5) * 2
    leaf = np.isin(mat, _FOLIAGE)
    day_k, night_k = _foliage_amplitudes(conf)
    if leaf.any() and (day_k or night_k):
        sun_share = np.clip(g[leaf], 0, 1)
        amp = night_k + (day_k - night_k) * sun_share
        leaf_hit = {k: hit[k][leaf] for k in ("point", "normal", "material")}
        dT[leaf] += amp * 2 * (_texture(world, leaf_hit, 7) - 0.5)  # in [-amp, amp)
    # vehicles that have been driven recently carry warm engines and tyres
    veh = np.isin(mat, [MATERIALS_INDEX["car_body"], MATERIALS_INDEX["car_glass"]])
    if veh.any():
        objs = world.site.objects
        warm = np.array(
            [objs[k].get("engine_warm", False) if 0 <= k < len(objs) else False for k in key[veh]]
        )
        night_w = np.clip(1 - g[veh], 0, 1)
        dT[veh] += warm * conf["warm_engine_K"] * (0.3 + 0.7 * night_w)
    T = t_air + dT
    T[~ok] = np.nan
    return T.astype(np.float32)


def render_thermal(
    world: World,
    camera: Camera,
    R_world_from_cam: np.ndarray,
    centre: np.ndarray,
    time_h: float,
    seed: int,
    conf: dict | None = None,
    fpn_seed: int = 0,
) -> Frame:
    """Render a thermal frame (by day or by night: the time decides) through the sensor model.

    Args:
        world: day or night world.
        camera: thermal camera.
        R_world_from_cam, centre: camera pose (cv axes to ENU; centre in ENU).
        time_h: local time; sets air temperature, solar gain and (by day) shadows.
        seed: temporal-noise seed; ``fpn_seed`` fixes the camera's fixed-pattern noise.
    """
    c = merge_conf(THERMAL_DEFAULTS, conf or {}, "thermal")
    origins, dirs, zc = _rays(camera, R_world_from_cam, centre)
    hit = world.cast(origins, dirs)
    ok = np.isfinite(hit["t"])
    sun, elev = sun_direction(time_h, c)
    shadowed = None
    if _forcing(np.array([time_h]), c)[0] > 0.05:
        shadowed = _in_shadow(world, hit, ok, sun).astype(np.float32)
    T = surface_temperature(world, hit, time_h, c, shadowed)
    mat = np.where(ok, hit["material"], _SKY).astype(np.int64)
    t_sky = air_temperature(time_h, c) - c["sky_depression_K"] + 273.15
    Tk = np.where(ok, T + 273.15, t_sky)
    eps = _EPS[mat]
    T_app = (eps * Tk**4 + (1 - eps) * t_sky**4) ** 0.25 - 273.15  # brightness temperature
    img = T_app.reshape(camera.height, camera.width).astype(np.float32)
    scale = camera.width / 640.0
    if c["blur_px"] > 0:
        img = cv2.GaussianBlur(img, (0, 0), c["blur_px"] * scale)
    rng = np.random.default_rng(seed)
    fpn = np.random.default_rng(fpn_seed)
    img = img + rng.normal(0, c["netd_K"], img.shape).astype(np.float32)
    img = img + fpn.normal(0, c["fpn_column_K"], (1, camera.width)).astype(np.float32)
    img = img + fpn.normal(0, c["fpn_pixel_K"], img.shape).astype(np.float32)
    img = img + c["vignetting_K"] * (1 - _vignette(camera, 1.0))
    if c["agc"] == "16bit":
        image = np.clip((img + 273.15) * 100, 0, 65535).astype(np.uint16)
    elif c["agc"] == "8bit":
        lo, hi = np.percentile(img, c["agc_percentiles"])
        image = (np.clip((img - lo) / max(hi - lo, 1e-3), 0, 1) * 255 + 0.5).astype(np.uint8)
    else:
        raise ValueError(f"thermal.agc must be '8bit' or '16bit', got {c['agc']!r}")
    depth = (
        np.where(ok, hit["t"] * zc, np.nan).reshape(camera.height, camera.width).astype(np.float32)
    )
    return Frame(
        image,
        hit["cls"].reshape(camera.height, camera.width),
        depth,
        T.reshape(camera.height, camera.width),
    )
