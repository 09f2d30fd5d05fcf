"""The grid belief (a point-mass filter over the planar position) and the closed loop's use of it,
against closed-form Gaussians and hand-made two-basin loss surfaces."""

import numpy as np
import pandas as pd
import pytest

from lightsout.config import ConfigError
from lightsout.geometry import camera_preset
from lightsout.localization.search import FrameInput, FrameResult, grid_around
from lightsout.tracking.belief import GridBelief
from lightsout.tracking.closed_loop import run_closed_loop
from lightsout.tracking.filter import Fix, FixFusionFilter


def _moments(b: GridBelief) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = b.axes()
    gx, gy = np.meshgrid(xs, ys)
    p = b.b
    m = np.array([(p * gx).sum(), (p * gy).sum()])
    dx, dy = gx - m[0], gy - m[1]
    C = np.array([[(p * dx * dx).sum(), (p * dx * dy).sum()], [0.0, (p * dy * dy).sum()]])
    C[1, 0] = C[0, 1]
    return m, C


def test_reset_is_the_gaussian_and_its_penalty_the_gaussian_nats():
    b = GridBelief({"cell_m": 0.5, "half_width_m": 30.0, "floor": 0.0, "loss_per_nat": 0.5})
    b.reset(np.array([10.0, -4.0]), 3.0)
    m, C = _moments(b)
    np.testing.assert_allclose(m, [10.0, -4.0], atol=1e-9)
    np.testing.assert_allclose(C, 9.0 * np.eye(2), rtol=1e-3, atol=1e-9)
    # within r of the centre: the Rayleigh distribution's 1 - exp(-r^2 / 2 sigma^2)
    for r in (2.0, 3.0, 6.0):
        assert b.mass_near(np.array([10.0, -4.0]), r) == pytest.approx(
            1 - np.exp(-(r**2) / 18.0), abs=0.02
        )
    # at grid points the penalty is loss_per_nat times the Gaussian's nats from its peak
    cands = np.array([[10.0, -4.0], [13.0, -4.0], [10.0, 2.0], [7.5, -1.5]])
    d2 = ((cands - [10.0, -4.0]) ** 2).sum(1)
    np.testing.assert_allclose(b.penalty()(cands), 0.5 * d2 / 18.0, atol=1e-9)
    np.testing.assert_array_equal(b.mode(), [10.0, -4.0])
    assert np.isnan(b.mass_near(np.array([np.nan, 0.0])))


def test_predict_moves_the_mass_by_the_step_and_adds_its_variance():
    b = GridBelief({"cell_m": 0.5, "half_width_m": 40.0, "floor": 0.0})
    b.reset(np.zeros(2), 2.0)
    step = np.array([3.3, -1.7])  # not a whole number of cells
    b.predict(step, 1.5, anchor=np.array([6.0, 6.0]))
    m, C = _moments(b)
    np.testing.assert_allclose(m, step, atol=1e-6)  # re-anchoring does not move it
    np.testing.assert_allclose(C, (4.0 + 2.25) * np.eye(2), rtol=2e-3, atol=1e-6)
    assert b.b.sum() == pytest.approx(1.0)
    # the grid now sits about the anchor, by whole cells
    xs, ys = b.axes()
    assert abs(xs[b.k] - 6.0) <= 0.25 and abs(ys[b.k] - 6.0) <= 0.25
    # mass that leaves the grid is dropped; a grid left empty starts afresh, uniform
    b.predict(np.zeros(2), 0.0, anchor=np.array([500.0, 0.0]))
    assert np.allclose(b.b, 1.0 / b.b.size)


def _two_basins(centre, a, b_xy, depth_a, depth_b, half_width=20.0, spacing=4.0):
    cands, n = grid_around(np.asarray(centre, float), half_width, spacing)

    def well(p):
        return np.exp(-((cands - p) ** 2).sum(1) / (2 * 1.5**2))

    loss = 1.0 - depth_a * well(np.asarray(a)) - depth_b * well(np.asarray(b_xy))
    return cands, loss, n


