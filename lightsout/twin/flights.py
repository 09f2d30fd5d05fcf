"""Flight plans of the twin and the onboard sensors' errors.

Three flights per site, as the paper flew them:

- ``day_mapping``: a nadir lawnmower over the whole site with the RGB camera, forward/side overlap
  from the scale, plus two perpendicular cross lines (a single straight line leaves the roll about
  the track unconstrained when georeferencing by GPS alone). Positions at RTK accuracy.
- ``day_pairs``: RGB-thermal pairs from the shared gimbal at 30-175 m AGL, random positions and
  headings, nadir within a few degrees: the student's supervision set.
- ``night``: a smooth route of the scale's length at the preset's altitude, thermal only.

Onboard errors (``ONBOARD_DEFAULTS``), justified from sensor specifications:

- RTK positions (day flights): 1 cm + 1 ppm horizontal, 1.5 cm vertical (DJI D-RTK 2 / M350 RTK spec).
- Attitude: a tactical-grade-lite MEMS AHRS fused with GNSS/VIO reaches ~0.05-0.1 deg roll/pitch and
  ~0.2-0.5 deg heading; we draw a per-flight bias (0.1 deg roll/pitch, 0.4 deg yaw, 1 sigma) plus a
  first-order Gauss-Markov wander (0.05 / 0.15 deg, 60 s correlation) and white noise (0.02 deg,
  the gimbal encoder).
- Barometric height: MS5611-class barometers resolve ~10 cm with drifts of metres over tens of
  minutes; we draw a per-flight bias (0.5 m), a random walk (0.3 m over the flight) and white noise
  (0.1 m).
- VIO prior: monocular VIO drifts 1-3% of the distance flown (the paper's figure); we measure the
  true increments in the odometry's body frame, with a scale error, a heading offset, a heading
  drift and random walk, a wandering world-frame velocity error, and white noise of 2% of each
  step. One factor on those errors, within physical bounds, sets the largest error along the
  flight to a uniform draw in ``vio_drift_fraction`` times the distance flown; a route that
  cancels them drifts less (``vio_prior``).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry.camera import Camera

ONBOARD_DEFAULTS = {
    "rtk_sigma_m": [0.01, 0.01, 0.015],
    "attitude_bias_deg": [0.4, 0.1, 0.1],  # yaw, pitch, roll
    "attitude_wander_deg": [0.15, 0.05, 0.05],
    "attitude_wander_tau_s": 60.0,
    "attitude_white_deg": 0.02,
    "baro_bias_m": 0.5,
    "baro_walk_m": 0.3,
    "baro_white_m": 0.1,
    "vio_drift_fraction": [0.01, 0.03],
    "speed_mps": 8.0,
}


# the drift at which ``vio_prior``'s error is drawn, before it is scaled to the drift asked for
VIO_REFERENCE_DRIFT = 0.02
# ``vio_prior``'s body-frame errors, 1 sigma before the common factor: scale, heading offset (rad),
# heading rate (rad per metre flown); and the bounds that factor may not take them past: 3% scale
# (monocular-inertial odometry resolves scale to about 1%), 2 deg of heading offset (a compass- or
# GNSS-aligned start), 4 deg of heading change over the whole flight (gyro-bias drift of a few
# degrees in minutes).
VIO_UNIT = (0.01, math.radians(0.5), 1e-5, 0.01)
VIO_BOUNDS = (0.03, math.radians(2.0), math.radians(4.0), 0.03)
VIO_VELOCITY_CORR_M = 250.0


class FlightPlanError(ValueError):
    """A flight plan that leaves the site or cannot be flown."""


def footprint_half_diagonal(camera: Camera, agl_m: float) -> float:
    """Half the ground diagonal of a nadir image at ``agl_m`` (m)."""
    return 0.5 * agl_m * math.hypot(camera.width / camera.fx, camera.height / camera.fy)


def check_inside(xy: np.ndarray, half_extent: float, margin: np.ndarray | float, what: str) -> None:
    """Refuse a plan whose camera footprints (centre +- ``margin``, per shot or scalar) leave the site."""
    lim = half_extent - np.broadcast_to(np.asarray(margin, float), (len(xy),))
    if np.any(lim <= 0):
        raise FlightPlanError(
            f"{what}: the site ({2 * half_extent:.0f} m) is too small for a footprint margin of {float(np.max(margin)):.0f} m; use a larger scale or a lower altitude"
        )
    bad = np.abs(xy).max(1) > lim + 1e-6
    if bad.any():
        raise FlightPlanError(
            f"{what}: {int(bad.sum())} of {len(xy)} shots see beyond the site (e.g. shot {int(np.argmax(bad))} at {xy[np.argmax(bad)].round(1).tolist()})"
        )


def mapping_plan(
    half: float, camera: Camera, agl_m: float, overlap: tuple[float, float]
) -> dict[str, np.ndarray]:
    """Lawnmower along x with cross lines along y; yaw follows the track (DJI: clockwise from north)."""
    fw = (
        agl_m * camera.width / camera.fx
    )  # across-track footprint (image x along the wing when flying north)
    fh = agl_m * camera.height / camera.fy
    # flying east/west, image "up" points along the track, so the along-track footprint is fh
    line_step = fw * (1 - overlap[1])
    shot_step = fh * (1 - overlap[0])
    lim = half - 0.25 * min(fw, fh)
    ys = np.arange(-lim, lim + 1e-6, line_step)
    xs = np.arange(-lim, lim + 1e-6, shot_step)
    pts, yaws = [], []
    for i, y in enumerate(ys):
        row = xs if i % 2 == 0 else xs[::-1]
        pts += [(x, y) for x in row]
        yaws += [90.0 if i % 2 == 0 else 270.0] * len(row)
    for x in (-lim / 2, lim / 2):
        col = np.arange(-lim, lim + 1e-6, shot_step)
        pts += [(x, y) for y in col]
        yaws += [0.0] * len(col)
    xy = np.array(pts)
    return {
        "xy": xy,
        "agl": np.full(len(xy), agl_m),
        "yaw": np.array(yaws),
        "pitch": np.full(len(xy), -90.0),
        "roll": np.zeros(len(xy)),
    }


def pairs_plan(
    half: float, camera: Camera, n: int, agl_range: tuple[float, float], rng: np.random.Generator
) -> dict[str, np.ndarray]:
    agl = rng.uniform(*agl_range, n)
    margin = np.array([footprint_half_diagonal(camera, a) for a in agl]) * 1.05
    xy = (rng.uniform(-1, 1, (n, 2))) * (half - margin)[:, None]
    return {
        "xy": xy,
        "agl": agl,
        "yaw": rng.uniform(0, 360, n),
        "pitch": -90.0 + np.abs(rng.normal(0, 3, n)),
        "roll": rng.normal(0, 0.5, n),
    }


def night_plan(
    half: float,
    camera: Camera,
    agl_m: float,
    length_m: float,
    spacing_m: float,
    rng: np.random.Generator,
) -> dict[str, np.ndarray]:
    """A smooth random route that turns away from the site's edges; yaw along the track."""
    margin = footprint_half_diagonal(camera, agl_m) + 5.0
    lim = half - margin
    if lim < 20:
        raise FlightPlanError(
            f"night flight at {agl_m:.0f} m AGL needs a site larger than {2 * (margin + 20):.0f} m"
        )
    step = 1.0
    p = rng.uniform(-0.5, 0.5, 2) * lim
    heading = rng.uniform(0, 2 * np.pi)
    turn = 0.0
    path = [p.copy()]
    for _ in range(int(length_m / step)):
        turn = 0.97 * turn + rng.normal(0, 0.004)
        nxt = p + step * np.array([np.cos(heading), np.sin(heading)])
        if np.abs(nxt).max() > lim * 0.9:  # steer back toward the centre
            to_c = math.atan2(-p[1], -p[0])
            diff = (to_c - heading + np.pi) % (2 * np.pi) - np.pi
            heading += np.clip(diff, -0.06, 0.06)
        heading += turn
        p = p + step * np.array([np.cos(heading), np.sin(heading)])
        p = np.clip(p, -lim, lim)
        path.append(p.copy())
    path = np.array(path)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    q = np.arange(0, s[-1], spacing_m)
    xy = np.stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])], -1)
    d = np.gradient(xy, axis=0)
    yaw = (np.degrees(np.arctan2(d[:, 0], d[:, 1])) + 360) % 360  # clockwise from north
    return {
        "xy": xy,
        "agl": np.full(len(xy), agl_m),
        "yaw": yaw,
        "pitch": np.full(len(xy), -90.0),
        "roll": np.zeros(len(xy)),
    }


