"""Tests of lightsout.tracking.filter: the Kalman filter, its gate, status and search radius."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from lightsout.config import ConfigError
from lightsout.tracking.filter import (
    Fix,
    FixFusionFilter,
    chi2_2dof_quantile,
    kept_fixes,
    window_spread,
)
from lightsout.tracking.smooth import rts_smooth


def _fix(xy, sigma=1.0, status="ok", fid="0"):
    return Fix(fid, status, np.asarray(xy, float), np.eye(2) * sigma**2)


class TestChi2:
    @pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999])
    def test_matches_scipy(self, p):
        assert chi2_2dof_quantile(p) == pytest.approx(chi2.ppf(p, 2), rel=1e-12)

    @pytest.mark.parametrize("p", [0.0, 1.0, -0.1])
    def test_bad_prob(self, p):
        with pytest.raises(ValueError, match="gate probability"):
            chi2_2dof_quantile(p)


class TestWindowSpread:
    def test_equal_covariances_give_the_sum_of_squares_about_the_mean(self):
        """With one covariance s^2 I for all, the statistic is sum |z_i - mean|^2 / s^2."""
        zs = [np.array([0.0, 0.0]), np.array([3.0, 0.0]), np.array([0.0, 6.0])]
        # mean (1, 2); squared distances 5, 8, 17
        assert window_spread(zs, [np.eye(2) * 4.0] * 3) == pytest.approx(30.0 / 4.0)
        assert window_spread([zs[0], zs[0]], [np.eye(2), np.eye(2) * 9.0]) == 0.0

    def test_is_chi_square_with_2_n_minus_2_dof(self):
        """Three Gaussian measurements of one point, each with its own random covariance: the
        statistic's mean is 4 and it exceeds chi-square(4)'s 0.99 quantile 1% of the time."""
        rng = np.random.default_rng(11)
        stats = []
        for _ in range(6000):
            covs = []
            for _ in range(3):
                A = rng.normal(size=(2, 2))
                covs.append(A @ A.T + 0.1 * np.eye(2))
            zs = [rng.multivariate_normal([5.0, -2.0], S) for S in covs]
            stats.append(window_spread(zs, covs))
        stats = np.array(stats)
        assert stats.mean() == pytest.approx(4.0, abs=0.15)
        assert 0.006 < np.mean(stats > chi2.ppf(0.99, 4)) < 0.014


class TestFilterCorrectness:
    def test_static_update_is_information_weighted_mean(self):
        """Without motion or process noise the filter is the information-weighted mean of prior and
        fixes (independent closed form)."""
        rng = np.random.default_rng(3)
        conf = {
            "drift_per_m": 0.0,
            "drift_var_per_s": 0.0,
            "fix_sigma_floor_m": 0.0,
            "gate_prob": 0.999999,
        }
        f = FixFusionFilter(conf)
        x0, s0 = np.array([5.0, -2.0]), 4.0
        f.initialise(x0, s0)
        info = np.eye(2) / s0**2
        vec = info @ x0
        for k in range(8):
            A = rng.normal(size=(2, 2))
            R = A @ A.T + 0.5 * np.eye(2)
            z = x0 + rng.normal(size=2)
            f.predict(np.zeros(2), 0.0)
            out = f.update(Fix(str(k), "ok", z, R))
            assert out.decision == "accepted"
            info += np.linalg.inv(R)
            vec += np.linalg.solve(R, z)
        P_ref = np.linalg.inv(info)
        np.testing.assert_allclose(f.position_cov, P_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(f.position, P_ref @ vec, rtol=1e-9, atol=1e-9)

    def test_predict_adds_distance_proportional_noise(self):
        f = FixFusionFilter({"drift_per_m": 0.02, "drift_var_per_s": 0.01})
        f.initialise([0.0, 0.0], 1.0)
        centre, _ = f.predict(np.array([30.0, 40.0]), dt_s=2.0)
        np.testing.assert_allclose(centre, [30.0, 40.0])
        expected = 1.0 + (0.02 * 50.0) ** 2 + 0.01 * 2.0
        np.testing.assert_allclose(f.position_cov, np.eye(2) * expected, rtol=1e-12)

    def test_nis_is_reported(self):
        f = FixFusionFilter({"fix_sigma_floor_m": 0.0})
        f.initialise([0.0, 0.0], 3.0)
        out = f.update(_fix([3.0, 4.0], sigma=4.0))
        assert out.nis == pytest.approx(25.0 / (9.0 + 16.0))


class TestGatingAndStatus:
    def test_outlier_is_gated_and_state_unchanged(self):
        f = FixFusionFilter()
        f.initialise([0.0, 0.0], 1.0)
        out = f.update(_fix([40.0, 0.0], sigma=1.0))
        assert out.decision == "gated"
        assert out.nis > chi2_2dof_quantile(0.999)
        np.testing.assert_array_equal(f.position, [0.0, 0.0])
        assert out.status == "coasting"

    @pytest.mark.parametrize("status", ["low_evidence", "ambiguous", "outside_map", "bad_input"])
    def test_non_ok_status_is_not_used(self, status):
        f = FixFusionFilter()
        f.initialise([0.0, 0.0], 5.0)
        out = f.update(_fix([1.0, 1.0], status=status))
        assert out.decision == "skipped_status"
        np.testing.assert_array_equal(f.position, [0.0, 0.0])

    def test_accept_status_widens_use(self):
        f = FixFusionFilter({"accept_status": ["ok", "low_evidence"]})
        f.initialise([0.0, 0.0], 5.0)
        assert f.update(_fix([1.0, 1.0], status="low_evidence")).decision == "accepted"

    def test_invalid_covariance(self):
        f = FixFusionFilter()
        f.initialise([0.0, 0.0], 5.0)
        bad = Fix("7", "ok", np.array([1.0, 1.0]), np.array([[1.0, 2.0], [2.0, 1.0]]))  # indefinite
        assert f.update(bad).decision == "invalid"
        assert f.counts["invalid"] == 1

    def test_bad_input(self):
        f = FixFusionFilter()
        with pytest.raises(RuntimeError, match="initialise"):
            f.predict(np.zeros(2))
        f.initialise([0.0, 0.0])
        with pytest.raises(ValueError, match="increment"):
            f.predict(np.array([np.nan, 0.0]))
        with pytest.raises(ValueError, match="dt_s"):
            f.predict(np.zeros(2), -1.0)
        with pytest.raises(ValueError, match="unknown fix status"):
            f.update(_fix([0, 0], status="great"))
        with pytest.raises(ConfigError, match="tracking.filter.gate"):
            FixFusionFilter({"gate": 0.9})
        with pytest.raises(ValueError, match="accept_status"):
            FixFusionFilter({"accept_status": ["fine"]})

    def test_long_rejection_run_dead_reckons_with_growing_bounded_radius(self):
        conf = {"dead_reckoning_after": 5, "reacquire_n": 0, "radius_max_m": 60.0}
        f = FixFusionFilter(conf)
        f.initialise([0.0, 0.0], 1.0)
        sig, rad, status = [], [], []
        for k in range(60):
            _, r = f.predict(np.array([10.0, 0.0]), 1.0)
            # every fix 500 m away: always outside the gate
            out = f.update(_fix(f.position + [500.0, 0.0], sigma=1.0, fid=str(k)))
            assert out.decision == "gated"
            sig.append(f.sigma_max)
            rad.append(r)
            status.append(out.status)
        assert status[:4] == ["coasting"] * 4
        assert set(status[4:]) == {"dead_reckoning"}
        assert np.all(np.diff(sig) > 0), "covariance must keep growing while nothing is accepted"
        assert np.all(np.diff(rad) >= 0)
        assert max(rad) == pytest.approx(60.0), "radius must reach its documented limit"
        assert all(r <= 60.0 + 1e-12 for r in rad)
        assert f.search_radius() <= 60.0

    def test_accept_after_dead_reckoning_resumes_tracking(self):
        f = FixFusionFilter({"reacquire_n": 0})
        f.initialise([0.0, 0.0], 1.0)
        for _ in range(6):
            f.predict(np.array([5.0, 0.0]))
            f.update(None)
        assert f.status == "dead_reckoning"
        f.predict(np.array([5.0, 0.0]))
        out = f.update(_fix(f.position + [1.0, 0.0], sigma=1.0))
        assert out.decision == "accepted" and out.status == "tracking"

    def test_no_inflation_without_gated_fixes(self):
        """Frames with skipped or no fixes grow the covariance by the odometry model alone
        (closed form: s0^2 + k (drift * step)^2); a gated fix turns the inflation on."""
        conf = {"drift_per_m": 0.03, "drift_var_per_s": 0.0, "dead_reckoning_after": 2}
        f = FixFusionFilter(conf)
        f.initialise([0.0, 0.0], 2.0)
        for k in range(1, 11):
            f.predict(np.array([20.0, 0.0]))
            f.update(_fix([300.0, 0.0], status="ambiguous") if k % 2 else None)
        assert f.status == "dead_reckoning"
        expected = 2.0**2 + 10 * (0.03 * 20.0) ** 2
        np.testing.assert_allclose(f.position_cov, np.eye(2) * expected, rtol=1e-12)
        # a confident fix far off is gated: from then on dead reckoning inflates
        assert f.update(_fix([300.0, 0.0], sigma=0.5)).decision == "gated"
        f.predict(np.array([20.0, 0.0]))
        grown = (expected + (0.03 * 20.0) ** 2) * conf.get("dead_reckoning_inflation", 1.1)
        np.testing.assert_allclose(f.position_cov, np.eye(2) * grown, rtol=1e-12)

    def test_reacquire_after_locking_onto_wrong_position(self):
        """A filter 40 m off and very confident re-initialises on consistent fixes."""
        f = FixFusionFilter(
            {"reacquire_n": 4, "dead_reckoning_after": 3, "dead_reckoning_inflation": 1.0}
        )
        f.initialise([40.0, 0.0], 0.5)
        truth = np.array([0.0, 0.0])
        decisions = []
        for k in range(12):
            truth = truth + [5.0, 0.0]
            f.predict(np.array([5.0, 0.0]))
            decisions.append(f.update(_fix(truth + [0.2, -0.1], sigma=1.0, fid=str(k))).decision)
        assert "reacquired" in decisions
        assert np.linalg.norm(f.position - truth) < 3.0

    @staticmethod
    def _locked_run(offsets, inflation):
        """A filter locked 0.5 m-tight at the truth, fed gated fixes 200 m off plus ``offsets``
        (one (2,) per frame, 10 m steps); returns the decisions."""
        conf = {
            "drift_per_m": 0.03,
            "drift_var_per_s": 0.0,
            "dead_reckoning_after": 3,
            "dead_reckoning_inflation": inflation,
            "reacquire_n": 3,
            "radius_max_m": 80.0,
        }
        f = FixFusionFilter(conf)
        f.initialise([0.0, 0.0], 0.5)
        truth, decisions = np.zeros(2), []
        for k, off in enumerate(offsets):
            truth = truth + [10.0, 0.0]
            f.predict(np.array([10.0, 0.0]))
            fix = _fix(truth + [0.0, 200.0] + off, sigma=0.5, fid=str(k))
            decisions.append(f.update(fix).decision)
        return decisions

    def test_reacquisition_is_not_loosened_by_the_inflation(self):
        """The re-acquisition test allows the fixes' corrections to differ by their covariances
        and the odometry model's drift over the window, whatever the dead-reckoning inflation has
        done to the gate: consistent fixes re-initialise on the same frame at any inflation, and
        fixes that wander by metres do not, though the inflated covariance would have let them."""
        rng = np.random.default_rng(5)
        steady = rng.normal(size=(12, 2)) * 0.2
        first = [self._locked_run(steady, a).index("reacquired") for a in (1.0, 1.2, 1.5)]
        # dead reckoning from the third gated fix, the reacquisition test on it
        assert first == [2, 2, 2]
        # a fix 8 m from the one before, alternating: hand-computed, the test's statistic for
        # the window (each correction against the mean, covariance R + drift over two steps)
        wander = np.array([[0.0, 8.0 * (k % 2)] for k in range(20)])
        R, drift = 0.25, 2 * (0.03 * 10.0) ** 2
        zs = wander[-3:]
        nis = ((zs - zs.mean(axis=0)) ** 2).sum(axis=1) / (R + drift)
        assert nis.max() > 3 * chi2_2dof_quantile(0.999)
        for a in (1.0, 1.5):
            assert "reacquired" not in self._locked_run(wander, a)
        # what the inflated covariance would have allowed after 20 frames at 1.5 per frame
        assert (0.5**2 + 20 * (0.03 * 10.0) ** 2) * 1.5**17 > 30 * (R + drift)

    def test_reacquisition_tests_the_window_jointly(self):
        """Gated fixes on the corners of a triangle 2.2 m about its centre: each correction alone
        is within the 2-dof gate of the window's mean (NIS 11.3 < 13.8, hand-computed below:
        covariance R + two steps of drift), so testing them one by one (before session 28)
        re-initialised the track on them; together they are 33.8 against the 18.5 of chi-square
        with 4 dof at the gate's 0.999, and the track is not re-initialised."""
        r = 2.2
        tri = [r * np.array([math.cos(a), math.sin(a)]) for a in 2 * math.pi * np.arange(3) / 3]
        offsets = [tri[k % 3] for k in range(15)]
        S = 0.25 + 2 * (0.03 * 10.0) ** 2
        assert r**2 / S < chi2_2dof_quantile(0.999)
        assert 3 * r**2 / S > chi2.ppf(0.999, 4)
        assert "reacquired" not in self._locked_run(offsets, 1.0)
        # the same corners at a fifth of the size re-initialise on the third gated fix
        assert self._locked_run([o / 5 for o in offsets], 1.0).index("reacquired") == 2

    @pytest.mark.parametrize("dx, confirmed", [(0.5, True), (5.0, False)])
    def test_confirmation_is_not_loosened_by_the_inflation(self, dx, confirmed):
        """In dead reckoning after gated fixes (the covariance inflated 1.5 times a frame), a fix
        3 sigma out is held; the next confirms it only if their corrections differ by what the
        two fixes and one step of odometry allow (R1 + R2 + (0.03 * 10)^2 per axis: 0.5 m passes,
        5 m, NIS 42, does not), not by the inflation's growth of the covariance in between."""
        conf = {
            "drift_per_m": 0.03,
            "drift_var_per_s": 0.0,
            "dead_reckoning_after": 3,
            "dead_reckoning_inflation": 1.5,
            "reacquire_n": 0,
        }
        f = FixFusionFilter(conf)
        f.initialise([0.0, 0.0], 0.5)
        truth = np.zeros(2)
        for k in range(8):
            truth = truth + [10.0, 0.0]
            f.predict(np.array([10.0, 0.0]))
            assert f.update(_fix(truth + [0.0, 200.0], sigma=0.5, fid=str(k))).decision == "gated"
        f.predict(np.array([10.0, 0.0]))
        s = f.sigma_max
        assert f.update(_fix(f.position + [0.0, 3.0 * s], sigma=0.5)).decision == "held"
        f.predict(np.array([10.0, 0.0]))
        out = f.update(_fix(f.position + [dx, 3.0 * s], sigma=0.5))
        # both fixes within the gate of the inflated prediction, beyond the 2-sigma confirmation
        assert 4.0 < out.nis < chi2_2dof_quantile(0.999)
        nis_pair = dx**2 / (0.25 + 0.25 + (0.03 * 10.0) ** 2)
        assert (nis_pair <= chi2_2dof_quantile(0.999)) == confirmed
        assert out.decision == ("confirmed" if confirmed else "held")


