import numpy as np
import pytest

from lightsout.localization.loss import (
    FastLoss,
    LevelProblem,
    MatchWeights,
    ReferenceLoss,
    default_loss_conf,
    huber_clamped,
)
from lightsout.localization.search import Localizer
from lightsout.taxonomy import NUM_CLASSES


def _problem(scene, frame, small_camera) -> LevelProblem:
    _, m = scene
    labels, R, C = frame
    loc = Localizer(m, None, {})
    from lightsout.localization.search import FrameInput

    fr = FrameInput("f", labels, small_camera, R, C[2], C[:2])
    return loc._level(fr, R.T, np.arange(len(loc.index)), 1, C[:2], 3.0, 100.0 / small_camera.fx)


def _conf(**kw):
    return {**default_loss_conf, **kw}


def _noisy_confusion(seed=0, eps=0.3):
    rng = np.random.default_rng(seed)
    C = (1 - eps) * np.eye(NUM_CLASSES) + eps * rng.dirichlet(
        np.full(NUM_CLASSES, 0.5), NUM_CLASSES
    )
    return C / C.sum(1, keepdims=True)


class TestHuber:
    def test_piecewise_values(self):
        d = np.array([0.0, 1.0, 2.0, 3.0, 5.0, 9.0, np.inf])
        expected = np.array([0.0, 0.5, 2.0, 2 * (3 - 1), 2 * (5 - 1), 2 * (5 - 1), 2 * (5 - 1)])
        np.testing.assert_allclose(huber_clamped(d, 2.0, 5.0), expected)

    def test_matches_two_branch_definition(self):
        # the branch-free form against the textbook piecewise Huber, float32 like the cost images
        d = np.random.default_rng(0).uniform(0, 7, 10_000).astype(np.float32)
        for delta, clamp in ((2.0, 5.0), (1.0, 3.0), (4.0, 10.0), (0.5, 0.25)):
            c = np.minimum(d.astype(np.float64), clamp)
            ref = np.where(c <= delta, 0.5 * c * c, delta * (c - 0.5 * delta))
            out = huber_clamped(d, delta, clamp)
            assert out.dtype == np.float32
            np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5)

    def test_zero_delta_is_plain_l1(self):
        d = np.array([0.0, 0.5, 3.0, 7.0, np.inf])
        np.testing.assert_allclose(huber_clamped(d, 0.0, 5.0), [0.0, 0.5, 3.0, 5.0, 5.0])
        with pytest.raises(ValueError, match="huber_delta_px"):
            huber_clamped(d, -1.0, 5.0)

    def test_torch_matches_numpy(self):
        import torch

        d = np.linspace(0, 8, 33)
        np.testing.assert_allclose(
            huber_clamped(torch.from_numpy(d), 2.0, 5.0).numpy(), huber_clamped(d, 2.0, 5.0)
        )


class TestMatchWeights:
    def test_identity_is_hard(self):
        w = MatchWeights.from_confusion(np.eye(NUM_CLASSES))
        np.testing.assert_array_equal(w.forward, np.eye(NUM_CLASSES))
        np.testing.assert_array_equal(w.reverse, np.eye(NUM_CLASSES))

    def test_rows_sum_to_one(self):
        w = MatchWeights.from_confusion(
            _noisy_confusion() * 3.0
        )  # unnormalised rows are normalised
        np.testing.assert_allclose(w.forward.sum(1), 1.0)
        np.testing.assert_allclose(w.reverse.sum(1), 1.0)

    def test_bad_shape(self):
        with pytest.raises(ValueError, match="confusion matrix must be"):
            MatchWeights.from_confusion(np.eye(3))
        with pytest.raises(ValueError, match="matching"):
            MatchWeights.from_confusion(None, "soft")


