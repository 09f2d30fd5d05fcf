"""The bidirectional, confusion-aware semantic reprojection loss L(t), twice: reference and fast.

For a candidate planar translation ``t = (t_x, t_y)`` (the camera's ENU x, y; height and attitude
fixed from onboard sensors) every map point ``(X_i, y_i)`` is projected to ``p_i(t)``; ``Pi(t)`` is
the set of points that land inside the image. With ``rho`` the Huber penalty (``huber_delta_px``)
applied to a distance clamped at ``clamp_px``:

    L_f(t) = 1/|Pi(t)| sum_i    sum_k Wf[y_i, k]   rho(d(p_i(t), E_k))
    L_r(t) = 1/|E|     sum_j    sum_y Wr[yhat_j, y] rho(d(e_j, P_y(t)))
    L(t)   = lambda_f L_f(t) + lambda_r L_r(t)

``Wf = C`` (``C[y, k] = P(pred k | true y)``, rows sum to 1) is the paper's forward marginalisation.
The paper weights the reverse term "analogously"; here an edge predicted as ``yhat`` is explained
by map class ``y`` with ``Wr[yhat, y] = C[y, yhat] / sum_y' C[y', yhat]`` (Bayes with a uniform class
prior), so that each edge's weights sum to 1 like each point's do. ``matching="hard"`` (or an
identity ``C``) gives ``Wf = Wr = I``: the paper's hard same-class matching. An empty set gives the
clamped distance (the largest penalty), so a class missing from one side costs the same as a miss.

``ReferenceLoss`` is the obviously-right version (``Camera.project`` and KD-trees, one candidate at
a time). ``FastLoss`` computes the same numbers for many candidates at once with torch: the forward
term gathers per-class cost images ``G_y = sum_k Wf[y, k] rho(DT_k)`` (one OpenCV distance transform
per class and frame) bilinearly at the projected points; the reverse term is exact: edge/point pairs
that can come within the clamp for any candidate of a small block are found once per block with a
KD-tree, and each candidate's nearest distances are a scatter-min over those pairs.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.fft
import torch
from scipy.spatial import cKDTree

from ..geometry.camera import Camera
from ..taxonomy import IGNORE, NUM_CLASSES

logger = logging.getLogger(__name__)

#: Loss defaults; the paper's ablation chose delta = 2 px with a 5 px clamp.
default_loss_conf: dict = {
    "lambda_f": 1.0,  # weight of the forward term (map -> edges); 0 = reverse-only ablation
    "lambda_r": 1.0,  # weight of the reverse term (edges -> map); 0 = forward-only ablation
    "huber_delta_px": 2.0,  # Huber threshold (px); 0 = plain L1
    "clamp_px": 5.0,  # distances are clamped here before the penalty (px)
    "matching": "confusion",  # "confusion" (marginalised over C) or "hard" (same class only)
    "min_weight": 0.0,  # class weights below this are dropped (rows renormalised); speeds up the search
}


def huber_clamped(d: np.ndarray | torch.Tensor, delta: float, clamp: float):
    """rho_delta(min(d, clamp)), elementwise; works on numpy arrays and torch tensors.

    Args:
        d: distances in pixels (>= 0, inf allowed).
        delta: Huber threshold; quadratic ``d^2 / 2`` below it, linear ``delta (d - delta/2)`` above;
            0 gives the plain L1 penalty ``d`` (the limit of the Huber penalty divided by delta).
        clamp: distances above this count as ``clamp``.

    Computed branch-free as ``m (m/2 - delta) + delta d`` with ``m = min(d, delta)``, which is
    ``d^2 / 2`` for ``d <= delta`` and ``delta d - delta^2 / 2`` above (a third of the time of a
    two-branch ``where`` on a 640x512 image).
    """
    if delta < 0:
        raise ValueError(f"huber_delta_px must be >= 0, got {delta}")
    if isinstance(d, torch.Tensor):
        d = torch.clamp(d, max=clamp)
        if delta == 0:
            return d
        m = torch.clamp(d, max=delta)
        return (m * (0.5 * m - delta)).add_(d, alpha=delta)
    d = np.minimum(d, clamp)
    if delta == 0:
        return d
    m = np.minimum(d, delta)
    out = m - 2.0 * delta
    out *= m
    out *= 0.5
    d *= delta  # in place: a temporary image here made glibc hand pages back and fault them in
    out += d  # again on every call (2.5 ms instead of 0.4 ms on a 660x530 float32 image)
    return out


@dataclass(frozen=True)
class MatchWeights:
    """Class weights: ``forward[y, k]`` for a map point of class y and edges of class k, and
    ``reverse[yhat, y]`` for an edge predicted as yhat and map points of class y. Both (K, K)."""

    forward: np.ndarray
    reverse: np.ndarray

    @classmethod
    def from_confusion(
        cls, C: np.ndarray | None, matching: str = "confusion", min_weight: float = 0.0
    ) -> MatchWeights:
        """Build the weights from a confusion matrix (rows = true class, rows sum to 1).

        Args:
            C: (K, K) confusion matrix or None (identity).
            matching: "confusion" or "hard" (ignores ``C``).
            min_weight: weights below this are set to zero and each row renormalised.
        """
        if matching not in ("confusion", "hard"):
            raise ValueError(f"matching must be 'confusion' or 'hard', got {matching!r}")
        K = NUM_CLASSES
        if C is None or matching == "hard":
            return cls(np.eye(K), np.eye(K))
        C = np.asarray(C, np.float64)
        if C.shape != (K, K):
            raise ValueError(f"confusion matrix must be ({K}, {K}), got {C.shape}")
        if not np.all(np.isfinite(C)) or np.any(C < 0):
            raise ValueError("confusion matrix entries must be finite and >= 0")
        rows = C.sum(1, keepdims=True)
        # a class never seen in the supervision set has an all-zero row: fall back to hard matching
        Wf = np.where(rows > 0, C / np.where(rows > 0, rows, 1), np.eye(K))
        cols = Wf.sum(0)
        Wr = np.where(cols[:, None] > 0, Wf.T / np.where(cols > 0, cols, 1)[:, None], np.eye(K))
        if min_weight > 0:
            Wf, Wr = (np.where(W >= min_weight, W, 0.0) for W in (Wf, Wr))
            Wf, Wr = (
                np.where(
                    W.sum(1, keepdims=True) > 0,
                    W / np.maximum(W.sum(1, keepdims=True), 1e-12),
                    np.eye(K),
                )
                for W in (Wf, Wr)
            )
        return cls(Wf, Wr)


@dataclass
class LevelProblem:
    """What one pyramid level of one frame needs to evaluate L(t).

    Attributes:
        camera: the camera at this level's resolution.
        R_cam_from_world: (3, 3) world (ENU) -> camera (cv axes) rotation.
        centre_offset: (3,) camera centre minus (t_x, t_y, 0): ``(dx, dy, height)`` in ENU metres.
        xyz: (N, 3) map points (ENU metres), cls: (N,) int64 class ids 0..K-1.
        edges_uv: (E, 2) edge pixel centres (u, v) at this resolution, edges_cls: (E,) int64.
        edge_image: (h, w) uint8 edge classes (IGNORE elsewhere), the source of ``edges_uv``.
    """

    camera: Camera
    R_cam_from_world: np.ndarray
    centre_offset: np.ndarray
    xyz: np.ndarray
    cls: np.ndarray
    edges_uv: np.ndarray
    edges_cls: np.ndarray
    edge_image: np.ndarray


class ReferenceLoss:
    """Straightforward L(t): project with ``Camera.project``, nearest neighbours with KD-trees."""

    def __init__(self, prob: LevelProblem, weights: MatchWeights, conf: dict):
        self.p, self.w, self.conf = prob, weights, conf
        self.edge_trees = {
            k: cKDTree(prob.edges_uv[prob.edges_cls == k])
            for k in range(NUM_CLASSES)
            if np.any(prob.edges_cls == k)
        }

    def _rho(self, d: np.ndarray) -> np.ndarray:
        return huber_clamped(d, self.conf["huber_delta_px"], self.conf["clamp_px"])

    def __call__(self, cands: np.ndarray) -> dict[str, np.ndarray]:
        """Args: cands (M, 2) ENU (t_x, t_y). Returns dict of (M,) arrays: loss, forward, reverse, n_visible."""
        p, K = self.p, NUM_CLASSES
        out = {k: np.zeros(len(cands)) for k in ("loss", "forward", "reverse", "n_visible")}
        rho_c = float(self._rho(np.array([np.inf]))[0])
        for m, t in enumerate(np.asarray(cands, np.float64)):
            C = np.array([t[0], t[1], 0.0]) + p.centre_offset
            uv, valid = p.camera.project((p.xyz - C) @ p.R_cam_from_world.T)
            P, y = uv[valid], p.cls[valid]
            n = len(P)
            if n == 0:
                lf = rho_c
            else:
                cost = np.zeros(n)
                for k in range(K):
                    d = (
                        self.edge_trees[k].query(P)[0]
                        if k in self.edge_trees
                        else np.full(n, np.inf)
                    )
                    cost += self.w.forward[y, k] * self._rho(d)
                lf = cost.mean()
            E = len(p.edges_uv)
            if E == 0:
                lr = rho_c
            else:
                cost = np.zeros(E)
                for c in range(K):
                    pts = P[y == c]
                    d = cKDTree(pts).query(p.edges_uv)[0] if len(pts) else np.full(E, np.inf)
                    cost += self.w.reverse[p.edges_cls, c] * self._rho(d)
                lr = cost.mean()
            out["forward"][m], out["reverse"][m], out["n_visible"][m] = lf, lr, n
            out["loss"][m] = self.conf["lambda_f"] * lf + self.conf["lambda_r"] * lr
        return out


def project_candidates(
    camera: Camera, X0: torch.Tensor, R_cam_from_world: torch.Tensor, dt: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project points for many planar camera translations at once.

    Args:
        camera: the camera (distortion applied as ``Camera.distort_normalized``).
        X0: (N, 3) points in the camera frame at the reference translation.
        R_cam_from_world: (3, 3).
        dt: (M, 2) camera translations (ENU metres) relative to the reference.

    Returns:
        uv (M, N, 2) pixels, valid (M, N) bool (in front and inside the image), front (M, N) bool.
    """
    # moving the camera by +dt moves every point by -R @ (dt, 0) in the camera frame
    shift = dt @ R_cam_from_world[:, :2].T  # (M, 3)
    X = X0[None] - shift[:, None]
    z = X[..., 2]
    front = z > 1e-6
    zs = torch.where(front, z, torch.ones_like(z))
    x, y = X[..., 0] / zs, X[..., 1] / zs
    if camera.has_distortion:
        k1, k2, p1, p2, k3 = camera.dist
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        x, y = (
            x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
        )
    u, v = camera.fx * x + camera.cx, camera.fy * y + camera.cy
    inside = (u >= -0.5) & (u < camera.width - 0.5) & (v >= -0.5) & (v < camera.height - 0.5)
    return torch.stack([u, v], -1), front & inside, front


