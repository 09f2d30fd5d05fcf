"""Tests of lightsout.tracking.fuse (batch fusion, consistency) and lightsout.tracking.metrics."""

import numpy as np
import pandas as pd
import pytest

from lightsout.config import ConfigError
from lightsout.tracking import (
    FUSED_COLUMNS,
    FixTableError,
    compare_tracks,
    consistency,
    fuse,
    longest_excursion,
    position_errors,
)
from lightsout.tracking.synthetic import constant_velocity_track, drifting_prior, simulate_fixes


@pytest.fixture(scope="module")
def cv_case():
    """Constant-velocity track, 2 deg heading-biased + 1 % scale + random-walk prior, fixes with
    10 % planted outlier runs (10-30 m, 2 frames each)."""
    rng = np.random.default_rng(0)
    truth = constant_velocity_track(200)
    prior = drifting_prior(truth, rng, heading_bias_deg=2.0, scale_err=0.01, rw_per_m=0.01)
    fixes = simulate_fixes(truth, rng, sigma_m=1.5, outlier_rate=0.1, outlier_run=2)
    return truth, prior, fixes


class TestFuse:
    def test_constant_velocity_with_outliers_is_recovered(self, cv_case):
        truth, prior, fixes = cv_case
        fused = fuse(fixes, prior)
        assert list(fused.columns) == FUSED_COLUMNS and len(fused) == len(truth)
        table = compare_tracks(prior, fixes, fused, truth).set_index("track")
        rmse = table.rmse_2d_m
        assert rmse["fused"] < 0.5 * rmse["fixes_only"]
        assert rmse["fused"] < 0.1 * rmse["drift_only"]
        assert table.pct_gt_5m["fused"] < table.pct_gt_5m["fixes_only"]
        assert (
            table.longest_excursion_frames["fused"] <= table.longest_excursion_frames["fixes_only"]
        )
        # the planted outliers are the ones the gate rejected
        dec = fused.decision[fixes.is_outlier.to_numpy()]
        assert (dec == "gated").mean() > 0.9
        inl = fused.decision[~fixes.is_outlier.to_numpy()]
        assert (inl == "accepted").mean() > 0.9
        assert fused.attrs["counts"]["gated"] == int((fused.decision == "gated").sum())

    def test_bias_states_beat_position_only_on_systematic_drift(self, cv_case):
        truth, prior, fixes = cv_case
        fixes_sparse = fixes.copy()
        fixes_sparse.loc[fixes_sparse.index % 5 != 0, "status"] = "low_evidence"
        e_pos = position_errors(fuse(fixes_sparse, prior), truth).err_m
        e_bias = position_errors(fuse(fixes_sparse, prior, {"vio_bias_states": True}), truth).err_m
        assert np.sqrt(np.mean(e_bias**2)) < 0.8 * np.sqrt(np.mean(e_pos**2))

    def test_search_centre_is_prediction(self, cv_case):
        truth, prior, fixes = cv_case
        fused = fuse(fixes, prior)
        inc = np.diff(prior[["x_m", "y_m"]].to_numpy(), axis=0)
        pred = fused[["x_m", "y_m"]].to_numpy()[:-1] + inc
        np.testing.assert_allclose(fused[["pred_x_m", "pred_y_m"]].to_numpy()[1:], pred, atol=1e-9)

    def test_same_inputs_same_numbers(self, cv_case):
        truth, prior, fixes = cv_case
        a, b = fuse(fixes, prior), fuse(fixes, prior)
        pd.testing.assert_frame_equal(a, b)

    def test_missing_fix_rows_are_no_fix(self, cv_case):
        truth, prior, fixes = cv_case
        fused = fuse(fixes.iloc[::2], prior)
        assert (fused.decision.iloc[1::2] == "no_fix").all()

    def test_bad_tables(self, cv_case):
        truth, prior, fixes = cv_case
        with pytest.raises(FixTableError, match="missing columns.*cov_xy"):
            fuse(fixes.drop(columns=["cov_xy"]), prior)
        bad = fixes.copy()
        bad.loc[3, "status"] = "great"
        with pytest.raises(FixTableError, match="unknown status"):
            fuse(bad, prior)
        with pytest.raises(FixTableError, match="not in the prior"):
            fuse(fixes, prior.iloc[:50])
        nan_ok = fixes.copy()
        nan_ok.loc[4, "x_m"] = np.nan
        with pytest.raises(FixTableError, match="00004"):
            fuse(nan_ok, prior)
        back = prior.copy()
        back.loc[10, "time_s"] = -1.0
        with pytest.raises(FixTableError, match="backwards at frame 00010"):
            fuse(fixes, back)
        with pytest.raises(FixTableError, match="duplicate"):
            fuse(pd.concat([fixes.iloc[:3], fixes.iloc[:1]]), prior)
        with pytest.raises(ConfigError):
            fuse(fixes, prior, {"no_such_key": 1})