class TestBiasStates:
    def test_heading_bias_is_estimated(self):
        """Odometry rotated by +3 deg: the filter's psi converges to -3 deg (world = R(psi) vio)."""
        rng = np.random.default_rng(0)
        a = math.radians(3.0)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        f = FixFusionFilter({"vio_bias_states": True, "init_psi_sigma_deg": 5.0})
        f.initialise([0.0, 0.0], 1.0)
        p = np.zeros(2)
        for k in range(150):
            d = np.array([8.0 * math.cos(k / 30), 8.0 * math.sin(k / 30)])  # a gentle curve
            p = p + d
            f.predict(R @ d, 1.0)
            f.update(_fix(p + rng.normal(size=2), sigma=1.0, fid=str(k)))
        assert math.degrees(f.x[2]) == pytest.approx(-3.0, abs=0.5)


class TestDriftStates:
    """World-frame drift-rate states against simulated odometry with a known drift rate."""

    @staticmethod
    def _run(conf, rate, n=80, fixes_until=50, seed=1):
        """A curved 25 m-step path; the odometry errs by ``rate`` per metre plus 0.5 % white noise;
        fixes (sigma 0.5 m) on the first ``fixes_until`` frames. Returns the filter and errors."""
        rng = np.random.default_rng(seed)
        f = FixFusionFilter({"fix_sigma_floor_m": 0.0, **conf})
        f.initialise([0.0, 0.0], 1.0)
        p, err = np.zeros(2), []
        for k in range(n):
            d = 25.0 * np.array([math.cos(k / 12), math.sin(k / 12)])
            p = p + d
            odo = d + 25.0 * (np.asarray(rate) + rng.normal(size=2) * 0.005)
            f.predict(odo, 3.0)
            f.update(
                _fix(p + rng.normal(size=2) * 0.5, 0.5, fid=str(k)) if k < fixes_until else None
            )
            err.append(np.linalg.norm(f.position - p))
        return f, np.array(err)

    def test_drift_rate_is_estimated_and_coasting_follows_it(self):
        rate = (0.02, -0.015)
        f, err = self._run({"vio_drift_states": True}, rate, n=50)
        # the estimate of c is the negative of the odometry's error per metre, within 3 sigma
        sd = np.sqrt(np.diag(f.P)[2:])
        np.testing.assert_array_less(np.abs(f.x[2:] + np.asarray(rate)), 3 * sd)
        assert f.bias_state()["drift_rate_x"] == pytest.approx(-rate[0], abs=3 * sd[0])
        # 30 frames (750 m) without fixes: the drift-rate filter coasts on its estimate, the
        # position-only filter accumulates the whole drift (0.025 x 750 m = 19 m)
        _, with_rate = self._run({"vio_drift_states": True}, rate)
        _, without = self._run({}, rate)
        assert with_rate[-1] < 0.25 * without[-1]
        assert without[-1] > 10.0

    def test_no_drift_costs_little(self):
        _, with_rate = self._run({"vio_drift_states": True}, (0.0, 0.0), fixes_until=80)
        _, without = self._run({}, (0.0, 0.0), fixes_until=80)
        rms = [float(np.sqrt(np.mean(e[10:] ** 2))) for e in (with_rate, without)]
        assert rms[0] < 1.25 * rms[1]

    def test_exclusive_with_heading_bias_states(self):
        with pytest.raises(ValueError, match="exclusive"):
            FixFusionFilter({"vio_bias_states": True, "vio_drift_states": True})