class FastLoss:
    """Vectorised L(t) over many candidates (torch, CPU or CUDA); same contract as ``ReferenceLoss``.

    The forward term is always gathered from per-class cost images at the exactly projected points.
    The reverse term has two implementations:

    - ``reverse="splat"`` (the default, fast): candidates are grouped in blocks; per block the map
      points are projected at the block centre and splatted to pixels, one distance transform per
      map class turns them into distance images, and each candidate's edge distances are read from
      those images at the edge pixels moved by the candidate's image motion (the median motion of
      its points). Errors: splatting moves a point by at most 0.71 px, and points whose depth
      differs from the median move a little more or less than the block; the block size keeps that
      second error under ``splat_tol`` candidate spacings for 95% of the points. Blocks of many
      candidates (grid levels) evaluate both terms for all of them at once by FFT correlation.
    - ``reverse="exact"``: per block, the edge/point pairs that can come within the clamp for any
      candidate of the block are found once with a KD-tree, and each candidate's nearest distances
      are a scatter-min over them (equal to the reference up to float32 rounding; slower).

    Args:
        prob, weights, conf: as for ``ReferenceLoss``.
        device: torch device.
        reverse: "splat" or "exact".
        splat_tol: splat mode: largest uniform-motion error tolerated within a block, as a fraction
            of the candidate spacing (for 95% of the points).
        block_px: exact mode: candidates are processed in blocks whose projections move by about
            this many pixels, which bounds the edge/point pairs the reverse term looks at.
        corr_min_cands: blocks with at least this many candidates use the FFT correlation.
        threads: worker threads for the per-class distance transforms (OpenCV and NumPy release
            the GIL, so 2 uses both cores of a 2-core CPU).
        edge_costs: ``edge_cost_images(prob.edge_image, ...)`` computed beforehand, or a Future of
            it (``prefetch_edge_costs``: the search starts the full-resolution level's on another
            core while the coarse levels run); None computes them here.
    """

    def __init__(
        self,
        prob: LevelProblem,
        weights: MatchWeights,
        conf: dict,
        device: str = "cpu",
        reverse: str = "splat",
        splat_tol: float = 0.5,
        block_px: float = 4.0,
        corr_min_cands: int = 16,
        threads: int = 1,
        edge_costs: tuple[np.ndarray, np.ndarray] | Future | None = None,
    ):
        if reverse not in ("splat", "exact"):
            raise ValueError(f"reverse must be 'splat' or 'exact', got {reverse!r}")
        self.p, self.w, self.conf = prob, weights, conf
        self.reverse, self.splat_tol, self.block_px = reverse, splat_tol, block_px
        self.corr_min_cands = corr_min_cands
        self.threads = threads
        self.dev = torch.device(device)
        delta, clamp = conf["huber_delta_px"], conf["clamp_px"]
        self.rho_c = float(huber_clamped(np.array([np.inf]), delta, clamp)[0])
        # per predicted class k: rho(DT to E_k); a class without edges costs rho_c everywhere, so
        # G_y = sum_k Wf[y, k] rho_k = sum_{k with edges} Wf[y, k] rho_k + rho_c sum_{others} Wf[y, k]
        ek = _classes(prob.edges_cls)
        present = _classes(prob.cls)
        if edge_costs is None:
            edge_costs = edge_cost_images(prob.edge_image, delta, clamp, threads)
        elif isinstance(edge_costs, Future):
            edge_costs = edge_costs.result()
        ek_img, rho_k = edge_costs
        if not np.array_equal(ek_img, ek) or rho_k.shape != (len(ek), prob.edge_image.size):
            raise ValueError("edge_costs do not belong to this level's edge image")
        Wf = weights.forward.astype(np.float32)
        no_edges = np.setdiff1d(np.arange(NUM_CLASSES), ek)
        G = _matmul(np.ascontiguousarray(Wf[np.ix_(present, ek)]), rho_k)
        G += (self.rho_c * Wf[np.ix_(present, no_edges)].sum(1))[:, None]
        self.G = torch.from_numpy(np.ascontiguousarray(G, np.float32)).to(self.dev).reshape(-1)
        self.G_row = np.zeros(NUM_CLASSES, np.int64)  # map class -> row of G
        self.G_row[present] = np.arange(len(present))
        self.present = present
        R = prob.R_cam_from_world
        self.R = torch.from_numpy(R).to(self.dev, torch.float32)
        self.cls = torch.from_numpy(self.G_row[prob.cls.astype(np.int64)]).to(self.dev)  # G rows
        self.edges = torch.from_numpy(prob.edges_uv).to(self.dev, torch.float32)
        self.ecls = prob.edges_cls.astype(np.int64)
        self.edge_tree = None
        self.Wr_e = torch.from_numpy(weights.reverse[self.ecls].astype(np.float32)).to(
            self.dev
        )  # (E, K)
        self.Wr_pos = weights.reverse > 0
        # map classes that some edge can be explained by: only their distance images are needed
        used = self.Wr_pos[ek].any(0) if len(self.ecls) else np.zeros(NUM_CLASSES, bool)
        self.wanted = np.flatnonzero(used & np.isin(np.arange(NUM_CLASSES), present))
        self.ek = ek  # edge classes that occur; an edge's row in the reverse cost images:
        self.e_row = torch.from_numpy(np.searchsorted(ek, self.ecls)).to(self.dev)
        self._splats: list[dict] = []  # splat mode: distance images, reused across calls
        self._sel = None

    def _max_shift_px(self, dt: torch.Tensor, X0: torch.Tensor) -> float:
        """An upper bound on how far any in-front point moves in the image over the block's shifts."""
        z = X0[:, 2]
        z = z[z > 1e-6]
        if len(z) == 0 or len(dt) == 0:
            return 0.0
        cam = self.p.camera
        shift = (dt @ self.R[:, :2].T).abs().max(0).values  # largest camera-frame motion per axis
        zmin = float(z.min()) - float(shift[2])
        if zmin <= 1e-3:
            return float("inf")
        # |d(X/Z)| <= |dX|/Z + |X/Z| |dZ|/Z, bounded with the image half-diagonal (plus distortion slack)
        half = float(np.hypot(cam.width, cam.height)) / min(cam.fx, cam.fy)
        step = float(shift[:2].norm() + half * shift[2]) / zmin
        return 1.5 * max(cam.fx, cam.fy) * step

    def _camera_points(self, t_ref: np.ndarray) -> torch.Tensor:
        C = np.array([t_ref[0], t_ref[1], 0.0]) + self.p.centre_offset
        return torch.from_numpy(_matmul(self.p.xyz - C, self.p.R_cam_from_world.T)).to(
            self.dev, torch.float32
        )

    def _gather(self, uv: torch.Tensor, cls: torch.Tensor) -> torch.Tensor:
        """Bilinear lookup of G_cls at uv (M, N, 2) -> (M, N)."""
        h, w = self.p.camera.height, self.p.camera.width
        return _bilinear(self.G, h, w, uv, cls[None] * (h * w))

    def _reverse_exact(
        self, uv: torch.Tensor, valid: torch.Tensor, uv_c: torch.Tensor, cls: np.ndarray
    ) -> torch.Tensor:
        """Exact reverse term for one block. uv, valid: (Mb, N, ...); uv_c: (N, 2) at the block centre."""
        Mb = uv.shape[0]
        E, K = len(self.ecls), NUM_CLASSES
        clamp = float(self.conf["clamp_px"])
        if E == 0 or uv.shape[1] == 0:
            return torch.full((Mb,), self.rho_c, device=self.dev)
        if self.edge_tree is None:
            self.edge_tree = cKDTree(self.p.edges_uv)
        disp = torch.where(valid, (uv - uv_c[None]).norm(dim=-1), torch.zeros(1, device=self.dev))
        # any point that comes within the clamp of an edge for some candidate of the block is within
        # clamp + (its largest displacement from the block centre) of it at the centre
        radius = clamp + float(disp.max()) + 1e-3
        pairs = self.edge_tree.sparse_distance_matrix(
            cKDTree(uv_c.cpu().numpy().astype(np.float64)), radius, output_type="ndarray"
        )
        d2min = torch.full((Mb, E * K), clamp * clamp, device=self.dev)
        je, ip = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
        ycls = cls[ip]
        keep = self.Wr_pos[self.ecls[je], ycls]  # pairs whose class weight is zero never count
        if keep.any():
            je_t = torch.from_numpy(je[keep]).to(self.dev)
            ip_t = torch.from_numpy(ip[keep]).to(self.dev)
            key = je_t * K + torch.from_numpy(ycls[keep]).to(self.dev)
            diff = uv[:, ip_t] - self.edges[je_t][None]  # (Mb, P, 2)
            d2 = diff[..., 0] ** 2 + diff[..., 1] ** 2
            d2 = torch.where(valid[:, ip_t], d2, torch.full((1,), float("inf"), device=self.dev))
            d2min.scatter_reduce_(1, key[None].expand(Mb, -1), d2, reduce="amin", include_self=True)
        rho = huber_clamped(d2min.sqrt_(), self.conf["huber_delta_px"], clamp).view(Mb, E, K)
        return (rho * self.Wr_e[None]).sum(-1).mean(-1)

    def _splat(self, t_ref: np.ndarray, pad: int) -> dict:
        """Distance images of the map points projected at ``t_ref``, folded per edge class.

        Returns ``{"t": t_ref, "pad": pad, "H": tensor}``, ``H`` as ``_reverse_images`` on a canvas
        padded by ``pad`` px so points just outside the image count.
        """
        cam = self.p.camera
        hp, wp = cam.height + 2 * pad, cam.width + 2 * pad
        X0 = self._camera_points(t_ref)
        uv_c, _, front_c = project_candidates(cam, X0, self.R, torch.zeros(1, 2, device=self.dev))
        uc = uv_c[0].cpu().numpy()
        ui = np.rint(uc[:, 0]).astype(np.int64) + pad
        vi = np.rint(uc[:, 1]).astype(np.int64) + pad
        on = front_c[0].cpu().numpy() & (ui >= 0) & (ui < wp) & (vi >= 0) & (vi < hp)
        H = self._reverse_images(ui, vi, self.p.cls, on, hp, wp)
        return {"t": np.asarray(t_ref, np.float64), "pad": pad, "H": H.reshape(-1)}

    def _reverse_images(
        self, ui: np.ndarray, vi: np.ndarray, cls: np.ndarray, on: np.ndarray, hp: int, wp: int
    ) -> torch.Tensor:
        """Reverse cost images ``H[yhat] = sum_y Wr[yhat, y] rho(D_y)`` for each edge class in
        ``self.ek``, (len(ek) * hp * wp,): ``D_y`` is the distance to the points of class ``y``
        splatted at pixels (ui, vi) where ``on``; a class with no point costs ``rho_c``."""
        delta, clamp = self.conf["huber_delta_px"], float(self.conf["clamp_px"])
        ys = [y for y in self.wanted if np.any(on & (cls == y))]
        rows = np.empty((len(ys), hp * wp), np.float32)

        def point_cost(n: int) -> None:
            m = on & (cls == ys[n])
            mask = np.zeros((hp, wp), bool)
            mask[vi[m], ui[m]] = True
            _cost_image(mask, delta, clamp, rows[n].reshape(hp, wp))

        _map(point_cost, range(len(ys)), self.threads, hp * wp)
        W = self.w.reverse[self.ek].astype(np.float32)  # (len(ek), K)
        const = self.rho_c * (W.sum(1) - W[:, ys].sum(1))
        H = np.broadcast_to(const[:, None], (len(self.ek), hp * wp))
        if ys:
            H = _matmul(np.ascontiguousarray(W[:, ys]), rows) + H
        return torch.from_numpy(np.ascontiguousarray(H, np.float32)).to(self.dev).reshape(-1)

    def _reverse_splat(
        self,
        idx: np.ndarray,
        cands: np.ndarray,
        uv: torch.Tensor,
        valid: torch.Tensor,
        uv_c: torch.Tensor,
        size_m: float,
    ) -> torch.Tensor:
        """Splatted reverse term for the block ``cands[idx]`` (see the class docstring).

        uv, valid: (Mb, N, ...) at the block's candidates; uv_c (N, 2) at the block centre.
        """
        Mb, E = len(idx), len(self.ecls)
        cam = self.p.camera
        if E == 0 or uv.shape[1] == 0 or not valid.any():
            return torch.full((Mb,), self.rho_c, device=self.dev)
        # each candidate's image motion relative to a cached splat (or a new one centred here)
        sp, motion = self._anchor(cands[idx], size_m)
        pad = sp["pad"]
        hp, wp = cam.height + 2 * pad, cam.width + 2 * pad
        # edge e_j sees the points moved by `motion`: read the distance image at e_j - motion
        q = self.edges[None] - motion[:, None] + pad  # (Mb, E, 2)
        vals = _bilinear(sp["H"], hp, wp, q, self.e_row[None] * (hp * wp))  # (Mb, E)
        return vals.mean(-1)

    def _anchor(self, cands: np.ndarray, size_m: float) -> tuple[dict, torch.Tensor]:
        """A splat for ``cands`` and their image motions relative to it: the cached splat whose
        centre is within half a block of all of them and whose canvas covers their motion, or a
        new one centred on them (with 8 px of headroom for later calls)."""
        clamp = float(self.conf["clamp_px"])
        for sp in self._splats:
            if np.all(np.abs(cands - sp["t"]) <= 0.5 * size_m + 1e-9):
                motion = self._motion(sp["t"], cands)
                if float(motion.abs().max()) + clamp + 1 <= sp["pad"]:
                    return sp, motion
        t = cands.mean(0)
        motion = self._motion(t, cands)
        sp = self._splat(t, int(np.ceil(float(motion.abs().max()) + clamp + 9)))
        self._splats.append(sp)
        return sp, motion

    def _motion(self, t_from: np.ndarray, cands: np.ndarray) -> torch.Tensor:
        """Image motion (M, 2) of the map points from ``t_from`` to each candidate: the median
        motion of a fixed, deterministic subsample (>= 128) of the points visible at the candidate."""
        cam = self.p.camera
        X = self._camera_points(t_from)
        sub = X[:: max(1, len(X) // 128)]  # 128+ points give the median motion to ~0.01 px
        zero = torch.zeros(1, 2, device=self.dev)
        uv0, _, _ = project_candidates(cam, sub, self.R, zero)
        dt = torch.from_numpy(cands - t_from).to(self.dev, torch.float32)
        uv, valid, _ = project_candidates(cam, sub, self.R, dt)
        disp = torch.where(valid[..., None], uv - uv0, torch.full_like(uv, float("nan")))
        return torch.nan_to_num(disp.nanmedian(dim=1).values, 0.0)

    def _correlate(self, idx: np.ndarray, cands: np.ndarray) -> tuple[torch.Tensor, ...]:
        """Both terms for one block of many candidates at once, by FFT cross-correlation.

        Every point of the block is assumed to move with the block's median image motion (the
        block size bounds the error, see ``_block_size_m``); then the forward sum over points and
        the reverse sum over edges are correlations of splat images with cost images, evaluated
        for all integer motions at once and read bilinearly at each candidate's motion. Points are
        splatted bilinearly, so at integer motions the forward term equals the direct bilinear
        gather. Returns forward, reverse, n_visible, each (Mb,).
        """
        cam = self.p.camera
        h, w = cam.height, cam.width
        t_c = cands[idx].mean(0)
        motion = self._motion(t_c, cands[idx])  # (Mb, 2)
        clamp = float(self.conf["clamp_px"])
        pad = int(np.ceil(float(motion.abs().max()) + clamp + 2))
        hp, wp = (scipy.fft.next_fast_len(n + 2 * pad, real=True) for n in (h, w))
        X0 = self._camera_points(t_c)
        uv_c, _, front = project_candidates(cam, X0, self.R, torch.zeros(1, 2, device=self.dev))
        uc, front = uv_c[0].cpu().numpy() + pad, front[0].cpu().numpy()
        ok = front & (uc[:, 0] >= 0) & (uc[:, 0] < wp - 1) & (uc[:, 1] >= 0) & (uc[:, 1] < hp - 1)
        uc, cls = uc[ok], self.p.cls[ok]
        # forward: bilinear splat per map class, against G_y on the canvas (zero outside the image)
        present = _classes(cls)
        u0, v0 = np.floor(uc[:, 0]).astype(np.int64), np.floor(uc[:, 1]).astype(np.int64)
        fu, fv = uc[:, 0] - u0, uc[:, 1] - v0
        S = np.zeros((len(present) + 1, hp * wp), np.float32)  # last row: all classes (counts)
        row = np.searchsorted(present, cls)
        size = len(present) * hp * wp
        for du, dv, wt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)),
                           (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):  # fmt: skip
            flat = (v0 + dv) * wp + (u0 + du)
            S[:-1] += np.bincount(row * (hp * wp) + flat, wt, size).reshape(-1, hp * wp)
        S[-1] = S[:-1].sum(0)
        Gc = np.zeros((len(present) + 1, hp, wp), np.float32)
        Gc[:-1, pad : pad + h, pad : pad + w] = (
            self.G.view(-1, h, w)[self.G_row[present]].cpu().numpy()
        )
        Gc[-1, pad : pad + h, pad : pad + w] = 1.0  # the image: counts the visible points
        # reverse: H_yhat from the points splatted at the block centre, against the edge images
        ui, vi = np.rint(uc[:, 0]).astype(np.int64), np.rint(uc[:, 1]).astype(np.int64)
        ek = self.ek
        H = self._reverse_images(ui, vi, cls, np.ones(len(cls), bool), hp, wp).view(-1, hp, wp)
        eu, ev = self.p.edges_uv[:, 0].astype(np.int64), self.p.edges_uv[:, 1].astype(np.int64)
        e_flat = (self.e_row.cpu().numpy() * hp + ev + pad) * wp + eu + pad
        Ec = np.bincount(e_flat, minlength=len(ek) * hp * wp).astype(np.float32)
        Ec = Ec.reshape(len(ek), hp, wp)
        A = torch.from_numpy(np.concatenate([S.reshape(-1, hp, wp), Ec]))
        B = torch.cat([torch.from_numpy(Gc), H])
        FA, FB = torch.fft.rfft2(A), torch.fft.rfft2(B)
        prod = FA.conj() * FB  # corr(A, B)(s) = sum_q A(q) B(q + s)
        nf = len(present)
        corr = torch.fft.irfft2(
            torch.stack([prod[:nf].sum(0), prod[nf], prod[nf + 1 :].sum(0)]), s=(hp, wp)
        )
        corr = torch.roll(corr, (pad, pad), dims=(1, 2)).reshape(-1)  # index pad + s <-> motion s
        at = motion + pad
        fwd_sum = _bilinear(corr, hp, wp, at, 0)
        n = _bilinear(corr, hp, wp, at, hp * wp)
        # reverse: sum_j H(e_j - s) = corr(Ec, H)(-s)
        rev_sum = _bilinear(corr, hp, wp, pad - motion, 2 * hp * wp)
        E = len(self.ecls)
        lf = torch.where(n > 0.5, fwd_sum / n.clamp(min=1e-6), torch.full_like(n, self.rho_c))
        lr = rev_sum / E if E else torch.full_like(n, self.rho_c)
        return lf, lr, n.round()

    def _block_size_m(self, X0: torch.Tensor, cands: np.ndarray) -> float:
        """Side (metres) of a candidate block, from the mode and the depth spread of the points."""
        cam, h = self.p.camera, self.p.centre_offset[2]
        z_ground = float(np.median(self.p.xyz[:, 2])) if len(self.p.xyz) else 0.0
        px_per_m = cam.fx / max(h - z_ground, 1e-3)
        if self.reverse == "exact":
            return max(2 * self.block_px / px_per_m, 1e-6)
        z = X0[:, 2]
        z = z[z > 1e-6]
        if len(z) < 2:
            return 1e9
        # a point at depth z moves z_ref / z times the block's motion: its error is
        # |motion| |z_ref / z - 1|, kept under splat_tol candidate spacings for 95% of the points
        spread = float(torch.quantile((z.median() / z - 1).abs(), 0.95))
        steps = [np.diff(np.unique(np.round(cands[:, i], 6))) for i in (0, 1)]
        steps = [d[d > 1e-6].min() for d in steps if (d > 1e-6).any()]
        spacing_m = min(steps) if steps else 1e9
        half_m = self.splat_tol * spacing_m / max(spread, 1e-3)
        return 2 * half_m

    def _blocks(self, cands: np.ndarray, size_m: float) -> list[np.ndarray]:
        """Split candidates into square spatial blocks of side ``size_m``."""
        xs = np.unique(np.round(cands[:, 0], 9))
        if self.reverse == "exact" and len(xs) > 1:
            # at least 2 x 2 candidates per block: tiny blocks cost more in overhead
            size_m = max(size_m, 2 * float(np.diff(xs).min()))
        key = np.floor((cands - cands.min(0)) / max(size_m, 1e-9)).astype(np.int64)
        _, inv = np.unique(key, axis=0, return_inverse=True)
        return [np.nonzero(inv.ravel() == b)[0] for b in range(inv.max() + 1)]

    @torch.no_grad()
    def __call__(self, cands: np.ndarray) -> dict[str, np.ndarray]:
        """Args: cands (M, 2) ENU (t_x, t_y). Returns dict of (M,) arrays: loss, forward, reverse, n_visible."""
        cands = np.asarray(cands, np.float64).reshape(-1, 2)
        out = {k: np.zeros(len(cands)) for k in ("loss", "forward", "reverse", "n_visible")}
        if len(self.p.xyz) == 0 or len(cands) == 0:
            out["forward"][:] = self.rho_c
            out["reverse"][:] = self.rho_c
            out["loss"][:] = (self.conf["lambda_f"] + self.conf["lambda_r"]) * self.rho_c
            return out
        cam = self.p.camera
        size_m = self._block_size_m(self._camera_points(cands.mean(0)), cands)
        for idx in self._blocks(cands, size_m):
            if self.reverse == "splat" and len(idx) >= self.corr_min_cands and len(self.ecls):
                lf, lr, n = self._correlate(idx, cands)
                out["forward"][idx], out["reverse"][idx] = lf.cpu().numpy(), lr.cpu().numpy()
                out["n_visible"][idx] = n.cpu().numpy()
                continue
            t_ref = cands[idx].mean(0)
            X0 = self._camera_points(t_ref)
            dt = torch.from_numpy(cands[idx] - t_ref).to(self.dev, torch.float32)
            zero = torch.zeros(1, 2, device=self.dev)
            uv_c, _, front_c = project_candidates(cam, X0, self.R, zero)
            # points far outside the image at the block centre cannot enter it within the block
            margin = self._max_shift_px(dt, X0) + 1.0
            near = front_c[0] & (uv_c[0, :, 0] > -margin) & (uv_c[0, :, 0] < cam.width + margin)
            near &= (uv_c[0, :, 1] > -margin) & (uv_c[0, :, 1] < cam.height + margin)
            sel = torch.nonzero(near, as_tuple=True)[0]
            uv, valid, _ = project_candidates(cam, X0[sel], self.R, dt)
            n = valid.sum(-1)
            g = self._gather(uv, self.cls[sel])
            lf = torch.where(
                n > 0,
                (g * valid).sum(-1) / n.clamp(min=1),
                torch.full_like(n, self.rho_c, dtype=g.dtype),
            )
            if self.conf["lambda_r"] == 0:
                lr = torch.zeros_like(lf)
            elif self.reverse == "splat":
                self._sel = sel
                lr = self._reverse_splat(idx, cands, uv, valid, uv_c[0, sel], size_m)
            else:
                lr = self._reverse_exact(uv, valid, uv_c[0, sel], self.p.cls[sel.cpu().numpy()])
            out["forward"][idx] = lf.cpu().numpy()
            out["reverse"][idx] = lr.cpu().numpy()
            out["n_visible"][idx] = n.cpu().numpy()
        out["loss"] = (
            self.conf["lambda_f"] * out["forward"] + self.conf["lambda_r"] * out["reverse"]
        )
        return out