class TestConsistency:
    @pytest.fixture(scope="class")
    @classmethod
    def matched(cls):
        """Prior drift and fix noise exactly as the filter models them."""
        rng = np.random.default_rng(1)
        truth = constant_velocity_track(200)
        prior = drifting_prior(truth, rng, heading_bias_deg=0.0, scale_err=0.0, rw_per_m=0.03)
        return truth, prior, rng

    def test_honest_covariance_is_consistent(self, matched):
        truth, prior, rng = matched
        fixes = simulate_fixes(truth, np.random.default_rng(10), sigma_m=1.5, outlier_rate=0.0)
        res = consistency(fuse(fixes, prior), truth)
        assert res["verdict"] == "consistent", res["reason"]

        # reference: an honest 2-D estimator has E[NEES] = 2 (chi-square, 2 dof). One run's mean
        # over 200 correlated frames spreads too widely (1.3-2.4 over seeds) for a lower edge to
        # mean anything, so the window is on the mean of 10 independent fix sequences, and both of
        # its edges are left by a factor-2 covariance error: claiming half the true sigma above it,
        # twice the true sigma below it
        def mean_nees(claimed_sigma_m):
            return np.mean(
                [
                    consistency(
                        fuse(
                            simulate_fixes(
                                truth,
                                np.random.default_rng(seed),
                                sigma_m=1.5,
                                claimed_sigma_m=claimed_sigma_m,
                                outlier_rate=0.0,
                            ),
                            prior,
                        ),
                        truth,
                    )["nees_mean"]
                    for seed in range(10, 20)
                ]
            )

        window = (1.2, 2.8)  # 2 +- 0.8
        assert window[0] < mean_nees(1.5) < window[1]
        assert mean_nees(0.75) > window[1]
        assert mean_nees(3.0) < window[0]
        # the window is tight enough to matter: the same fixes claiming half their true sigma
        # (a factor-2 covariance error, far milder than the filters below) already leave it
        halved = simulate_fixes(
            truth, np.random.default_rng(10), sigma_m=1.5, claimed_sigma_m=0.75, outlier_rate=0.0
        )
        assert consistency(fuse(halved, prior), truth)["nees_mean"] > 3.0
        # the lower edge: fixes claiming twice their true sigma keep the NEES mean near 1.3 (the
        # prior's own covariance bounds how far it can fall), so the "consistent" verdict above is
        # what separates them: it must turn to "underconfident" here
        doubled = simulate_fixes(
            truth, np.random.default_rng(10), sigma_m=1.5, claimed_sigma_m=3.0, outlier_rate=0.0
        )
        assert consistency(fuse(doubled, prior), truth)["verdict"] == "underconfident"

    def test_overconfident_fixes_are_caught(self, matched):
        """Fixes claiming 0.1 m sigma with 3 m errors."""
        truth, prior, rng = matched
        fixes = simulate_fixes(
            truth, np.random.default_rng(11), sigma_m=3.0, claimed_sigma_m=0.1, outlier_rate=0.0
        )
        res = consistency(fuse(fixes, prior), truth)
        assert res["verdict"] == "overconfident"
        assert res["gated_fraction"] > 0.5
        assert res["nees_mean"] > 10.0

    def test_overconfident_caught_by_nis_when_gate_is_wide(self, matched):
        truth, prior, rng = matched
        fixes = simulate_fixes(
            truth, np.random.default_rng(12), sigma_m=3.0, claimed_sigma_m=1.0, outlier_rate=0.0
        )
        fused = fuse(fixes, prior, {"gate_prob": 0.999999})
        res = consistency(fused)
        assert res["verdict"] == "overconfident"
        assert res["nis_mean"] > res["nis_bounds"][1]

    def test_underconfident_fixes_are_caught(self, matched):
        truth, prior, rng = matched
        fixes = simulate_fixes(
            truth, np.random.default_rng(13), sigma_m=1.0, claimed_sigma_m=8.0, outlier_rate=0.0
        )
        res = consistency(fuse(fixes, prior))
        assert res["verdict"] == "underconfident"
        assert res["nis_mean"] < res["nis_bounds"][0]
        assert consistency(fuse(fixes, prior), truth)["nees_mean"] < 1.0

    def test_too_few_fixes(self, matched):
        truth, prior, rng = matched
        fixes = simulate_fixes(truth.iloc[:5], np.random.default_rng(14), outlier_rate=0.0)
        assert consistency(fuse(fixes, prior))["verdict"] == "insufficient"


