import numpy as np
import pytest

from lightsout.geometry import R_enu_from_cv_dji
from lightsout.geometry.geodesy import LocalFrame
from lightsout.localization.search import (
    FrameInput,
    Localizer,
    calibrate_prior_weight,
    calibrate_temperature,
    coarse_to_fine,
    quadratic_fit,
)
from lightsout.localization.synthetic import SyntheticScene, edge_map, render_labels
from lightsout.semantic_map import SemanticMap
from lightsout.taxonomy import IMPERVIOUS, LOW_VEGETATION, WATER


def _frame(frame, small_camera, prior_offset=(6.3, -4.1), **kw) -> FrameInput:
    labels, R, C = frame
    args = dict(
        frame_id="f",
        labels=labels,
        camera=small_camera,
        R_enu_from_cam=R,
        height_m=C[2],
        prior_xy=C[:2] + np.array(prior_offset),
    )
    args.update(kw)
    return FrameInput(**args)


class TestCoarseToFine:
    def test_finds_a_planted_optimum(self):
        # a smooth bowl with a narrow planted well; the coarse level must see the well's basin
        target = np.array([7.3, -11.6])

        def evaluate(level, centre, hw, cands):
            d = np.linalg.norm(cands - target, axis=1)
            return np.minimum(d, 6.0) + 0.01 * np.linalg.norm(cands, axis=1)

        for final in ("grid", "climb"):
            s = coarse_to_fine(evaluate, np.zeros(2), 30.0, [4.0, 1.0, 0.25], 1.0, final)
            cands, loss, _ = s[-1]
            assert np.linalg.norm(cands[np.argmin(loss)] - target) <= 0.25 * np.sqrt(2) / 2 + 1e-9

    def test_climb_walks_to_the_optimum_and_ends_centred(self):
        # level 0 (30 m spacing) ends at the origin, 1.1 m from the optimum: the descent must walk
        # there, visit each candidate once, and end with the optimum at the centre of its 3x3
        target = np.array([1.0, -0.5])
        visits = []

        def evaluate(level, centre, hw, cands):
            if level == 1:
                visits.extend(map(tuple, np.round(cands, 6)))
            return np.linalg.norm(cands - target, axis=1)

        s = coarse_to_fine(evaluate, np.zeros(2), 30.0, [30.0, 0.25], 1.0, "climb")
        cands, loss, n = s[-1]
        assert n == 3 and np.argmin(loss) == 4
        np.testing.assert_allclose(cands[4], target, atol=1e-9)
        assert len(visits) == len(set(visits)) < 9 * 5  # each once, and far fewer than a grid

    def test_climb_stops_at_its_reach(self):
        # a loss that falls forever along +x: the descent stops where the full grid would end
        def evaluate(level, centre, hw, cands):
            return -cands[:, 0]

        s = coarse_to_fine(evaluate, np.zeros(2), 30.0, [4.0, 1.0, 0.25], 1.0, "climb")
        best = s[-1][0][np.argmin(s[-1][1])]
        prev_best = s[1][0][np.argmin(s[1][1])]
        assert np.abs(best - prev_best).max() <= 1.0 * 1.0 + 0.25 + 1e-9

    def test_climb_recentres_past_its_reach(self):
        # the fine level's optimum lies 2.5 m from where the coarser levels put it: one reach
        # (1.25 m) leaves the descent on the edge of its area, two re-centred areas get there
        coarse_target, fine_target = np.array([3.0, 2.0]), np.array([5.5, 2.0])
        centres = []

        def evaluate(level, centre, hw, cands):
            if level == 2:
                centres.append(tuple(np.round(centre, 6)))
            target = fine_target if level == 2 else coarse_target
            return np.linalg.norm(cands - target, axis=1)

        stuck = coarse_to_fine(evaluate, np.zeros(2), 30.0, [4.0, 1.0, 0.25], 1.0, "climb")
        cands, loss, _ = stuck[-1]
        assert not np.isfinite(loss).all()  # on the border: no 3x3 for the covariance
        centres.clear()
        s = coarse_to_fine(evaluate, np.zeros(2), 30.0, [4.0, 1.0, 0.25], 1.0, "climb", recentres=2)
        cands, loss, n = s[-1]
        assert n == 3 and np.argmin(loss) == 4 and np.isfinite(loss).all()
        np.testing.assert_allclose(cands[4], fine_target, atol=1e-9)
        assert len(set(centres)) == 3  # the level was prepared about three centres

    def test_recentred_climb_stops_after_its_recentres(self):
        def evaluate(level, centre, hw, cands):
            if level == 2:
                return np.abs(cands[:, 1] - 2.0) - cands[:, 0]  # falls forever along +x
            return np.linalg.norm(cands - np.array([3.0, 2.0]), axis=1)

        s = coarse_to_fine(evaluate, np.zeros(2), 30.0, [4.0, 1.0, 0.25], 1.0, "climb", recentres=2)
        best = s[-1][0][np.argmin(s[-1][1])]
        prev_best = s[1][0][np.argmin(s[1][1])]
        np.testing.assert_allclose(best - prev_best, [3 * 1.25, 0.0], atol=1e-9)

    def test_candidates_stay_in_the_region(self):
        seen = []

        def evaluate(level, centre, hw, cands):
            seen.append(cands)
            return cands[:, 0]  # pulls to -x forever

        coarse_to_fine(evaluate, np.array([100.0, 50.0]), 10.0, [4.0, 1.0], 2.0)
        allc = np.concatenate(seen)
        assert np.all(np.abs(allc - [100.0, 50.0]) <= 10.0 + 1e-9)

    def test_penalty_chooses_the_basin_and_the_loss_places_the_fix(self):
        # two wells: A deeper but 20 m from the prior, B 0.3 shallower and 1.4 m from it. The
        # penalty (a prior about B) makes the coarse levels choose B; the final descent is the
        # loss's alone, so the fix is B's own minimum, not pulled towards the prior's centre
        a, b, prior = np.array([12.0, 0.0]), np.array([-8.0, 4.0]), np.array([-7.0, 3.0])

        def evaluate(level, centre, hw, cands):
            da = np.linalg.norm(cands - a, axis=1)
            db = np.linalg.norm(cands - b, axis=1)
            return np.minimum(np.minimum(da, 6.0), np.minimum(db, 6.0) + 0.3)

        def penalty(cands):
            return 0.1 * np.sum((cands - prior) ** 2, axis=1)

        for final in ("grid", "climb"):
            plain = coarse_to_fine(evaluate, prior, 30.0, [4.0, 1.0, 0.25], 1.0, final)
            pen = coarse_to_fine(evaluate, prior, 30.0, [4.0, 1.0, 0.25], 1.0, final, 0, penalty)
            best = [s[-1][0][np.argmin(s[-1][1])] for s in (plain, pen)]
            np.testing.assert_allclose(best[0], a, atol=1e-9)
            np.testing.assert_allclose(best[1], b, atol=1e-9)
            # the surfaces hold the losses alone
            cands, loss, _ = pen[0]
            inside = np.isfinite(loss)
            assert inside.sum() > 200
            np.testing.assert_array_equal(loss[inside], evaluate(0, prior, 30.0, cands[inside]))

    def test_quadratic_fit_recovers_a_quadratic(self):
        H = np.array([[3.0, 0.5], [0.5, 1.0]])
        g = np.array([0.2, -0.1])
        o = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1]), -1).reshape(-1, 2) * 0.25
        v = 2.0 + o @ g + 0.5 * np.einsum("ni,ij,nj->n", o, H, o)
        g2, H2, c = quadratic_fit(o, v)
        np.testing.assert_allclose(H2, H, atol=1e-9)
        np.testing.assert_allclose(g2, g, atol=1e-9)