class TestLoss:
    def test_identity_confusion_equals_hard_matching(self, scene, frame, small_camera):
        prob = _problem(scene, frame, small_camera)
        cands = frame[2][:2] + np.random.default_rng(0).uniform(-2, 2, (5, 2))
        a = ReferenceLoss(prob, MatchWeights.from_confusion(np.eye(NUM_CLASSES)), _conf())(cands)
        b = ReferenceLoss(prob, MatchWeights.from_confusion(_noisy_confusion(), "hard"), _conf())(
            cands
        )
        np.testing.assert_allclose(a["loss"], b["loss"], rtol=1e-12)

    def test_marginalisation_is_linear_in_the_confusion(self, scene, frame, small_camera):
        # C(eps) = (1 - eps) I + eps U has columns summing to 1, so both terms are linear in eps
        prob = _problem(scene, frame, small_camera)
        cands = frame[2][:2] + np.array([[0.0, 0.0], [1.5, -0.5]])
        U = np.full((NUM_CLASSES, NUM_CLASSES), 1.0 / NUM_CLASSES)
        L = [
            ReferenceLoss(
                prob, MatchWeights.from_confusion((1 - e) * np.eye(NUM_CLASSES) + e * U), _conf()
            )(cands)["loss"]
            for e in (0.0, 0.5, 1.0)
        ]
        np.testing.assert_allclose(L[1], 0.5 * (L[0] + L[2]), rtol=1e-9)

    def test_confusion_forgives_a_systematic_confusion(self, scene, frame, small_camera):
        # the segmenter calls every pixel of class A "B": with that in C the loss at truth drops
        from lightsout.localization.edges import class_edges, edge_pixels

        prob = _problem(scene, frame, small_camera)
        counts = np.bincount(prob.cls, minlength=NUM_CLASSES)
        IMPERVIOUS, PERVIOUS = (int(c) for c in np.argsort(-counts)[:2])  # two classes in view
        lab = frame[0].copy()
        lab[lab == IMPERVIOUS] = PERVIOUS
        prob.edge_image = class_edges(lab)
        prob.edges_uv, prob.edges_cls = edge_pixels(prob.edge_image)
        C = np.eye(NUM_CLASSES)
        C[IMPERVIOUS] = 0.0
        C[IMPERVIOUS, PERVIOUS] = 1.0
        t = frame[2][None, :2]
        hard = ReferenceLoss(prob, MatchWeights.from_confusion(None), _conf())(t)
        conf = ReferenceLoss(prob, MatchWeights.from_confusion(C), _conf())(t)
        # forward: impervious map points find the (mislabelled) pervious edges instead of nothing
        assert conf["forward"][0] < hard["forward"][0]
        # and the truth stays the better candidate than one 2 m away
        away = ReferenceLoss(prob, MatchWeights.from_confusion(C), _conf())(t + [[2.0, 0.0]])
        assert conf["loss"][0] < away["loss"][0]

    def test_ablation_switches(self, scene, frame, small_camera):
        prob = _problem(scene, frame, small_camera)
        w = MatchWeights.from_confusion(_noisy_confusion())
        cands = frame[2][:2] + np.random.default_rng(1).uniform(-3, 3, (6, 2))
        both = ReferenceLoss(prob, w, _conf())(cands)
        fwd = ReferenceLoss(prob, w, _conf(lambda_r=0.0))(cands)
        rev = ReferenceLoss(prob, w, _conf(lambda_f=0.0))(cands)
        np.testing.assert_allclose(fwd["loss"], both["forward"])
        np.testing.assert_allclose(rev["loss"], both["reverse"])
        assert np.all(fwd["loss"] < both["loss"]) and np.all(rev["loss"] < both["loss"])
        # rho_delta(d) grows with delta (d/d delta = d - delta >= 0) and with the clamp
        by_delta = [
            ReferenceLoss(prob, w, _conf(huber_delta_px=dl))(cands)["loss"]
            for dl in (1.0, 2.0, 3.0)
        ]
        assert np.all(by_delta[0] < by_delta[1]) and np.all(by_delta[1] < by_delta[2])
        by_clamp = [
            ReferenceLoss(prob, w, _conf(clamp_px=cl))(cands)["loss"] for cl in (3.0, 5.0, 8.0)
        ]
        assert np.all(by_clamp[0] < by_clamp[1]) and np.all(by_clamp[1] < by_clamp[2])

    @pytest.mark.parametrize("matching", ["hard", "confusion"])
    def test_fast_matches_reference(self, scene, frame, small_camera, matching):
        prob = _problem(scene, frame, small_camera)
        w = MatchWeights.from_confusion(_noisy_confusion(), matching)
        cands = frame[2][:2] + np.random.default_rng(2).uniform(-3, 3, (24, 2))
        a = ReferenceLoss(prob, w, _conf())(cands)
        exact = FastLoss(prob, w, _conf(), reverse="exact")(cands)
        np.testing.assert_array_equal(a["n_visible"], exact["n_visible"])
        # the exact reverse term equals the reference's (float32 arithmetic)
        np.testing.assert_allclose(exact["reverse"], a["reverse"], rtol=1e-5, atol=1e-5)
        # the forward term interpolates rho(DT) bilinearly between pixel centres (and the chamfer
        # DT errs by <= 0.08 px within the clamp): a small, bounded bias
        assert np.max(np.abs(exact["forward"] - a["forward"])) < 0.03 * np.max(a["forward"])
        assert np.argmin(a["loss"]) == np.argmin(exact["loss"])

    def test_splat_reverse_is_bounded_and_keeps_the_optimum(self, scene, frame, small_camera):
        # splatting moves a point by <= 0.71 px, reading the distance image between pixel centres
        # errs by <= 0.71 px, the chamfer DT by <= 0.08 px; rho is delta-Lipschitz
        prob = _problem(scene, frame, small_camera)
        w = MatchWeights.from_confusion(_noisy_confusion())
        cands = frame[2][:2] + np.random.default_rng(3).uniform(-3, 3, (24, 2))
        ref = ReferenceLoss(prob, w, _conf())(cands)
        splat = FastLoss(prob, w, _conf())(cands)
        assert np.all(np.abs(splat["reverse"] - ref["reverse"]) <= 2.0 * (0.71 + 0.71 + 0.08))
        # in practice the error is a near-constant offset, far below the bound
        assert np.std(splat["reverse"] - ref["reverse"]) < 0.1 * np.std(ref["reverse"])
        assert np.argmin(splat["loss"]) == np.argmin(ref["loss"])

    def test_correlation_path_matches_direct_evaluation(self, scene, frame, small_camera):
        # a grid of candidates is evaluated by FFT correlation (uniform motion per block); the
        # same candidates one by one use exact projections: both estimate the same loss surface
        from lightsout.localization.search import grid_around

        prob = _problem(scene, frame, small_camera)
        w = MatchWeights.from_confusion(_noisy_confusion())
        cands, _ = grid_around(frame[2][:2] + [0.3, -0.2], 3.0, 0.5)
        corr = FastLoss(prob, w, _conf())(cands)
        direct = FastLoss(prob, w, _conf(), corr_min_cands=10**9)(cands)
        ref = ReferenceLoss(prob, w, _conf())(cands)
        for k in ("forward", "reverse"):
            assert np.max(np.abs(corr[k] - direct[k])) < 0.1 * np.ptp(ref[k]), k
        assert np.max(np.abs(corr["n_visible"] - ref["n_visible"])) <= 0.02 * ref["n_visible"].max()
        d = np.linalg.norm(cands[np.argmin(corr["loss"])] - cands[np.argmin(ref["loss"])])
        assert d <= 0.5 + 1e-9  # within one grid spacing of the reference's optimum

    def test_worker_threads_do_not_change_the_loss(self, scene, frame, small_camera, monkeypatch):
        from lightsout.localization import loss
        from lightsout.localization.search import grid_around

        monkeypatch.setattr(loss, "MIN_POOL_PIXELS", 0)  # the test images are small: use the pool
        prob = _problem(scene, frame, small_camera)
        w = MatchWeights.from_confusion(_noisy_confusion())
        cands, _ = grid_around(frame[2][:2], 2.0, 0.5)
        one = FastLoss(prob, w, _conf(), threads=1)(cands)
        two = FastLoss(prob, w, _conf(), threads=2)(cands)
        for k in ("forward", "reverse", "n_visible"):
            np.testing.assert_array_equal(one[k], two[k])

    def test_prefetched_edge_costs_give_the_same_loss(self, scene, frame, small_camera):
        from lightsout.localization.loss import edge_cost_images, prefetch_edge_costs
        from lightsout.localization.search import grid_around

        prob = _problem(scene, frame, small_camera)
        w = MatchWeights.from_confusion(_noisy_confusion())
        cands, _ = grid_around(frame[2][:2], 2.0, 0.5)
        plain = FastLoss(prob, w, _conf())(cands)
        future = prefetch_edge_costs(prob.edge_image, 2.0, 5.0)
        pre = FastLoss(prob, w, _conf(), edge_costs=future)(cands)
        for k in ("forward", "reverse", "n_visible"):
            np.testing.assert_array_equal(plain[k], pre[k])
        other = prob.edge_image.copy()
        other[other == prob.edges_cls[0]] = 255  # one edge class fewer
        with pytest.raises(ValueError, match="do not belong"):
            FastLoss(prob, w, _conf(), edge_costs=edge_cost_images(other, 2.0, 5.0))

    def test_empty_sets_cost_the_clamp(self, scene, frame, small_camera):
        prob = _problem(scene, frame, small_camera)
        prob.edges_uv, prob.edges_cls = np.zeros((0, 2)), np.zeros(0, np.int64)
        prob.edge_image = np.full_like(prob.edge_image, 255)
        w = MatchWeights.from_confusion(None)
        rho_c = huber_clamped(np.inf, 2.0, 5.0)
        for L in (ReferenceLoss(prob, w, _conf()), FastLoss(prob, w, _conf())):
            out = L(frame[2][None, :2])
            np.testing.assert_allclose(out["forward"], rho_c, rtol=1e-6)
            np.testing.assert_allclose(out["reverse"], rho_c, rtol=1e-6)