class TestConfirmation:
    """While unanchored, a fix far from the prediction waits for a second, consistent fix."""

    static = {"drift_per_m": 0.0, "drift_var_per_s": 0.0, "fix_sigma_floor_m": 0.0}

    def test_held_then_confirmed_is_the_information_weighted_mean(self):
        """Without motion or process noise, holding a fix and applying it on confirmation gives
        the same posterior as the batch information-weighted mean of prior and both fixes."""
        f = FixFusionFilter(self.static)
        x0, s0 = np.zeros(2), 10.0
        f.initialise(x0, s0)
        z1, z2 = np.array([30.0, 1.0]), np.array([29.0, -0.5])
        R1, R2 = np.diag([1.0, 0.5]), np.diag([0.7, 1.2])
        first = f.update(Fix("0", "ok", z1, R1))
        # 30 m at 10 m sigma: inside the 0.999 gate (13.8) but beyond 2 sigma (4)
        assert 4.0 < first.nis < chi2_2dof_quantile(0.999)
        assert first.decision == "held" and not f.anchored
        np.testing.assert_array_equal(f.position, x0)
        f.predict(np.zeros(2), 0.0)
        second = f.update(Fix("1", "ok", z2, R2))
        assert second.decision == "confirmed" and second.status == "tracking" and f.anchored
        info = np.eye(2) / s0**2 + np.linalg.inv(R1) + np.linalg.inv(R2)
        P_ref = np.linalg.inv(info)
        x_ref = P_ref @ (np.linalg.solve(R1, z1) + np.linalg.solve(R2, z2))
        np.testing.assert_allclose(f.position_cov, P_ref, rtol=1e-9)
        np.testing.assert_allclose(f.position, x_ref, rtol=1e-9)
        assert f.counts["held"] == 1 and f.counts["confirmed"] == 1

    def test_disagreeing_fix_is_held_and_a_fix_near_the_prior_wins(self):
        f = FixFusionFilter(self.static)
        f.initialise([0.0, 0.0], 10.0)
        assert f.update(_fix([30.0, 0.0], fid="0")).decision == "held"
        f.predict(np.zeros(2))
        assert f.update(_fix([0.0, -30.0], fid="1")).decision == "held"  # 42 m from the first
        f.predict(np.zeros(2))
        out = f.update(_fix([1.0, 1.0], fid="2"))  # within 2 sigma of the prior: accepted at once
        assert out.decision == "accepted" and f.anchored
        assert np.linalg.norm(f.position - [1.0, 1.0]) < 0.1
        # anchored now: the next fix may move the state beyond 2 sigma without confirmation
        f.predict(np.zeros(2))
        out = f.update(_fix(f.position + [3.0, 0.0], fid="3"))
        assert out.nis > 4.0 and out.decision == "accepted"

    def test_confirm_sigma_zero_is_the_plain_gate(self):
        f = FixFusionFilter({"confirm_sigma": 0.0})
        f.initialise([0.0, 0.0], 10.0)
        assert f.update(_fix([30.0, 0.0])).decision == "accepted"
        with pytest.raises(ValueError, match="confirm_sigma"):
            FixFusionFilter({"confirm_sigma": -1.0})

    def test_dead_reckoning_unanchors(self):
        f = FixFusionFilter({"reacquire_n": 0})
        f.initialise([0.0, 0.0], 1.0)
        assert f.update(_fix([0.5, 0.0])).decision == "accepted" and f.anchored
        for _ in range(6):
            f.predict(np.array([5.0, 0.0]))
            f.update(None)
        assert f.status == "dead_reckoning" and not f.anchored