class TestMetrics:
    def test_longest_excursion_by_hand(self):
        err = np.array([1, 6, 7, 1, 8, 9, 9, 2, 6])
        along = np.arange(9) * 10.0
        # longest run: frames 4..6 (3 frames), from along 40 to the next good frame at 70 -> 30 m
        assert longest_excursion(err, along, 5.0) == (3, 30.0)
        assert longest_excursion(np.ones(4), np.arange(4.0), 5.0) == (0, 0.0)
        # a run to the end is measured to the last frame
        assert longest_excursion(np.array([1, 6, 6]), np.array([0.0, 5.0, 12.0]), 5.0) == (2, 7.0)
        with pytest.raises(ValueError, match="equal length"):
            longest_excursion(np.ones(3), np.ones(4))

    def test_summary_against_direct_computation(self):
        rng = np.random.default_rng(5)
        truth = constant_velocity_track(50)
        track = truth.copy()
        off = rng.normal(size=(50, 2)) * 3
        track[["x_m", "y_m"]] += off
        track = track.drop(index=[7, 8])  # frames without a position
        fixes = track.assign(status="ok", cov_xx=1.0, cov_xy=0.0, cov_yy=1.0)
        t = compare_tracks(truth, fixes, track.assign(x_m=track.x_m), truth).set_index("track")
        e = np.linalg.norm(np.delete(off, [7, 8], axis=0), axis=1)
        assert t.loc["fixes_only", "rmse_2d_m"] == pytest.approx(np.sqrt(np.mean(e**2)))
        assert t.loc["fixes_only", "median_2d_m"] == pytest.approx(np.median(e))
        assert t.loc["fixes_only", "pct_gt_5m"] == pytest.approx(100 * np.mean(e > 5))
        assert t.loc["fixes_only", "coverage"] == pytest.approx(48 / 50)
        assert t.loc["drift_only", "rmse_2d_m"] == 0.0

    def test_unknown_frames_rejected(self):
        truth = constant_velocity_track(5)
        other = truth.assign(frame_id=[f"x{k}" for k in range(5)])
        with pytest.raises(ValueError, match="not in the truth"):
            position_errors(other, truth)


class TestRobustInitialisation:
    """The first accepted fix must not drag the track off on its own (filter docstring)."""

    @staticmethod
    def _case(first_offset_m=(0.0, 0.0), prior_offset_m=(0.0, 0.0), n=60):
        rng = np.random.default_rng(4)
        truth = constant_velocity_track(n)
        prior = drifting_prior(truth, rng, heading_bias_deg=1.0, rw_per_m=0.01)
        prior[["x_m", "y_m"]] += np.asarray(prior_offset_m)
        fixes = simulate_fixes(truth, rng, sigma_m=1.0, outlier_rate=0.0)
        fixes.loc[0, ["x_m", "y_m"]] += np.asarray(first_offset_m)  # still status "ok"
        return truth, prior, fixes.drop(columns=["is_outlier"])

    def test_planted_30m_first_fix_is_held_and_the_track_recovered(self):
        truth, prior, fixes = self._case(first_offset_m=(24.0, -18.0))  # 30 m, flagged ok
        fused = fuse(fixes, prior)
        assert fused.decision.iloc[0] == "held"
        assert fused.decision.iloc[1] == "accepted"  # the good fix agrees with the prior
        err = position_errors(fused, truth).err_m.to_numpy()
        assert err.max() < 5.0, err.round(1)[:12]
        # the plain gate (confirmation off) accepts it and runs off: the rule is what saves it
        plain = fuse(fixes, prior, {"confirm_sigma": 0.0})
        assert plain.decision.iloc[0] == "accepted"
        e_plain = position_errors(plain, truth).err_m.to_numpy()
        assert e_plain[:5].min() > 20.0

    def test_genuine_large_prior_error_is_corrected_by_two_agreeing_fixes(self):
        truth, prior, fixes = self._case(prior_offset_m=(-21.0, 21.0))  # prior 30 m off at start
        fused = fuse(fixes, prior)
        assert list(fused.decision.iloc[:2]) == ["held", "confirmed"]
        err = position_errors(fused, truth).err_m.to_numpy()
        assert err[0] > 25.0 and err[1:].max() < 5.0, err.round(1)[:12]