def _gauss_markov(
    n: int, dt: np.ndarray, sigma: float, tau: float, rng: np.random.Generator
) -> np.ndarray:
    out = np.zeros(n)
    x = rng.normal(0, sigma)
    for i in range(n):
        a = math.exp(-dt[i] / tau)
        x = a * x + rng.normal(0, sigma * math.sqrt(1 - a * a))
        out[i] = x
    return out


def onboard_attitude(
    truth: dict[str, np.ndarray], times: np.ndarray, conf: dict, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Noisy (yaw, pitch, roll) as an onboard AHRS + gimbal encoder would report them."""
    n = len(times)
    dt = np.diff(times, prepend=times[0])
    out = {}
    for i, k in enumerate(("yaw", "pitch", "roll")):
        err = (
            rng.normal(0, conf["attitude_bias_deg"][i])
            + _gauss_markov(
                n, dt, conf["attitude_wander_deg"][i], conf["attitude_wander_tau_s"], rng
            )
            + rng.normal(0, conf["attitude_white_deg"], n)
        )
        out[k] = truth[k] + err
    out["yaw"] = out["yaw"] % 360
    return out


def onboard_height(z_true: np.ndarray, conf: dict, rng: np.random.Generator) -> np.ndarray:
    n = len(z_true)
    walk = np.cumsum(rng.normal(0, conf["baro_walk_m"] / math.sqrt(max(n, 1)), n))
    return (
        z_true + rng.normal(0, conf["baro_bias_m"]) + walk + rng.normal(0, conf["baro_white_m"], n)
    )


def vio_prior(
    xy_true: np.ndarray, conf: dict, rng: np.random.Generator
) -> tuple[np.ndarray, float]:
    """A drifting VIO-like position prior. Returns the prior (N, 2) and its drift fraction.

    The drift fraction is the largest error along the flight over the distance flown: a prior
    that drifts "2% of the distance flown" is never more than that off, and usually most off at
    the end.

    The odometry's error lives in its own body frame, as a real VIO's does. Each true increment
    ``d`` is measured as ``(1 + s) R(theta) d`` plus white noise of 2% of the step per axis, where
    ``s`` is a scale error and ``theta`` a heading error: an offset ``theta_0`` (the heading the
    odometry started from) plus a rate per metre flown plus a random walk of 0.002 rad per step.
    On top, a world-frame velocity error (1% of the step, Gauss-Markov, correlated over
    ``VIO_VELOCITY_CORR_M`` of flight: the slowly wandering bias of an odometry over poor
    texture). ``s``, ``theta_0``, the rate and the velocity error's size are drawn at
    ``VIO_UNIT`` and multiplied by one factor, found by a scan and bisection, that brings the
    largest error along the flight to ``VIO_REFERENCE_DRIFT`` times the distance flown. The factor
    may not take a parameter past its bound in ``VIO_BOUNDS``: a route whose errors cancel (a loop
    back to its start, where scale and heading offset add nothing) then drifts less than asked,
    and the fraction returned says how much. On such a route the error at the end is smaller than
    the largest one. Finally the whole error is scaled by
    ``drift / VIO_REFERENCE_DRIFT`` for the ``drift`` drawn from ``conf["vio_drift_fraction"]``,
    so the error is exactly proportional to it.

    The scale and heading errors turn with the path, and the velocity error wanders: nothing here
    is a constant drift in the world frame (docs/twin.md, "Onboard sensors"). Until session 11 a
    linear ramp in the distance flown set the end to the fraction drawn, which made most of the
    prior's error a constant world-frame drift rate: the tracking filter's ``vio_drift_states``
    model, which it then favoured.
    """
    inc = np.diff(xy_true, axis=0)
    step = np.linalg.norm(inc, axis=1)
    dist = np.concatenate([[0], np.cumsum(step)])
    # scale, heading offset (rad), heading rate (rad per m), world-frame velocity error (per m)
    unit = rng.standard_normal(4) * np.array(VIO_UNIT)
    walk = np.cumsum(rng.normal(0, 0.002, len(inc)))
    white = rng.normal(0, 0.02, inc.shape) * step[:, None]
    # a unit Gauss-Markov sequence over the distance flown, correlated over VIO_VELOCITY_CORR_M
    a = np.exp(-step / VIO_VELOCITY_CORR_M)
    shocks = rng.standard_normal(inc.shape)
    markov = np.empty(inc.shape)
    state = rng.standard_normal(2)
    for i in range(len(inc)):
        state = a[i] * state + np.sqrt(1 - a[i] ** 2) * shocks[i]
        markov[i] = state
    frac = float(rng.uniform(*conf["vio_drift_fraction"]))
    total = float(dist[-1])
    if total <= 0:
        return xy_true.copy(), 0.0

    def error(k: float) -> np.ndarray:
        scale, theta0, rate, velocity = k * unit
        theta = theta0 + rate * dist[1:] + walk
        c, s = np.cos(theta), np.sin(theta)
        meas = (1 + scale) * np.stack(
            [c * inc[:, 0] - s * inc[:, 1], s * inc[:, 0] + c * inc[:, 1]], -1
        )
        meas += velocity * markov * step[:, None]
        return np.concatenate([[[0.0, 0.0]], np.cumsum(meas + white - inc, axis=0)])

    bounds = np.array(VIO_BOUNDS) / np.array([1.0, 1.0, total, 1.0])  # the rate's is per flight
    k_max = float(np.min(bounds / np.maximum(np.abs(unit), 1e-12)))
    target = VIO_REFERENCE_DRIFT * total

    def gap(k: float) -> float:
        return float(np.linalg.norm(error(k), axis=1).max()) - target

    # the factor closest to 0 at which the largest error is on target (its sign is free: the draws' signs
    # are); where none reaches it, the one that comes closest
    ks = np.linspace(-k_max, k_max, 41)
    gaps = np.array([gap(k) for k in ks])
    roots = [i for i in range(len(ks) - 1) if np.sign(gaps[i]) != np.sign(gaps[i + 1])]
    if roots:
        i = min(roots, key=lambda i: min(abs(ks[i]), abs(ks[i + 1])))
        lo, hi = ks[i], ks[i + 1]
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if np.sign(gap(mid)) == np.sign(gaps[i]) else (lo, mid)
        k = 0.5 * (lo + hi)
    else:
        k = float(ks[np.argmin(np.abs(gaps))])
    err = error(k) * (frac / VIO_REFERENCE_DRIFT)
    return xy_true + err, float(np.linalg.norm(err, axis=1).max()) / total