def edge_cost_images(
    edge_image: np.ndarray, delta: float, clamp: float, threads: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The forward term's per-class costs of one edge image (class ids, ``IGNORE`` = no edge):
    the edge classes present (E,) and ``rho(min(DT to E_k, clamp))`` for each, (E, h * w) float32."""
    h, w = edge_image.shape
    ek = _classes(edge_image)
    ek = ek[ek != IGNORE]
    rho_k = np.empty((len(ek), h * w), np.float32)

    def edge_cost(n: int) -> None:
        _cost_image(edge_image == ek[n], delta, clamp, rho_k[n].reshape(h, w))

    _map(edge_cost, range(len(ek)), threads, h * w)
    return ek, rho_k


_PREFETCH = ThreadPoolExecutor(1, thread_name_prefix="lightsout-prefetch")


def prefetch_edge_costs(edge_image: np.ndarray, delta: float, clamp: float) -> Future:
    """``edge_cost_images`` on a background thread: one core's worth of distance transforms that
    overlaps the coarse levels' work on the calling thread."""
    return _PREFETCH.submit(edge_cost_images, edge_image, delta, clamp, 1)


_POOLS: dict[int, ThreadPoolExecutor] = {}


#: images smaller than this (pixels) are transformed on the calling thread: handing them to the
#: pool costs more than it saves (the coarse levels' canvases are 10-30k pixels)
MIN_POOL_PIXELS = 100_000


def _map(fn, items, threads: int, pixels: int = MIN_POOL_PIXELS) -> None:
    """Run ``fn`` over ``items``, on a shared pool of ``threads`` workers when ``threads > 1``
    and each item's image has at least ``MIN_POOL_PIXELS`` pixels."""
    items = list(items)
    if threads <= 1 or len(items) <= 1 or pixels < MIN_POOL_PIXELS:
        for i in items:
            fn(i)
        return
    pool = _POOLS.get(threads)
    if pool is None:
        pool = _POOLS[threads] = ThreadPoolExecutor(threads, thread_name_prefix="lightsout-loss")
    for f in [pool.submit(fn, i) for i in items]:
        f.result()  # re-raises a worker's exception here


def _matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a @ b`` through torch, not NumPy's BLAS: OpenBLAS's worker threads spin on the other
    core after every call, which took the core that ``prefetch_edge_costs`` and the transform
    pool need (CPU/wall time 1.99 with one thread of useful work; the fast path runs torch with
    one intra-op thread)."""
    return (torch.from_numpy(a) @ torch.from_numpy(b)).numpy()


def _classes(cls: np.ndarray) -> np.ndarray:
    """The class ids that occur in ``cls``, ascending (``np.unique`` without its sort)."""
    return np.flatnonzero(np.bincount(np.asarray(cls, np.int64).ravel(), minlength=NUM_CLASSES))


def _distance_to(mask: np.ndarray) -> np.ndarray:
    """Distance (px) from every pixel centre to the nearest ``True`` pixel (inf if none).

    OpenCV's 5x5 chamfer approximation of the Euclidean distance: within the 5 px clamp it errs by
    at most 0.08 px (1.8%), and it is 6-9x cheaper here than the exact ``DIST_MASK_PRECISE``.
    """
    if not mask.any():
        return np.full(mask.shape, np.inf, np.float32)
    src = np.where(mask, np.uint8(0), np.uint8(255))
    return cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_5)


#: side (px) of the tiles ``_cost_image`` skips when no feature is near them
COST_TILE_PX = 128


def _cost_image(mask: np.ndarray, delta: float, clamp: float, out: np.ndarray) -> None:
    """``out[:] = rho(min(distance to the nearest True pixel, clamp))`` (Huber ``delta``), float32.

    Equal to ``huber_clamped(_distance_to(mask), delta, clamp)``, but the distance transform runs
    only near the features: the image is cut into ``COST_TILE_PX`` tiles, a tile with no feature
    within ``clamp + 2`` px is the clamped cost ``rho(clamp)`` throughout, and each run of the other
    tiles along a tile row is transformed with a margin of that width. Within the clamp a chamfer
    distance is the same in the cropped and the full image (an optimal 5x5 chamfer path stays in the
    bounding box of its two ends, and the nearest feature of a pixel closer than the clamp lies in
    the margin), so only values that the clamp cuts anyway can differ; tested against the full
    transform. Most classes touch a third of the tiles of a frame or fewer.
    """
    h, w = mask.shape
    rho_c = float(huber_clamped(np.array([np.inf]), delta, clamp)[0])
    out.fill(rho_c)
    if not mask.any():
        return
    halo, T = int(np.ceil(clamp)) + 2, COST_TILE_PX
    near = cv2.dilate(mask.view(np.uint8), np.ones((2 * halo + 1, 2 * halo + 1), np.uint8))
    th, tw = -(-h // T), -(-w // T)
    padded = np.zeros((th * T, tw * T), np.uint8)
    padded[:h, :w] = near
    need = padded.reshape(th, T, tw, T).any(axis=(1, 3))
    for r in range(th):
        cols = np.flatnonzero(need[r])
        if len(cols) == 0:
            continue
        # runs of consecutive needed tiles in this tile row
        breaks = np.flatnonzero(np.diff(cols) > 1)
        for c0, c1 in zip(
            cols[np.r_[0, breaks + 1]], cols[np.r_[breaks, len(cols) - 1]] + 1, strict=True
        ):
            y0, y1, x0, x1 = r * T, min((r + 1) * T, h), c0 * T, min(c1 * T, w)
            Y0, Y1, X0, X1 = (
                max(y0 - halo, 0),
                min(y1 + halo, h),
                max(x0 - halo, 0),
                min(x1 + halo, w),
            )
            # a needed tile has a feature within the margin, so the crop is never empty
            d = _distance_to(mask[Y0:Y1, X0:X1])[y0 - Y0 : y1 - Y0, x0 - X0 : x1 - X0]
            out[y0:y1, x0:x1] = huber_clamped(d, delta, clamp)


def _bilinear(
    flat: torch.Tensor, h: int, w: int, uv: torch.Tensor, offset: torch.Tensor
) -> torch.Tensor:
    """Bilinear lookup in images stored row-major in ``flat``; ``offset`` selects the image.

    Args:
        flat: (n_images * h * w,) values. uv: (..., 2) pixel coordinates (clamped to the image).
        offset: image start index per element, broadcastable to ``uv.shape[:-1]``.
    """
    u = uv[..., 0].clamp(0, w - 1)
    v = uv[..., 1].clamp(0, h - 1)
    u0 = u.floor().clamp_(max=max(w - 2, 0))
    v0 = v.floor().clamp_(max=max(h - 2, 0))
    fu, fv = (u - u0).clamp_(0, 1), (v - v0).clamp_(0, 1)
    du, dv = (1 if w > 1 else 0), (w if h > 1 else 0)
    idx = (v0.long() * w).add_(u0.long()).add_(offset)
    # in-place index arithmetic, take() and lerp: half the time of the four-term blend
    top = torch.lerp(torch.take(flat, idx), torch.take(flat, idx + du), fu)
    bottom = torch.lerp(torch.take(flat, idx + dv), torch.take(flat, idx + (dv + du)), fu)
    return torch.lerp(top, bottom, fv)