class TestRevert:
    """A wrong fix that passes the gate, then a good one that the odometry sides with."""

    STEP = np.array([20.0, 0.0])

    def _outcomes(self, conf, fixes, record=False, init_sigma=1.0):
        """Fly east 20 m per frame on exact odometry; ``fixes[k]`` is None, a position (claiming
        0.5 m) or a (position, claimed sigma) pair."""
        f = FixFusionFilter({"vio_bias_states": True, **conf}, record=record)
        f.initialise([0.0, 0.0], init_sigma)
        outcomes = []
        for k, z in enumerate(fixes):
            if k:
                f.predict(self.STEP, 1.0)
            xy, sigma = z if isinstance(z, tuple) else (z, 0.5)
            outcomes.append(f.update(None if z is None else _fix(xy, sigma=sigma, fid=str(k))))
        return f, outcomes

    def _run(self, conf, fixes, record=False, init_sigma=1.0):
        f, outcomes = self._outcomes(conf, fixes, record, init_sigma)
        return f, [o.decision for o in outcomes]

    def _fixes(self, wrong_m=5.0, good_at=15):
        truth = [self.STEP * k for k in range(good_at + 1)]
        fixes = [t.copy() for t in truth[:10]] + [None] * 4 + [truth[14] + [0.0, wrong_m]]
        fixes += [None] * (good_at - 15) + [truth[good_at]]
        return fixes

    def test_reverted_track_is_the_track_that_never_took_the_wrong_fix(self):
        """Independent reference: a filter fed the same frames without the wrong fix."""
        fixes = self._fixes()
        f, dec = self._run({"revert_window": 3}, fixes, record=True)
        ref, dec_ref = self._run({}, fixes[:14] + [None] + fixes[15:], record=True)
        assert dec[14] == "accepted" and dec[15] == "reverted" and dec_ref[15] == "accepted"
        self._assert_same_track(f, ref)
        assert f.counts["reverted"] == 1

    @staticmethod
    def _assert_same_track(f, ref):
        """State, covariance and smoothed track equal: the recorded frames are the reference's,
        so the smoother never sees the undone fixes."""
        np.testing.assert_allclose(f.x, ref.x, atol=1e-12)
        np.testing.assert_allclose(f.P, ref.P, atol=1e-12)
        xs, Ps = rts_smooth(f.steps)
        xs_ref, Ps_ref = rts_smooth(ref.steps)
        np.testing.assert_allclose(xs, xs_ref, atol=1e-9)
        np.testing.assert_allclose(Ps, Ps_ref, atol=1e-9)

    def test_without_the_rule_the_good_fix_is_gated(self):
        f, dec = self._run({}, self._fixes())
        assert dec[14] == "accepted" and dec[15] == "gated"
        assert np.linalg.norm(f.position - self.STEP * 15) > 3.0

    def test_the_window_expires(self):
        """The good fix two frames later: a one-frame window has dropped the alternative."""
        fixes = self._fixes(good_at=16)
        _, dec = self._run({"revert_window": 1}, fixes)
        assert dec[16] == "gated"
        _, dec = self._run({"revert_window": 2}, fixes)
        assert dec[16] == "reverted"

    def test_kept_fixes_drops_the_fix_a_revert_undid(self):
        """From a real run's decisions: the wrong fix at 14 is taken but not kept."""
        _, dec = self._run({"revert_window": 3}, self._fixes())
        kept = kept_fixes(dec)
        assert dec[14] == "accepted" and not kept[14]
        assert kept[15] and kept[:10].all() and not kept[10:14].any()

    def test_a_fix_that_fits_neither_track_is_gated(self):
        fixes = self._fixes()
        fixes[15] = fixes[15] + [0.0, -30.0]
        f, dec = self._run({"revert_window": 3}, fixes)
        assert dec[15] == "gated" and f.counts["reverted"] == 0

    def test_depth_one_is_the_default_and_undoes_one_fix(self):
        f, out = self._outcomes({"revert_window": 3}, self._fixes())
        f2, out2 = self._outcomes({"revert_window": 3, "revert_depth": 2}, self._fixes())
        assert [o.n_undone for o in out] == [o.n_undone for o in out2]
        assert out[15].decision == "reverted" and out[15].n_undone == 1
        np.testing.assert_allclose(f.x, f2.x, atol=0)

    def _two_wrong(self):
        """Right fixes to frame 9, none for 4 frames, two wrong fixes that agree, two right."""
        fixes = self._fixes(good_at=16) + [self.STEP * 17]
        fixes[15] = self.STEP * 15 + [0.0, 5.0]
        return fixes

    def test_two_agreeing_wrong_fixes_defeat_depth_one(self):
        f, dec = self._run({"revert_window": 3}, self._two_wrong())
        assert dec[14:] == ["accepted", "accepted", "gated", "gated"]
        assert np.linalg.norm(f.position - self.STEP * 17) > 3.0

    def test_depth_two_undoes_both_on_the_second_agreeing_fix(self):
        """Independent reference: a filter fed the same frames without either wrong fix. The
        first right fix is gated and applied to the alternative; the second reverts."""
        fixes = self._two_wrong()
        conf = {"revert_window": 3, "revert_depth": 2}
        f, out = self._outcomes(conf, fixes, record=True)
        ref, dec_ref = self._run({}, fixes[:14] + [None, None] + fixes[16:], record=True)
        assert [o.decision for o in out[14:]] == ["accepted", "accepted", "gated", "reverted"]
        assert out[17].n_undone == 2 and dec_ref[16:] == ["accepted", "accepted"]
        self._assert_same_track(f, ref)
        kept = kept_fixes([o.decision for o in out], [o.n_undone for o in out])
        assert not kept[14:17].any() and kept[17] and kept[:10].all()
        # read without the counts, the revert would seem to undo the second wrong fix only
        assert kept_fixes([o.decision for o in out])[14]

    def test_a_revert_undoes_the_fewest_fixes_it_can(self):
        """A loose right fix, a precise wrong one, a precise right one: the third agrees with the
        track without the wrong fix and with the track without both; only the wrong one goes."""
        fixes = self._fixes(good_at=16)
        fixes[14] = (self.STEP * 14, 2.0)
        fixes[15] = (self.STEP * 15 + [0.0, 3.5], 0.25)
        fixes[16] = (self.STEP * 16, 0.25)
        f, out = self._outcomes({"revert_window": 3, "revert_depth": 2}, fixes)
        assert [o.decision for o in out[14:]] == ["accepted", "accepted", "reverted"]
        assert out[16].n_undone == 1
        ref, _ = self._run({}, fixes[:15] + [None] + fixes[16:])
        np.testing.assert_allclose(f.x, ref.x, atol=1e-12)
        # the track without both fixes would have taken it too (its NIS is what the filter checks)
        _, out_both = self._outcomes({}, fixes[:14] + [None, None] + fixes[16:])
        assert out_both[16].nis <= f.conf["revert_nis"]

    def test_one_fix_cannot_undo_two(self):
        """Two right fixes, then a wrong one that fits the wide track before them (four frames
        without a fix) but not the track without the latest: gated, both right fixes kept."""
        fixes = self._fixes(good_at=16)
        fixes[14:] = [self.STEP * 14, self.STEP * 15, self.STEP * 16 + [0.0, 4.0]]
        _, out_both = self._outcomes({}, fixes[:14] + [None, None] + fixes[16:])
        _, out_one = self._outcomes({}, fixes[:15] + [None] + fixes[16:])
        assert out_both[16].nis <= 5.99 < out_one[16].nis  # only the track without both fits it
        f, out = self._outcomes({"revert_window": 3, "revert_depth": 2}, fixes)
        assert [o.decision for o in out[14:]] == ["accepted", "accepted", "gated"]
        assert np.linalg.norm(f.position - self.STEP * 16) < 0.5

    def test_kept_fixes_refuses_counts_that_do_not_add_up(self):
        with pytest.raises(ValueError, match="undid 2 fixes, only 1"):
            kept_fixes(["accepted", "gated", "reverted"], [0, 0, 2])

    @pytest.mark.parametrize("depth", [0, 1.5])
    def test_revert_depth_must_be_a_positive_integer(self, depth):
        with pytest.raises(ValueError, match="revert_depth"):
            FixFusionFilter({"revert_depth": depth})

    def test_a_fix_taken_unanchored_keeps_no_alternative(self):
        """Unanchored (10 m prior, no fix yet), the state without the first fix is within
        ``revert_nis`` of almost any fix: a disagreeing second fix is gated, not a revert onto
        one unconfirmed fix. Reference: the same frames with the second fix left out."""
        conf = {"revert_window": 3}
        first, second = np.array([8.0, 0.0]), self.STEP + [0.0, 10.0]  # 10 m apart
        f, dec = self._run(conf, [first, second], init_sigma=10.0)
        ref, dec_ref = self._run(conf, [first, None], init_sigma=10.0)
        assert dec == ["accepted", "gated"] and dec_ref[0] == "accepted"
        np.testing.assert_allclose(f.x, ref.x, atol=1e-12)
        assert f.counts["reverted"] == 0