class TestCostImage:
    """The tiled, clamp-limited cost image against the plain full-image transform."""

    @staticmethod
    def _masks(rng, n):
        for _ in range(n):
            h, w = (int(v) for v in rng.integers(8, 400, 2))
            m = np.zeros((h, w), bool)
            for _ in range(int(rng.integers(1, 40))):  # short lines and dots
                y, x, length = (
                    int(rng.integers(0, h)),
                    int(rng.integers(0, w)),
                    int(rng.integers(1, 60)),
                )
                dy, dx = rng.integers(-1, 2, 2)
                m[
                    np.clip(y + dy * np.arange(length), 0, h - 1),
                    np.clip(x + dx * np.arange(length), 0, w - 1),
                ] = True
            yield m
        yield np.zeros((50, 70), bool)  # no feature: the clamp everywhere
        yield np.ones((50, 70), bool)
        edge = np.zeros((300, 300), bool)
        edge[0, 150] = edge[299, 0] = True  # features on the border only
        yield edge

    @pytest.mark.parametrize("tile", [8, 32, 128])
    def test_equals_the_full_transform(self, tile, monkeypatch):
        from lightsout.localization import loss

        monkeypatch.setattr(loss, "COST_TILE_PX", tile)
        rng = np.random.default_rng(tile)
        for m in self._masks(rng, 25):
            for delta, clamp in ((2.0, 5.0), (0.0, 3.0), (4.0, 10.0), (1.0, 2.5)):
                ref = huber_clamped(loss._distance_to(m), delta, clamp)
                out = np.full(m.shape, np.nan, np.float32)
                loss._cost_image(m, delta, clamp, out)
                np.testing.assert_array_equal(out, ref)
