"""Dense coloured cloud from a georeferenced nadir flight: a CPU multi-view 2.5D plane sweep.

COLMAP's PatchMatch stereo needs CUDA. Where pycolmap has no CUDA (the CPU wheels), the top
surface of a nadir survey is recovered as a height field instead: the site is cut into XY cells;
for each cell and each height hypothesis ``z`` (swept between the sparse SfM points' heights, plus
a margin) a small horizontal patch at ``z`` is projected into the views that see it; the height
whose patches agree best (normalised cross-correlation of every view against the most nadir
"reference" view, robust mean over the best half) wins, refined by a parabola through the scores.
Cells with too little texture, too few views or poor agreement are dropped (counted). Vertical
walls are not recovered (2.5D); for oblique flights import an external cloud instead.

Where pycolmap has CUDA, ``main`` runs COLMAP's PatchMatch stereo and fusion instead
(``lightsout.mapping.mvs``): a full 3D cloud, with no gap fill.

Configuration (``default_conf``):
    method: ``auto`` (PatchMatch if pycolmap has CUDA, else the plane sweep), ``plane_sweep``,
        or ``patch_match`` (refused without CUDA).
    mvs_max_image_size, patch_match, stereo_fusion, keep_workspace: PatchMatch only. The longest
        side of the undistorted images (-1 = as taken); overrides of ``pycolmap.PatchMatchOptions``
        and ``pycolmap.StereoFusionOptions`` (checked against their fields); keep the workspace
        (``REC/mvs``: undistorted images, depth and normal maps) after success.
    cell_m: XY cell size of the output height field (one point per cell).
    tile_cells: cells per tile side (memory and speed trade-off).
    dz_m: height step of the (fine) sweep.
    coarse_steps: heights of the first, coarse sweep over a tile's range; the fine sweep then
        covers +- one coarse step around each cell's coarse winner.
    height_margin_m: sweep range beyond the sparse points' height percentiles in a tile.
    max_views, min_views: views used per tile / needed per cell (reference included).
    patch_radius: the patch has (2r + 1)^2 samples, ``patch_step_px`` reference pixels apart.
    min_ncc: minimum robust mean NCC of the winning height.
    min_texture: minimum grey-level standard deviation (0..255) of the reference patch.
    min_support, support_m: a kept cell needs ``min_support`` of its 8 neighbours kept within
        ``support_m`` of its height (removes isolated mismatches).
    fill_m: fill the cells the checks dropped (mostly low texture: lawns, asphalt, water) with the
        height and colour of the nearest kept cell, up to this distance (metres) from one; 0 = off.
        A 2.5D gap fill for localisation maps, whose class transitions need the ground everywhere,
        not only where it is textured; filled points are counted (``filled``) and the cloud's
        accuracy is then that of the fill on flat ground.
    num_threads: torch CPU threads (0 = leave torch's setting, every core). The sweep's output is
        bit-identical with 1 and 2 threads (measured on the default twin's four sites: the same
        ``dense.ply``; pier 44 s with one thread, 22-25 s with two; and again on pier after
        session 25's affine patch sampling, ``_patch_grid``).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..config import ConfigError, merge_conf
from ..geometry.camera import Camera
from ..threads import torch_threads

logger = logging.getLogger(__name__)

default_conf = {
    "method": "auto",
    "cell_m": 0.5,
    "tile_cells": 48,
    "dz_m": 0.1,
    "coarse_steps": 40,
    "height_margin_m": 2.0,
    "max_views": 6,
    "min_views": 3,
    "patch_radius": 2,
    "patch_step_px": 1.0,
    "min_ncc": 0.7,
    "min_texture": 3.0,
    "min_support": 2,
    "support_m": 0.3,
    "fill_m": 0.0,
    "num_threads": 0,
    "mvs_max_image_size": -1,
    "patch_match": {},
    "stereo_fusion": {},
    "keep_workspace": False,
}


METHODS = ("auto", "plane_sweep", "patch_match")
# keys only PatchMatch reads; the plane sweep reads the others (PatchMatch ignores those, with a
# warning when set)
_MVS_KEYS = ("method", "mvs_max_image_size", "patch_match", "stereo_fusion", "keep_workspace")
_SWEEP_KEYS = tuple(k for k in default_conf if k not in _MVS_KEYS)


class DensifyError(ValueError):
    """Bad input to densification (no views, no sparse points, unsupported method)."""


@dataclass
class ImageView:
    """A posed image for densification.

    Attributes:
        name: identifier.
        camera: intrinsics at the image's resolution.
        R_world_from_cam: (3, 3).
        centre: (3,).
        image: (H, W, 3) uint8 RGB, or a path to it.
    """

    name: str
    camera: Camera
    R_world_from_cam: np.ndarray
    centre: np.ndarray
    image: np.ndarray | Path

    def load(self) -> np.ndarray:
        if isinstance(self.image, np.ndarray):
            return self.image
        import cv2

        im = cv2.imread(str(self.image), cv2.IMREAD_COLOR)
        if im is None:
            raise DensifyError(f"view {self.name}: cannot read image {self.image}")
        return cv2.cvtColor(im, cv2.COLOR_BGR2RGB)


def _checked_method(conf: dict) -> str:
    if conf["method"] not in METHODS:
        raise ConfigError(
            f"densify.method must be one of {', '.join(METHODS)}, got {conf['method']!r}"
        )
    return conf["method"]


def resolve_method(conf: dict | None) -> str:
    """``plane_sweep`` or ``patch_match``: what ``method`` (``auto`` included) means on this machine.

    Raises:
        ConfigError: an unknown method.
        DensifyError: ``patch_match`` asked for where pycolmap has no CUDA or no GPU is seen.
    """
    from .mvs import cuda_status

    method = _checked_method(merge_conf(default_conf, conf, "densify"))
    if method == "plane_sweep":
        return method
    cuda, why = cuda_status()
    if method == "patch_match" and not cuda:
        raise DensifyError(
            f"densify.method=patch_match needs COLMAP with CUDA and a GPU ({why}): install "
            "pycolmap-cuda12 at the locked pycolmap version on a GPU machine, use "
            "method=plane_sweep, or import a cloud from other photogrammetry software"
        )
    if method == "auto":
        logger.info(
            "densify: method auto -> %s (%s)", "patch_match" if cuda else "plane_sweep", why
        )
    return "patch_match" if cuda else "plane_sweep"


def densify(
    views: list[ImageView], sparse_xyz: np.ndarray, conf: dict | None = None
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Dense top-surface cloud of a nadir flight by the CPU plane sweep.

    PatchMatch works on a COLMAP model folder, not on views in memory: ``main`` runs it.

    Args:
        views: posed images (site frame).
        sparse_xyz: (P, 3) SfM points, to bound the height sweep per tile.
        conf: overrides of ``default_conf``.

    Returns:
        ``(xyz (N, 3) float64, rgb (N, 3) uint8, stats)``; stats count cells tried, kept and
        dropped per reason, and name the method used.

    Raises:
        DensifyError: no views, no sparse points, or ``method: patch_match`` (use ``main``).
    """
    conf = merge_conf(default_conf, conf, "densify")
    if _checked_method(conf) == "patch_match":
        raise DensifyError(
            "PatchMatch runs on a COLMAP model folder: call densify.main(conf, REC, IMAGE_DIR)"
        )
    logger.info("densify: CPU 2.5D plane sweep, conf %s", conf)
    if not views:
        raise DensifyError("no views to densify from")
    sparse = np.asarray(sparse_xyz, np.float64)
    if len(sparse) < 10 or not np.isfinite(sparse).all():
        raise DensifyError(
            f"{len(sparse)} sparse points: need >= 10 finite SfM points to bound heights"
        )
    with torch_threads(conf["num_threads"]):
        return _sweep(views, sparse, conf)