def test_update_is_bayes_rule_on_the_surface():
    # a flat belief and two basins of losses differing by dL: their masses differ by exp(dL / w)
    w = 0.1
    b = GridBelief({"cell_m": 4.0, "half_width_m": 40.0, "floor": 0.0, "loss_per_nat": w})
    b.reset(np.zeros(2), 1e6)
    cands, loss, n = _two_basins([0, 0], [-8.0, 0.0], [8.0, 0.0], 0.5, 0.4)
    b.update(cands, loss, n)
    ma, mb = b.mass_near(np.array([-8.0, 0.0]), 0.1), b.mass_near(np.array([8.0, 0.0]), 0.1)
    assert ma / mb == pytest.approx(np.exp(0.1 / w), rel=1e-6)
    # cells outside the searched square get the surface's median: no better than anywhere
    far = b.mass_near(np.array([36.0, 36.0]), 0.1)
    mid = b.mass_near(np.array([0.0, 16.0]), 0.1)  # inside, a candidate
    l_mid = loss[np.argmin(np.hypot(cands[:, 0], cands[:, 1] - 16.0))]
    assert far == pytest.approx(mid * np.exp(-(np.median(loss) - l_mid) / w), rel=1e-6)
    # a prior near the shallower basin outweighs a small loss advantage
    b.reset(np.array([8.0, 0.0]), 3.0)
    b.update(cands, loss, n)
    assert b.mass_near(np.array([8.0, 0.0])) > 0.9
    # a surface with nothing finite teaches nothing
    before = b.b.copy()
    b.update(cands, np.full(len(cands), np.inf), n)
    np.testing.assert_array_equal(b.b, before)


def test_bad_conf_and_use_before_reset():
    for bad in ({"cell_m": 0.0}, {"floor": 1.0}, {"veto_below": 0.7, "take_above": 0.6}):
        with pytest.raises(ValueError):
            GridBelief(bad)
    with pytest.raises(ConfigError):
        GridBelief({"no_such_key": 1})
    with pytest.raises(RuntimeError, match="before reset"):
        GridBelief().mode()


def test_forced_fix_reinitialises_a_track_the_gate_would_keep():
    f = FixFusionFilter({"init_sigma_m": 1.0})
    f.initialise(np.zeros(2))
    f.update(Fix("0", "ok", np.zeros(2), 0.1 * np.eye(2)))
    f.predict(np.array([10.0, 0.0]))
    far = Fix("1", "ok", np.array([25.0, 0.0]), 0.25 * np.eye(2))
    g = FixFusionFilter({"init_sigma_m": 1.0})
    g.initialise(np.zeros(2))
    g.update(Fix("0", "ok", np.zeros(2), 0.1 * np.eye(2)))
    g.predict(np.array([10.0, 0.0]))
    assert g.update(far).decision == "gated"
    out = f.update(far, force=True)
    assert out.decision == "reacquired" and out.status == "tracking"
    np.testing.assert_allclose(f.position, [25.0, 0.0])
    np.testing.assert_allclose(f.position_cov, 0.25 * np.eye(2))
    # a fix the gate passes is taken as without force
    near = Fix("2", "ok", np.array([35.5, 0.0]), 0.25 * np.eye(2))
    f.predict(np.array([10.0, 0.0]))
    assert f.update(near, force=True).decision == "accepted"


class _SurfaceLocalizer:
    """Stands in for ``search.Localizer``: each frame's whole-region surface is a hand-made
    two-basin loss about the search's centre (the truth's basin, and on some frames a deeper one
    5 m east); the fix is the coarse argmin of loss plus the frame's prior penalty, as the real
    search chooses its basin."""

    def __init__(self, truths, wrong_frames):
        self.truths, self.wrong = truths, wrong_frames
        self.k = 0

    def localize(self, fr):
        t = self.truths[self.k]
        deep = self.k in self.wrong
        cands, loss, n = _two_basins(
            fr.prior_xy, t, t + [5.0, 0.0], 0.5, 0.6 if deep else 0.0, fr.search_radius_m, 1.0
        )
        choose = loss if fr.prior_penalty is None else loss + fr.prior_penalty(cands)
        best = int(np.argmin(choose))
        self.k += 1
        return FrameResult(
            fr.frame_id, "ok", "", cands[best].copy(), 0.25 * np.eye(2), float(loss[best]),
            surfaces=[(cands, loss, n)],
        )  # fmt: skip


def _straight(n, offset=None):
    truths = np.c_[40.0 * np.arange(n), np.zeros(n)]
    prior_xy = truths.copy() if offset is None else truths + offset
    prior = pd.DataFrame({"frame_id": [f"{k:02d}" for k in range(n)], "time_s": np.arange(n),
                          "x_m": prior_xy[:, 0], "y_m": prior_xy[:, 1]})  # fmt: skip
    cam = camera_preset("h20t_thermal").scaled(0.25)
    frames = [FrameInput(f"{k:02d}", None, cam, np.eye(3), 100.0, truths[k]) for k in range(n)]
    return truths, prior, frames


def _first_right(truths, frames, prior, conf, k0=0):
    cl = run_closed_loop(_SurfaceLocalizer(truths, set()), frames, prior, conf)
    e = np.hypot(cl.x_m - truths[:, 0], cl.y_m - truths[:, 1])[k0:]
    return (k0 + int(np.argmax(e < 1.0)) if (e < 1.0).any() else len(truths)), cl