class TestLocalizer:
    @pytest.mark.parametrize("backend", ["fast", "reference"])
    def test_recovers_truth(self, scene, frame, small_camera, backend):
        _, m = scene
        radius = 30.0 if backend == "fast" else 8.0
        res = Localizer(m, None, {"backend": backend, "search_radius_m": radius}).localize(
            _frame(frame, small_camera)
        )
        assert res.status in ("ok", "low_evidence")
        assert np.linalg.norm(res.xy - frame[2][:2]) < 0.25
        assert np.all(np.linalg.eigvalsh(res.cov) > 0)

    def test_fast_and_reference_agree(self, scene, frame, small_camera):
        _, m = scene
        conf = {"search_radius_m": 6.0}
        a = Localizer(m, None, conf).localize(_frame(frame, small_camera, (2.2, 3.1)))
        b = Localizer(m, None, {**conf, "backend": "reference"}).localize(
            _frame(frame, small_camera, (2.2, 3.1))
        )
        assert np.linalg.norm(a.xy - b.xy) < 0.1

    def test_prefetch_feeds_the_full_resolution_level(
        self, scene, frame, small_camera, monkeypatch
    ):
        from lightsout.localization import search

        _, m = scene
        conf = {"search_radius_m": 10.0}
        a = Localizer(m, None, conf).localize(_frame(frame, small_camera))
        calls = []
        real = search.prefetch_edge_costs

        def counting(*args):
            calls.append(args[0].shape)
            return real(*args)

        monkeypatch.setattr(search, "prefetch_edge_costs", counting)
        b = Localizer(m, None, conf).localize(_frame(frame, small_camera))
        assert calls == [(small_camera.height, small_camera.width)]  # once, at full resolution
        monkeypatch.setattr(search, "prefetch_edge_costs", lambda *args: None)  # computed in place
        c = Localizer(m, None, conf).localize(_frame(frame, small_camera))
        np.testing.assert_array_equal(a.xy, b.xy)
        np.testing.assert_array_equal(a.xy, c.xy)
        np.testing.assert_array_equal(a.cov, c.cov)

    def test_model_sigma_adds_an_isotropic_variance(self, scene, frame, small_camera):
        _, m = scene
        a = Localizer(m, None, {"search_radius_m": 10.0}).localize(_frame(frame, small_camera))
        b = Localizer(m, None, {"search_radius_m": 10.0, "model_sigma_m": 0.5}).localize(
            _frame(frame, small_camera)
        )
        np.testing.assert_array_equal(a.xy, b.xy)
        assert a.status == b.status
        np.testing.assert_allclose(b.cov - a.cov, 0.25 * np.eye(2), atol=1e-12)
        with pytest.raises(ValueError, match="model_sigma_m must be >= 0"):
            Localizer(m, None, {"model_sigma_m": -1.0})

    def test_climb_recentres_must_be_a_count(self, scene):
        _, m = scene
        for bad in (-1, 1.5, True):
            with pytest.raises(ValueError, match="climb_recentres must be an integer >= 0"):
                Localizer(m, None, {"climb_recentres": bad})

    def test_deterministic(self, scene, frame, small_camera):
        _, m = scene
        loc = Localizer(m, None, {"search_radius_m": 10.0})
        a, b = loc.localize(_frame(frame, small_camera)), loc.localize(_frame(frame, small_camera))
        np.testing.assert_array_equal(a.xy, b.xy)

    def test_unknown_conf_key(self, scene):
        from lightsout.config import ConfigError

        with pytest.raises(ConfigError, match="radius"):
            Localizer(scene[1], None, {"radius": 3})

    @pytest.mark.parametrize(
        "change, status, words",
        [
            ({"R_enu_from_cam": np.full((3, 3), np.nan)}, "bad_input", "attitude"),
            ({"R_enu_from_cam": None}, "bad_input", "attitude"),
            ({"height_m": float("nan")}, "bad_input", "height"),
            ({"labels": None}, "bad_input", "no class map"),
            ({"labels": np.zeros((10, 10), np.uint8)}, "bad_input", "intrinsics"),
            ({"prior_xy": np.array([5000.0, 5000.0])}, "outside_map", "no map points"),
            ({"labels": np.full((128, 160), LOW_VEGETATION, np.uint8)}, "low_evidence", "no edges"),
            ({"prior_xy": np.array([np.nan, 1.0])}, "bad_input", "prior"),
        ],
    )
    def test_bad_input_gets_a_status_not_an_exception(
        self, scene, frame, small_camera, change, status, words
    ):
        res = Localizer(scene[1], None, {"search_radius_m": 10.0}).localize(
            _frame(frame, small_camera, **change)
        )
        assert res.status == status and words in res.reason
        assert np.all(np.isnan(res.xy))

    def test_map_with_no_points_in_view(self, frame, small_camera):
        far = SemanticMap(
            np.array([[900.0, 900.0, 0.0], [901.0, 900.0, 0.0]]),
            np.array([IMPERVIOUS, WATER]),
            LocalFrame(47, 8, 400),
        )
        res = Localizer(far, None, {}).localize(_frame(frame, small_camera))
        assert res.status == "outside_map" and np.all(np.isnan(res.xy))

    def test_stripes_are_ambiguous_along_the_stripes(self, small_camera):
        # classes change only along x (north-south stripes): y is unobservable
        n = 640
        ground = np.full((n, n), LOW_VEGETATION, np.uint8)
        for x0 in range(0, n, 48):
            ground[:, x0 : x0 + 16] = IMPERVIOUS
        s = SyntheticScene(ground, 0.25, np.zeros((0, 5)))
        m = edge_map(s)
        R = R_enu_from_cv_dji(0.0, -90.0, 0.0)
        C = np.array([80.0, 80.0, 100.0])
        fr = FrameInput(
            "s", render_labels(s, small_camera, R, C), small_camera, R, C[2], C[:2] + [1.0, 3.0]
        )
        res = Localizer(m, None, {"search_radius_m": 10.0}).localize(fr)
        assert res.status == "ambiguous"

    def test_prior_weighs_in_the_basin_choice(self, small_camera):
        # a scene that repeats every 12 m in x: the truth and its copies 12 m apart are basins
        # of nearly one loss, and about a centre 3 m from the truth the loss alone prefers the
        # copy 12 m the other way. A prior about that centre makes the search choose the truth,
        # at the loss's own optimum (3 m from the prior's centre), and no longer ambiguous
        n = 800
        ground = np.full((n, n), LOW_VEGETATION, np.uint8)
        for x0 in range(0, n, 48):
            ground[:, x0 : x0 + 16] = IMPERVIOUS
        for y0 in range(0, n, 160):
            ground[y0 : y0 + 20, :] = WATER  # y observable, with a period far beyond the search
        s = SyntheticScene(ground, 0.25, np.zeros((0, 5)))
        m = edge_map(s)
        R = R_enu_from_cv_dji(0.0, -90.0, 0.0)
        C = np.array([100.0, 100.0, 100.0])
        labels = render_labels(s, small_camera, R, C)
        centre = C[:2] + [3.0, -0.4]

        def run(conf, **kw):
            fr = FrameInput("p", labels, small_camera, R, C[2], centre, **kw)
            return Localizer(m, None, {"search_radius_m": 18.0, **conf}).localize(fr)

        tight = 4.0 * np.eye(2)
        off = run({}, prior_cov=tight)
        assert off.status == "ambiguous"
        assert np.linalg.norm(off.xy - (C[:2] - [12.0, 0.0])) < 0.25  # the copy, by the loss
        unweighed = run({"prior_loss_per_nat": 1.0})  # no prior_cov: nothing to weigh
        np.testing.assert_array_equal(off.xy, unweighed.xy)
        assert off.prior_moved_m == unweighed.prior_moved_m == 0.0
        on = run({"prior_loss_per_nat": 1.0}, prior_cov=tight)
        assert np.linalg.norm(on.xy - C[:2]) < 0.25 and on.status == "ok"
        assert on.prior_moved_m >= 8.0
        # the copies spread the unweighed fix's covariance over metres; the prior's basin alone not
        sigma = [np.sqrt(np.linalg.eigvalsh(r.cov).max()) for r in (off, on)]
        assert sigma[0] > 5.0 and sigma[1] < 0.5
        # a prior that weighs nothing (huge covariance) changes nothing
        wide = run({"prior_loss_per_nat": 1.0}, prior_cov=1e8 * np.eye(2))
        np.testing.assert_array_equal(wide.xy, off.xy)
        with pytest.raises(ValueError, match="prior_loss_per_nat must be >= 0"):
            Localizer(m, None, {"prior_loss_per_nat": -0.1})
        for bad in (np.full((2, 2), np.nan), np.array([[1.0, 0.5], [0.0, 1.0]]), -np.eye(2)):
            r = run({"prior_loss_per_nat": 1.0}, prior_cov=bad)
            assert r.status == "bad_input" and "prior covariance" in r.reason

    def test_calibrate_prior_weight_recovers_the_weight_that_drew_the_truths(self):
        # truths drawn from exp(-L / w) over random surfaces: the fit gives w back
        rng = np.random.default_rng(3)
        g = np.arange(-5, 6) * 4.0
        gy, gx = np.meshgrid(g, g, indexing="ij")
        cands = np.stack([gx.ravel(), gy.ravel()], -1)
        for w in (0.05, 0.5):
            surfaces, truths = [], []
            for _ in range(400):
                loss = 2.0 + np.abs(rng.normal(0.0, 1.5, len(cands)))
                p = np.exp(-(loss - loss.min()) / w)
                i = rng.choice(len(cands), p=p / p.sum())
                surfaces.append((cands, loss))
                truths.append(cands[i] + rng.uniform(-1.9, 1.9, 2))  # nearest is still cell i
            assert calibrate_prior_weight(surfaces, np.array(truths)) == pytest.approx(w, rel=0.15)
        with pytest.raises(ValueError, match="no surface"):
            calibrate_prior_weight([(cands, np.full(len(cands), np.inf))], np.zeros((1, 2)))

    def test_calibrate_temperature(self):
        rng = np.random.default_rng(0)
        cov = np.tile(np.diag([0.04, 0.09]), (4000, 1, 1))
        err = rng.normal(size=(4000, 2)) * np.sqrt([0.04, 0.09]) * 3.0  # true spread 3x the claimed
        assert calibrate_temperature(err, cov) == pytest.approx(9.0, rel=0.1)
