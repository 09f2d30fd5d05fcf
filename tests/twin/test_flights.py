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


@pytest.mark.parametrize("track", [_loop, _line], ids=["loop", "line"])
def test_final_drift_is_the_fraction_drawn(track):
    xy = track()
    dist = np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
    for seed in range(20):
        prior, frac = vio_prior(
            xy, {"vio_drift_fraction": [0.01, 0.03]}, np.random.default_rng(seed)
        )
        assert 0.01 <= frac <= 0.03
        assert np.array_equal(prior[0], xy[0])
        assert np.hypot(*(prior[-1] - xy[-1])) == pytest.approx(frac * dist, rel=1e-9)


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
    # white noise of 2% per axis, scaled by 0.03 / 0.02, plus the ramp and the smooth drifts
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
    prior, _ = vio_prior(xy, {"vio_drift_fraction": [0.01, 0.03]}, np.random.default_rng(0))
    np.testing.assert_array_equal(prior, xy)