def _sweep(views: list[ImageView], sparse: np.ndarray, conf: dict):
    imgs = []
    for v in views:
        rgb = v.load()
        if rgb.shape[:2] != (v.camera.height, v.camera.width):
            raise DensifyError(f"view {v.name}: image {rgb.shape[:2]} does not match its camera")
        t = torch.from_numpy(rgb).permute(2, 0, 1).float()  # (3, H, W)
        grey = (0.299 * t[0] + 0.587 * t[1] + 0.114 * t[2])[None]
        imgs.append(torch.cat([grey, t], 0)[None])  # (1, 4, H, W): grey + RGB
    centres = np.array([v.centre for v in views])
    axes = np.array([np.asarray(v.R_world_from_cam)[:, 2] for v in views])
    # robust site bounds: the sparse cloud's 1-99 % range
    lo, hi = np.percentile(sparse[:, :2], 1, 0), np.percentile(sparse[:, :2], 99, 0)
    cell, T = float(conf["cell_m"]), int(conf["tile_cells"])
    nx, ny = int(np.ceil((hi[0] - lo[0]) / cell)), int(np.ceil((hi[1] - lo[1]) / cell))
    r = int(conf["patch_radius"])
    out_xyz, out_rgb = [], []
    stats = {
        "method": "plane_sweep",
        "cells": 0,
        "kept": 0,
        "few_views": 0,
        "low_texture": 0,
        "low_ncc": 0,
        "unsupported": 0,
        "tiles_without_sparse": 0,
    }
    ntiles = int(np.ceil(nx / T) * np.ceil(ny / T))
    done = 0
    for ty in range(0, ny, T):
        for tx in range(0, nx, T):
            done += 1
            if done % max(1, ntiles // 10) == 0:
                logger.info(
                    "densify: tile %d/%d, %d points so far", done, ntiles, sum(map(len, out_xyz))
                )
            gx = lo[0] + (np.arange(tx, min(tx + T, nx)) + 0.5) * cell
            gy = lo[1] + (np.arange(ty, min(ty + T, ny)) + 0.5) * cell
            X, Y = np.meshgrid(gx, gy, indexing="xy")
            stats["cells"] += X.size
            m = (
                (sparse[:, 0] >= gx[0] - cell * 4) & (sparse[:, 0] <= gx[-1] + cell * 4)
                & (sparse[:, 1] >= gy[0] - cell * 4) & (sparse[:, 1] <= gy[-1] + cell * 4)
            )  # fmt: skip
            if m.sum() < 3:
                stats["tiles_without_sparse"] += 1
                continue
            z0 = np.percentile(sparse[m, 2], 1) - conf["height_margin_m"]
            z1 = np.percentile(sparse[m, 2], 99) + conf["height_margin_m"]
            zs = np.arange(z0, z1 + 1e-9, conf["dz_m"])
            centre = np.array([gx.mean(), gy.mean(), np.median(sparse[m, 2])])
            sel = _select_views(views, centres, axes, centre, int(conf["max_views"]))
            if len(sel) < conf["min_views"]:
                stats["few_views"] += X.size
                continue
            vs, ims = [views[i] for i in sel], [imgs[i] for i in sel]
            # coarse to fine: a coarse sweep over the whole range, then a fine one around its best
            dz_c = max(float(conf["dz_m"]), (zs[-1] - zs[0]) / float(conf["coarse_steps"]))
            zc = np.arange(zs[0], zs[-1] + 1e-9, dz_c)
            coarse = _sweep_tile(X, Y, np.tile(zc, (X.size, 1)), dz_c, vs, ims, r, conf)
            fine = np.arange(-dz_c, dz_c + 1e-9, float(conf["dz_m"]))
            Z = coarse["z_all"][:, None] + fine[None, :]
            res = _sweep_tile(X, Y, Z, float(conf["dz_m"]), vs, ims, r, conf)
            for k in ("few_views", "low_texture", "low_ncc", "unsupported"):
                stats[k] += res[k]
            if len(res["xyz"]):
                out_xyz.append(res["xyz"])
                out_rgb.append(res["rgb"])
    xyz = np.concatenate(out_xyz) if out_xyz else np.zeros((0, 3))
    rgb = np.concatenate(out_rgb) if out_rgb else np.zeros((0, 3), np.uint8)
    stats["kept"] = int(len(xyz))
    stats["filled"] = 0
    if conf["fill_m"] > 0 and len(xyz):
        fx, fr = _fill_gaps(xyz, rgb, lo, cell, nx, ny, float(conf["fill_m"]))
        stats["filled"] = int(len(fx))
        xyz, rgb = np.concatenate([xyz, fx]), np.concatenate([rgb, fr])
    logger.info(
        "densify: %d of %d cells kept (%d too few views, %d low texture, %d low NCC, "
        "%d without neighbour support), %d filled",
        stats["kept"], stats["cells"], stats["few_views"], stats["low_texture"], stats["low_ncc"],
        stats["unsupported"], stats["filled"],
    )  # fmt: skip
    return xyz, rgb, stats


def _fill_gaps(xyz, rgb, lo, cell, nx, ny, fill_m):
    """Points for the empty cells of the (ny, nx) grid within ``fill_m`` of a kept cell, each with
    the height and colour of its nearest kept cell (Euclidean on the grid, ties by scan order)."""
    from scipy.ndimage import distance_transform_edt

    ix = np.clip(np.floor((xyz[:, 0] - lo[0]) / cell).astype(np.int64), 0, nx - 1)
    iy = np.clip(np.floor((xyz[:, 1] - lo[1]) / cell).astype(np.int64), 0, ny - 1)
    owner = np.full((ny, nx), -1, np.int64)
    owner[iy, ix] = np.arange(len(xyz))
    dist, (ny_idx, nx_idx) = distance_transform_edt(owner < 0, return_indices=True)
    fill = (owner < 0) & (dist * cell <= fill_m)
    src = owner[ny_idx[fill], nx_idx[fill]]
    gy, gx = np.nonzero(fill)
    pts = np.stack([lo[0] + (gx + 0.5) * cell, lo[1] + (gy + 0.5) * cell, xyz[src, 2]], 1)
    return pts, rgb[src]


def _select_views(views, centres, axes, p, k):
    """The views whose image holds ``p``, most nadir-over-``p`` first (the first is the reference)."""
    d = p - centres
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    cosang = (dn * axes).sum(1)  # 1 = p on the optical axis
    ok = []
    for i, v in enumerate(views):
        Xc = (p - v.centre) @ np.asarray(v.R_world_from_cam)
        uv, valid = v.camera.project(Xc[None])
        if valid[0]:
            ok.append(i)
    ok.sort(key=lambda i: -cosang[i])
    return ok[:k]


def _project(view: ImageView, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 3) world points -> normalised grid coords (..., 2) for grid_sample, and validity."""
    R = torch.from_numpy(np.asarray(view.R_world_from_cam, np.float64)).float()
    C = torch.from_numpy(np.asarray(view.centre, np.float64)).float()
    Xc = (P - C) @ R
    z = Xc[..., 2]
    x, y = Xc[..., 0] / z, Xc[..., 1] / z
    cam = view.camera
    k1, k2, p1, p2, k3 = cam.dist
    if cam.has_distortion:
        r2 = x * x + y * y
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x, y = (
            x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y,
        )
    u, v = cam.fx * x + cam.cx, cam.fy * y + cam.cy
    valid = (z > 0) & (u >= 0) & (u <= cam.width - 1) & (v >= 0) & (v <= cam.height - 1)
    g = torch.stack([2 * u / (cam.width - 1) - 1, 2 * v / (cam.height - 1) - 1], -1)
    return g, valid


def _patch_grid(view: ImageView, base: torch.Tensor, r: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Grid coordinates of horizontal patches' samples in ``view``, and whether all lie inside.

    ``base`` (n, D, 3, 3) holds each patch's centre and the points one step along x and along y.
    The patch is sampled as an affine image patch: those three points are projected exactly and
    the (2r + 1)^2 samples are spread along the two image steps. For a horizontal patch the
    pinhole projection is affine but for the change of depth across the patch and the
    distortion's curvature over it, both far below a hundredth of a pixel for near-nadir views
    (tests/mapping: under 0.005 px for a 5 deg tilt and the H20T's distortion). Three projections
    per cell and height instead of one per sample make the sweep about twice as fast (session 25).

    Returns:
        ``(grid (S, n * D, 2), valid (n, D))``, sample-major: sample ``s = j * (2r + 1) + i`` is
        ``i`` steps along x and ``j`` along y from the centre, ``i, j`` in ``-r..r``.
    """
    n, D = base.shape[:2]
    o = torch.arange(-r, r + 1, dtype=torch.float32)
    S = (2 * r + 1) ** 2
    basis = torch.stack([torch.ones(S), o.repeat(2 * r + 1), o.repeat_interleave(2 * r + 1)], 1)
    g3, ok3 = _project(view, base)  # (n, D, 3, 2)
    coef = torch.stack([g3[:, :, 0], g3[:, :, 1] - g3[:, :, 0], g3[:, :, 2] - g3[:, :, 0]])
    coef = coef.view(3, -1)  # (3, n * D * 2): centre, x step, y step
    grid = (basis @ coef).view(S, n * D, 2)
    # every sample lies inside the image when the parallelogram's corners do
    corners = torch.tensor([[1.0, r, r], [1.0, r, -r], [1.0, -r, r], [1.0, -r, -r]])
    inside = ((corners @ coef).view(4, n, D, 2).abs() <= 1).all(-1).all(0)
    return grid, ok3[..., 0] & inside


def _sweep_tile(X, Y, Z, dz, views, imgs, r, conf):
    """Sweep per-cell heights ``Z`` (n, D) spaced ``dz``; returns kept points and counts."""
    n, D = Z.shape
    ref = views[0]
    # patch offsets: horizontal, ``patch_step_px`` reference pixels apart at the tile's depth
    depth = float(ref.centre[2] - np.median(Z))
    step = conf["patch_step_px"] * depth / ref.camera.fx
    base = np.empty((n, D, 3, 3), np.float32)  # each patch's centre, one step along x, along y
    base[..., 0] = X.reshape(-1, 1, 1) + np.array([0.0, step, 0.0])
    base[..., 1] = Y.reshape(-1, 1, 1) + np.array([0.0, 0.0, step])
    base[..., 2] = Z[:, :, None]
    Pt = torch.from_numpy(base)
    S = (2 * r + 1) ** 2
    samples, valids = [], []
    for v, im in zip(views, imgs, strict=True):
        g, valid = _patch_grid(v, Pt, r)
        s = torch.nn.functional.grid_sample(im[:, :1], g[None], align_corners=True)
        samples.append(s.view(S, n, D))
        valids.append(valid)
    A = torch.stack(samples)  # (V, S, n, D)
    Vd = torch.stack(valids)  # (V, n, D)
    Am = A - A.mean(1, keepdim=True)
    nrm = Am.square().sum(1).sqrt()  # (V, n, D)
    # the reference patch's standard deviation (unbiased), for the texture check
    tex_all = nrm[0] / math.sqrt(S - 1)
    nrm = nrm.clamp_min(1e-6)
    ncc = (Am[1:] * Am[:1]).sum(1) / (nrm[1:] * nrm[:1])  # (V-1, n, D): each view vs the reference
    ok = Vd[1:] & Vd[:1]
    ncc = torch.where(ok, ncc, torch.full_like(ncc, -2.0))
    nvalid = ok.sum(0)  # (n, D)
    # robust mean over the best half of the other views (occlusions, specularities)
    srt, _ = ncc.sort(0, descending=True)
    keep = torch.clamp((nvalid + 1) // 2, min=1)
    rank = torch.arange(srt.shape[0]).view(-1, 1, 1)
    use = rank < keep[None]
    score = torch.where(use, srt, torch.zeros_like(srt)).sum(0) / keep
    score = torch.where(nvalid + 1 >= conf["min_views"], score, torch.full_like(score, -2.0))
    best = score.argmax(1)  # (n,)
    bs = score.gather(1, best[:, None])[:, 0]
    # parabola through the best score and its neighbours refines the height
    b0 = (best - 1).clamp(0, D - 1)
    b2 = (best + 1).clamp(0, D - 1)
    s0, s2 = score.gather(1, b0[:, None])[:, 0], score.gather(1, b2[:, None])[:, 0]
    den = s0 - 2 * bs + s2
    off = torch.where(
        (den < -1e-6) & (best > 0) & (best < D - 1), 0.5 * (s0 - s2) / den, torch.zeros_like(den)
    )
    Zt = torch.from_numpy(Z.astype(np.float32))
    z = Zt.gather(1, best[:, None])[:, 0] + off.clamp(-0.5, 0.5) * dz
    tex = tex_all.gather(1, best[:, None])[:, 0]
    few = (nvalid + 1).gather(1, best[:, None])[:, 0] < conf["min_views"]
    low_tex = ~few & (tex < conf["min_texture"])
    low_ncc = ~few & ~low_tex & (bs < conf["min_ncc"])
    good = ~(few | low_tex | low_ncc)
    # neighbour support: a height that no neighbouring cell shares is an outlier (walls and
    # roof edges keep support along the edge; isolated mismatches have none)
    zg = z.view(X.shape)
    gg = good.view(X.shape)
    support = torch.zeros_like(zg, dtype=torch.int32)
    pad_z = torch.nn.functional.pad(zg[None, None], (1, 1, 1, 1), value=float("nan"))[0, 0]
    pad_g = torch.nn.functional.pad(gg[None, None].float(), (1, 1, 1, 1))[0, 0] > 0
    h, w = X.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dx == 0 and dy == 0:
                continue
            nz = pad_z[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            ng = pad_g[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
            support += (ng & ((nz - zg).abs() <= conf["support_m"])).to(torch.int32)
    isolated = good & (support.view(-1) < conf["min_support"])
    good = good & ~isolated
    xyz = np.stack([X.reshape(-1), Y.reshape(-1), z.numpy().astype(np.float64)], 1)[good.numpy()]
    # colour from the reference view at the winning height
    g, _ = _project(ref, torch.from_numpy(xyz.astype(np.float32)))
    col = torch.nn.functional.grid_sample(imgs[0][:, 1:], g.view(1, -1, 1, 2), align_corners=True)
    rgb = col.view(3, -1).T.round().clamp(0, 255).to(torch.uint8).numpy()
    return {
        "xyz": xyz, "rgb": rgb, "z_all": z.numpy().astype(np.float64), "few_views": int(few.sum()),
        "low_texture": int(low_tex.sum()), "low_ncc": int(low_ncc.sum()),
        "unsupported": int(isolated.sum()),
    }  # fmt: skip


def image_views_from_model(model_dir: str | Path, image_dir: str | Path) -> list[ImageView]:
    """``ImageView`` list of a georeferenced COLMAP model, images under ``image_dir``."""
    from .colmap_io import read_views

    return [
        ImageView(v.name, v.camera, v.R_world_from_cam, v.centre, Path(image_dir) / v.name)
        for v in read_views(model_dir)
    ]


def write_ply(path: str | Path, xyz: np.ndarray, rgb: np.ndarray) -> Path:
    """Binary little-endian PLY (double x, y, z; uchar red, green, blue), via a temporary name."""
    path = Path(path)
    rec = np.empty(
        len(xyz), [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
    )
    rec["x"], rec["y"], rec["z"] = np.asarray(xyz, np.float64).T
    rec["r"], rec["g"], rec["b"] = np.asarray(rgb, np.uint8).T
    header = (
        f"ply\nformat binary_little_endian 1.0\nelement vertex {len(xyz)}\n"
        "property double x\nproperty double y\nproperty double z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n"
    )
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    tmp.replace(path)
    return path


def main(
    conf: dict | None,
    reconstruction_dir: str | Path,
    image_dir: str | Path,
    overwrite: bool = False,
) -> Path:
    """Densify a georeferenced reconstruction; writes ``REC/dense.ply`` and ``REC/dense.yaml``.

    ``dense.yaml`` holds the densifier's ``stats`` (cells kept and dropped by each check, filled
    cells; ``seconds``: this call's wall time, writing the PLY included) and the resolved ``conf``.

    Args:
        conf: overrides of ``default_conf``.
        reconstruction_dir: output of ``reconstruction.main`` (``sparse/`` in the site frame).
        image_dir: the folder the model's image names are relative to.
        overwrite: replace an existing dense cloud.

    Returns:
        The path of ``dense.ply``.
    """
    import yaml

    from .colmap_io import model_points

    rec = Path(reconstruction_dir)
    out = rec / "dense.ply"
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True to replace it")
    t0 = time.perf_counter()
    if resolve_method(conf) == "patch_match":
        from .mvs import patch_match_cloud

        full = merge_conf(default_conf, conf, "densify")
        sweep_only = sorted(
            k for k in _SWEEP_KEYS if k in (conf or {}) and conf[k] != default_conf[k]
        )
        if sweep_only:
            logger.warning(
                "densify: PatchMatch ignores the plane sweep's %s", ", ".join(sweep_only)
            )
        xyz, rgb, stats = patch_match_cloud(rec / "sparse", image_dir, rec / "mvs", full)
    else:
        views = image_views_from_model(rec / "sparse", image_dir)
        sparse, _ = model_points(rec / "sparse")
        xyz, rgb, stats = densify(views, sparse, {**(conf or {}), "method": "plane_sweep"})
    if len(xyz) == 0:
        raise DensifyError(
            f"{rec}: no cell passed the checks; lower min_ncc/min_texture or check the poses"
        )
    write_ply(out, xyz, rgb)
    stats = {**stats, "seconds": round(time.perf_counter() - t0, 2)}  # wall time, with the PLY
    tmp = rec / "dense.yaml.tmp"
    tmp.write_text(
        yaml.safe_dump(
            {"stats": stats, "conf": merge_conf(default_conf, conf, "densify")}, sort_keys=False
        )
    )
    tmp.replace(rec / "dense.yaml")
    return out
