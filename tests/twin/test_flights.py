"""The twin's onboard VIO prior: its drift after the flight, and its error from one step to the next."""

from __future__ import annotations

import numpy as np
import pytest

from lightsout.twin.flights import vio_prior


def _loop(n: int = 120, radius: float = 150.0) -> np.ndarray:
    """A closed circle of n + 1 frames (the last one back at the start), 2 pi r / n metres apart."""
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    return radius * np.stack([np.cos(a), np.sin(a)], -1)


def _line(n: int = 120, step: float = 25.0) -> np.ndarray:
    return np.stack([np.arange(n + 1) * step, np.zeros(n + 1)], -1)


def _drift(xy: np.ndarray, seeds: range, fraction: float = 0.02) -> np.ndarray:
    conf = {"vio_drift_fraction": [fraction, fraction]}
    return np.array([vio_prior(xy, conf, np.random.default_rng(s))[1] for s in seeds])


@pytest.mark.parametrize("track", [_loop, _line], ids=["loop", "line"])
def test_fraction_returned_is_the_largest_error(track):
    xy = track()
    dist = np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
    for seed in range(20):
        prior, frac = vio_prior(
            xy, {"vio_drift_fraction": [0.01, 0.03]}, np.random.default_rng(seed)
        )
        assert np.array_equal(prior[0], xy[0])
        assert np.hypot(*(prior - xy).T).max() == pytest.approx(frac * dist, rel=1e-9)
        assert 0.0 < frac <= 0.03 + 1e-9


def test_a_straight_flight_drifts_the_fraction_asked_a_loop_often_less():
    # Flying straight nothing cancels: the bounded scale, heading and velocity errors reach the
    # drift asked for on nearly every seed. Around a loop back to the start the scale error and
    # the heading offset add nothing at the end (a real odometry's do not either), so the drift
    # asked for is reached less often. A world-frame ramp (the model before session 11) ended
    # every flight exactly at the drift asked for.
    line, loop = _drift(_line(), range(40)), _drift(_loop(), range(40))
    assert np.all(line <= 0.02 + 1e-9) and np.all(loop <= 0.02 + 1e-9)
    reached_line = np.mean(np.isclose(line, 0.02, rtol=1e-6))
    reached_loop = np.mean(np.isclose(loop, 0.02, rtol=1e-6))
    assert reached_line >= 0.85
    assert reached_loop <= reached_line - 0.25


def test_the_error_turns_with_the_path():
    # Along a line the error keeps its direction; on a loop its direction turns with the heading,
    # so the mean of its unit vectors over the flight is shorter. A constant world-frame drift
    # rate keeps that near 1 on any route.
    def resultant(xy, seed):
        prior = vio_prior(xy, {"vio_drift_fraction": [0.02, 0.02]}, np.random.default_rng(seed))[0]
        e = (prior - xy)[10:]
        u = e / np.linalg.norm(e, axis=1, keepdims=True)
        return float(np.linalg.norm(u.mean(0)))

    loop = np.median([resultant(_loop(), s) for s in range(40)])
    line = np.median([resultant(_line(), s) for s in range(40)])
    assert line > 0.9
    assert loop < line - 0.1


@pytest.mark.parametrize("track", [_loop, _line], ids=["loop", "line"])
def test_step_to_step_error_is_a_few_percent_of_the_step(track):
    # A loop's natural error ends small, whatever it was on the way: scaling that error up to the
    # drift asked for (the model before session 8) made its steps err by 9% per axis here. A real
    # odometry errs by its own few per cent per step, whatever the shape of the flight.
    xy = track()
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    per_axis = []
    for seed in range(100):
        prior, _ = vio_prior(xy, {"vio_drift_fraction": [0.03, 0.03]}, np.random.default_rng(seed))
        per_axis.append(np.square(np.diff(prior - xy, axis=0)).sum(1) / 2 / step**2)
    rms = float(np.sqrt(np.mean(per_axis)))
    # white noise of 2% per axis, scaled by 0.03 / 0.02, plus the smooth and correlated errors
    assert 0.02 < rms < 0.06


def test_error_scales_with_the_fraction_and_grows_along_the_flight():
    xy = _line()
    e1 = vio_prior(xy, {"vio_drift_fraction": [0.01, 0.01]}, np.random.default_rng(5))[0] - xy
    e3 = vio_prior(xy, {"vio_drift_fraction": [0.03, 0.03]}, np.random.default_rng(5))[0] - xy
    np.testing.assert_allclose(e3, 3 * e1, atol=1e-9)
    mean = np.mean(
        [
            np.hypot(
                *(
                    vio_prior(xy, {"vio_drift_fraction": [0.02, 0.02]}, np.random.default_rng(s))[0]
                    - xy
                ).T
            )
            for s in range(40)
        ],
        axis=0,
    )
    assert np.all(np.diff([mean[k * 30 : (k + 1) * 30].mean() for k in range(4)]) > 0)


def test_a_flight_that_does_not_move_has_no_drift():
    xy = np.zeros((5, 2))
    prior, frac = vio_prior(xy, {"vio_drift_fraction": [0.01, 0.03]}, np.random.default_rng(0))
    np.testing.assert_array_equal(prior, xy)
    assert frac == 0.0