CONF = {"filter": {"init_sigma_m": 2.0, "drift_per_m": 0.04, "reacquire_n": 3}}


def test_the_belief_keeps_the_basin_a_few_deeper_wrong_ones_would_take():
    truths, prior, frames = _straight(16)
    wrong = {5, 6, 7}
    conf = CONF
    alone = run_closed_loop(_SurfaceLocalizer(truths, wrong), frames, prior, conf)
    e_alone = np.hypot(alone.x_m - truths[:, 0], alone.y_m - truths[:, 1])
    # without the belief the filter takes the deeper wrong basin (5 m off, inside its gate)
    assert e_alone[5:8].max() > 3.0, e_alone.round(2)
    bconf = {**conf, "belief": {"enabled": True, "loss_per_nat": 0.05, "choose": True}}
    withb = run_closed_loop(_SurfaceLocalizer(truths, wrong), frames, prior, bconf)
    e_with = np.hypot(withb.x_m - truths[:, 0], withb.y_m - truths[:, 1])
    assert e_with.max() < 1.0, e_with.round(2)
    assert withb.belief_fix_mass.notna().all() and alone.belief_fix_mass.isna().all()
    # not weighing in the choice, the belief still vetoes the wrong fixes: the filter skips them
    bconf["belief"]["choose"] = False
    veto = run_closed_loop(_SurfaceLocalizer(truths, wrong), frames, prior, bconf)
    e_veto = np.hypot(veto.x_m - truths[:, 0], veto.y_m - truths[:, 1])
    assert e_veto.max() < 1.0, e_veto.round(2)
    assert (veto.decision.iloc[5:8] == "skipped_status").all()
    assert (veto.belief_fix_mass.iloc[5:8] < 0.2).all() and (veto.fix_status == "ok").all()


def test_an_anchored_track_the_odometry_throws_off_is_reanchored_sooner():
    # the odometry's step into frame 6 is 10 m too long: the prediction is 10 m off, and the
    # filter (anchored, sure of itself) gates the right fixes of frames 6 and 7. The belief, moved
    # by the same step, weighs frame 6's surface against it: it vetoes that fix, which it does not
    # yet hold, and on frame 7 holds the fix and not the prediction: the filter re-anchors on it
    offset = np.zeros((16, 2))
    offset[6:, 0] = 10.0
    truths, prior, frames = _straight(16, offset)
    k_alone, alone = _first_right(truths, frames, prior, CONF, k0=6)
    bconf = {**CONF, "belief": {"enabled": True, "loss_per_nat": 0.05}}
    k_belief, withb = _first_right(truths, frames, prior, bconf, k0=6)
    assert list(alone.decision.iloc[6:9]) == ["gated", "gated", "accepted"] and k_alone == 8
    assert list(withb.decision.iloc[6:8]) == ["skipped_status", "reacquired"] and k_belief == 7
    assert withb.belief_pred_mass.iloc[7] < 0.2 and withb.belief_fix_mass.iloc[7] >= 0.6


def test_an_unanchored_track_keeps_its_own_rule_and_choose_locks_in():
    # the onboard prior starts 15 m east of the truth and the filter is sure of it (2 m): not
    # yet anchored, it needs agreeing fixes to move (re-acquisition), and the belief does not
    # force it there: on west's misleading surfaces that forced a track 50 m off
    truths, prior, frames = _straight(12, np.array([15.0, 0.0]))
    k_alone, alone = _first_right(truths, frames, prior, CONF)
    bconf = {**CONF, "belief": {"enabled": True, "loss_per_nat": 0.05}}
    k_belief, withb = _first_right(truths, frames, prior, bconf)
    assert alone.decision.iloc[k_alone] == "reacquired" and k_alone < 12
    # the belief vetoes the first fixes (the loss's best in a square that misses the truth), so
    # they are no evidence for the filter's re-acquisition, which then takes longer: the filter
    # moves by its confirmation rule, a far fix held until a second agrees, not by force
    assert (withb.decision.iloc[:3] == "skipped_status").all()
    assert withb.decision.iloc[k_belief] == "confirmed" and k_alone < k_belief < 12
    assert not withb.decision.iloc[:k_belief].isin(["reacquired", "accepted"]).any()
    # weighing in the basin choice, the same belief, still about the wrong start, makes the fix
    # the prediction's own: the filter takes it, and the track stays wrong for longer
    choose = {**CONF, "belief": {"enabled": True, "loss_per_nat": 0.05, "choose": True}}
    k_choose, chosen = _first_right(truths, frames, prior, choose)
    assert k_choose > k_alone
    assert (chosen.decision.iloc[:k_alone] == "accepted").all()
