"""Tests of lightsout.tracking.smooth: the RTS pass over a recorded filter run.

The reference for the linear models is the batch least-squares posterior over every frame's state
given all fixes, written here from the models' equations (docs of ``lightsout.tracking.filter``),
not from the filter's code.
"""

import numpy as np
import pandas as pd
import pytest

from lightsout.tracking import FUSED_COLUMNS, Fix, FixFusionFilter, compare_tracks, fuse
from lightsout.tracking.smooth import SMOOTH_COLUMNS, rts_smooth, smoothed_track
from lightsout.tracking.synthetic import constant_velocity_track, drifting_prior, simulate_fixes

# every fix accepted, no confirmation: the forward run is a plain Kalman filter
PLAIN = {"gate_prob": 1 - 1e-12, "confirm_sigma": 0.0, "reacquire_n": 0}


def _flight(n: int, seed: int, start: np.ndarray, fix_every: int = 1):
    """Increments (row k: from frame k-1 to k; row 0 unused), times and fixes (xy, 2x2 cov) of
    a wandering flight from ``start``; None = no fix."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 2)) * 6.0 + [8.0, 3.0]
    d[0] = 0.0
    t = np.cumsum(rng.uniform(0.5, 2.0, n))
    true = start + np.cumsum(d, axis=0)
    fixes = []
    for k in range(n):
        if k % fix_every:
            fixes.append(None)
            continue
        A = rng.normal(size=(2, 2))
        R = A @ A.T * 0.5 + np.eye(2) * 0.4  # eigenvalues well above the filter's 0.25 m floor
        fixes.append((true[k] + rng.multivariate_normal([0, 0], R), R))
    return d, t, fixes


def _run(conf, start, d, t, fixes):
    filt = FixFusionFilter({**PLAIN, **conf}, record=True)
    filt.initialise(start)
    for k in range(len(fixes)):
        if k:
            filt.predict(d[k], t[k] - t[k - 1])
        f = fixes[k]
        filt.update(None if f is None else Fix(str(k), "ok", f[0], f[1]))
    return filt


def _batch_posterior(x0, P0, Fs, us, Qs, fixes, n_state):
    """Mean and covariance of all states given everything: the normal equations of
    sum |x0 - m0|^2_P0 + sum |x_k - F_k x_{k-1} - u_k|^2_Q_k + sum |z_k - H x_k|^2_R_k."""
    n = len(fixes)
    N = n * n_state
    A = np.zeros((N, N))
    b = np.zeros(N)

    def blk(k):
        return slice(k * n_state, (k + 1) * n_state)

    W0 = np.linalg.inv(P0)
    A[blk(0), blk(0)] += W0
    b[blk(0)] += W0 @ x0
    for k in range(1, n):
        # residual x_k - F x_{k-1} - u = J [x_{k-1}; x_k] - u with J = [-F, I]
        J = np.zeros((n_state, N))
        J[:, blk(k - 1)] = -Fs[k]
        J[:, blk(k)] = np.eye(n_state)
        W = np.linalg.inv(Qs[k])
        A += J.T @ W @ J
        b += J.T @ W @ us[k]
    H = np.zeros((2, n_state))
    H[:, :2] = np.eye(2)
    for k, f in enumerate(fixes):
        if f is not None:
            W = np.linalg.inv(f[1])
            A[blk(k), blk(k)] += H.T @ W @ H
            b[blk(k)] += H.T @ W @ f[0]
    cov = np.linalg.inv(A)
    mean = cov @ b
    return mean.reshape(n, n_state), np.stack([cov[blk(k), blk(k)] for k in range(n)])


@pytest.mark.parametrize("fix_every", [1, 3])
def test_position_only_smoother_is_the_batch_posterior(fix_every):
    conf = {"init_sigma_m": 10.0, "drift_per_m": 0.05, "drift_var_per_s": 0.02}
    n = 40
    start = np.array([3.0, -2.0])
    d, t, fixes = _flight(n, fix_every, start, fix_every=fix_every)
    filt = _run(conf, start, d, t, fixes)
    xs, Ps = rts_smooth(filt.steps)
    # the model: p_k = p_{k-1} + d_k + w, var(w) = (0.05 |d_k|)^2 + 0.02 dt per axis
    Fs = [np.eye(2)] * n
    Qs = [None] + [
        np.eye(2) * ((0.05 * np.linalg.norm(d[k])) ** 2 + 0.02 * (t[k] - t[k - 1]))
        for k in range(1, n)
    ]
    mean, cov = _batch_posterior(start, np.eye(2) * 100.0, Fs, d, Qs, fixes, 2)
    np.testing.assert_allclose(xs, mean, atol=1e-8)
    np.testing.assert_allclose(Ps, cov, atol=1e-8)
    # the last frame's smoothed state is the filter's; earlier ones use later fixes and are
    # tighter than the filter's
    np.testing.assert_allclose(xs[-1], filt.steps[-1].x)
    filt_var = np.array([np.trace(s.P[:2, :2]) for s in filt.steps])
    assert (np.trace(Ps, axis1=1, axis2=2)[:-1] < filt_var[:-1]).all()


def test_drift_rate_states_smoother_is_the_batch_posterior():
    conf = {"vio_drift_states": True, "init_sigma_m": 5.0, "drift_per_m": 0.03,
            "drift_var_per_s": 0.0, "init_drift_rate_sigma": 0.02, "drift_rate_rw_per_m": 3e-4}  # fmt: skip
    n = 30
    start = np.array([0.0, 0.0])
    d, t, fixes = _flight(n, 7, start, fix_every=2)
    filt = _run(conf, start, d, t, fixes)
    xs, Ps = rts_smooth(filt.steps)
    # the model: p_k = p_{k-1} + d_k + |d_k| c_{k-1} + w_p, c_k = c_{k-1} + w_c
    Fs, us, Qs = [None], [None], [None]
    for k in range(1, n):
        dist = np.linalg.norm(d[k])
        F = np.eye(4)
        F[:2, 2:] = dist * np.eye(2)
        Fs.append(F)
        us.append(np.concatenate([d[k], [0.0, 0.0]]))
        Qs.append(np.diag([(0.03 * dist) ** 2] * 2 + [(3e-4) ** 2 * dist] * 2))
    P0 = np.diag([25.0, 25.0, 0.02**2, 0.02**2])
    mean, cov = _batch_posterior(np.zeros(4), P0, Fs, us, Qs, fixes, 4)
    np.testing.assert_allclose(xs, mean, atol=1e-7)
    np.testing.assert_allclose(Ps[:, :2, :2], cov[:, :2, :2], atol=1e-8)


def test_no_information_crosses_a_reacquisition():
    """A run of consistent far fixes makes the filter re-acquire; frames before that keep what
    they would have had if the flight had ended there."""
    truth = constant_velocity_track(60)
    rng = np.random.default_rng(3)
    prior = drifting_prior(truth, rng, heading_bias_deg=0.0, scale_err=0.0, rw_per_m=0.005)
    fixes = simulate_fixes(truth, rng, sigma_m=0.7, outlier_rate=0.0)
    fixes.loc[30:, ["x_m", "y_m"]] += 40.0  # the map "moves": a lock the filter must give up
    filt = FixFusionFilter({"reacquire_n": 3}, record=True)
    filt.initialise(prior[["x_m", "y_m"]].to_numpy()[0])
    pxy = prior[["x_m", "y_m"]].to_numpy()
    decisions = []
    for k, row in enumerate(fixes.to_dict("records")):
        if k:
            filt.predict(pxy[k] - pxy[k - 1], 1.0)
        decisions.append(filt.update(row).decision)
    k_re = decisions.index("reacquired")
    assert k_re > 30 and filt.steps[k_re].reset
    xs, Ps = rts_smooth(filt.steps)
    xs_cut, Ps_cut = rts_smooth(filt.steps[:k_re])
    np.testing.assert_array_equal(xs[:k_re], xs_cut)
    np.testing.assert_array_equal(Ps[:k_re], Ps_cut)
    # after the re-acquisition the smoothed track follows the moved fixes
    moved = truth[["x_m", "y_m"]].to_numpy()[k_re:] + 40.0
    assert np.linalg.norm(xs[k_re:, :2] - moved, axis=1).max() < 3.0


def test_fuse_writes_the_smoothed_track_and_it_beats_the_filter():
    """With the heading and scale states (the extended smoother) on seeded flights: the smoothed
    track is closer to the truth than the causal one, and never further at the last frame."""
    better = []
    for seed in range(4):
        truth = constant_velocity_track(150)
        rng = np.random.default_rng(seed)
        prior = drifting_prior(truth, rng, heading_bias_deg=2.0, scale_err=0.01, rw_per_m=0.01)
        fixes = simulate_fixes(truth, rng, sigma_m=1.5, outlier_rate=0.05, outlier_run=2)
        fused = fuse(fixes, prior, {"vio_bias_states": True})
        assert list(fused.columns) == FUSED_COLUMNS and set(SMOOTH_COLUMNS) <= set(fused.columns)
        smooth = smoothed_track(fused)
        assert np.isfinite(smooth[["x_m", "y_m", "cov_xx", "cov_yy"]].to_numpy()).all()
        np.testing.assert_allclose(smooth[["x_m", "y_m"]].iloc[-1], fused[["x_m", "y_m"]].iloc[-1])
        table = compare_tracks(prior, fixes, fused, truth).set_index("track").rmse_2d_m
        smooth_table = compare_tracks(prior, fixes, smooth, truth).set_index("track").rmse_2d_m
        better.append(smooth_table["fused"] / table["fused"])
    assert max(better) < 0.9, better


def test_bad_recordings_are_refused():
    with pytest.raises(ValueError, match="record=True"):
        rts_smooth([])
    filt = FixFusionFilter(record=True)
    filt.initialise([0.0, 0.0])
    filt.steps[0].P[0, 0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        rts_smooth(filt.steps)
    with pytest.raises(ValueError, match="smoothed columns"):
        smoothed_track(pd.DataFrame({"frame_id": ["a"], "time_s": [0.0]}))
