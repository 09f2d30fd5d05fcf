"""The twin's 3D world: a ``Site`` meshed into triangles and wrapped in an open3d ray-casting scene.

One triangle mesh holds everything. Per triangle we keep its material (or ``TERRAIN``, meaning "look
up the ground material raster at the hit point", which gives sharp class boundaries at the raster's
resolution on a coarser terrain mesh) and the object it belongs to (or -1 for terrain, meaning "look
up the patch raster"). The night world differs from the day world the way the paper's flights do:
some vehicles have left and others arrived, a few shrubs and trees are gone, crowns have grown or
been trimmed a little.
"""

from __future__ import annotations

import logging
from functools import lru_cache

import numpy as np
import open3d as o3d

from ..taxonomy import IGNORE
from .materials import MATERIAL_ID as M
from .materials import MATERIALS
from .noise import _hash, fbm
from .site import Site

logger = logging.getLogger(__name__)

TERRAIN = 255
MATERIAL_CLASS = np.array([m.cls for m in MATERIALS] + [IGNORE] * (256 - len(MATERIALS)), np.uint8)


@lru_cache(maxsize=4)
def _icosphere(subdiv: int) -> tuple[np.ndarray, np.ndarray]:
    mesh = o3d.geometry.TriangleMesh.create_icosahedron(1.0)
    mesh = mesh.subdivide_loop(subdiv) if subdiv else mesh
    v = np.asarray(mesh.vertices)
    return v / np.linalg.norm(v, axis=1, keepdims=True), np.asarray(mesh.triangles, np.int64)


def _box(cx, cy, z0, length, width, height, yaw) -> tuple[np.ndarray, np.ndarray]:
    """8 vertices and 12 triangles of an oriented box (length along the yaw direction)."""
    c, s = np.cos(yaw), np.sin(yaw)
    lx = np.array([-length / 2, length / 2, length / 2, -length / 2])
    ly = np.array([-width / 2, -width / 2, width / 2, width / 2])
    x, y = cx + c * lx - s * ly, cy + s * lx + c * ly
    v = np.concatenate(
        [np.stack([x, y, np.full(4, z0)], -1), np.stack([x, y, np.full(4, z0 + height)], -1)]
    )
    f = np.array(
        [
            [4, 5, 6],
            [4, 6, 7],
            [0, 1, 5],
            [0, 5, 4],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 0, 4],
            [3, 4, 7],
            [0, 2, 1],
            [0, 3, 2],
        ]
    )
    return v, f


class _MeshBuilder:
    def __init__(self):
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.mat: list[np.ndarray] = []
        self.obj: list[np.ndarray] = []
        self.nv = 0

    def add(self, v: np.ndarray, f: np.ndarray, material: int | np.ndarray, obj: int) -> None:
        self.v.append(np.asarray(v, np.float64))
        self.f.append(np.asarray(f, np.int64) + self.nv)
        self.mat.append(np.broadcast_to(np.asarray(material, np.uint8), (len(f),)).copy())
        self.obj.append(np.full(len(f), obj, np.int32))
        self.nv += len(v)

    def arrays(self):
        return (
            np.concatenate(self.v),
            np.concatenate(self.f),
            np.concatenate(self.mat),
            np.concatenate(self.obj),
        )


def _building(b: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Walls, roof (flat, gabled, hipped) and rooftop plant of one building, in world coordinates."""
    w, l, H = b["width"], b["length"], b["height"]
    z0 = b["z0"] - 1.0  # sink the base so sloped terrain never shows a gap
    roof = b["roof"]
    ridge = b["ridge_m"] if roof != "flat" else 0.0
    he = b["z0"] + max(H - ridge, 2.5)
    top = b["z0"] + H
    # local frame: x' across (width), y' along (length); ridge along the longer side
    swap = w > l
    a, bb = (l, w) if swap else (w, l)  # a = across-ridge span, bb = along-ridge span
    verts, faces, mats = [], [], []

    def quad(p, mat):
        base = len(verts)
        verts.extend(p)
        faces.extend([[base, base + 1, base + 2], [base, base + 2, base + 3]])
        mats.extend([mat, mat])

    def tri(p, mat):
        base = len(verts)
        verts.extend(p)
        faces.append([base, base + 1, base + 2])
        mats.append(mat)

    corners = [(-a / 2, -bb / 2), (a / 2, -bb / 2), (a / 2, bb / 2), (-a / 2, bb / 2)]
    for (x0, y0), (x1, y1) in zip(corners, corners[1:] + corners[:1], strict=True):
        quad([(x0, y0, z0), (x1, y1, z0), (x1, y1, he), (x0, y0, he)], M["wall"])
    rm = M[b["roof_material"]]
    if roof == "flat":
        quad(
            [
                (-a / 2, -bb / 2, he),
                (a / 2, -bb / 2, he),
                (a / 2, bb / 2, he),
                (-a / 2, bb / 2, he),
            ],
            rm,
        )
    elif roof == "gabled":
        quad([(-a / 2, -bb / 2, he), (0, -bb / 2, top), (0, bb / 2, top), (-a / 2, bb / 2, he)], rm)
        quad([(a / 2, -bb / 2, he), (a / 2, bb / 2, he), (0, bb / 2, top), (0, -bb / 2, top)], rm)
        tri([(-a / 2, -bb / 2, he), (a / 2, -bb / 2, he), (0, -bb / 2, top)], M["wall"])
        tri([(-a / 2, bb / 2, he), (0, bb / 2, top), (a / 2, bb / 2, he)], M["wall"])
    else:  # hipped: the ridge is shortened by the across span
        r = max(bb / 2 - a / 2, 0.0)
        quad([(-a / 2, -bb / 2, he), (0, -r, top), (0, r, top), (-a / 2, bb / 2, he)], rm)
        quad([(a / 2, -bb / 2, he), (a / 2, bb / 2, he), (0, r, top), (0, -r, top)], rm)
        tri([(-a / 2, -bb / 2, he), (a / 2, -bb / 2, he), (0, -r, top)], rm)
        tri([(-a / 2, bb / 2, he), (0, r, top), (a / 2, bb / 2, he)], rm)
    v = np.array(verts, float)
    f = np.array(faces, np.int64)
    m = np.array(mats, np.uint8)
    if roof == "flat":
        for hx, hy, hw, hl, hh in b["hvac"]:
            bv, bf = _box(hx, hy, he, hw, hl, hh, 0.0)
            f = np.concatenate([f, bf + len(v)])
            v = np.concatenate([v, bv])
            m = np.concatenate([m, np.full(len(bf), M["hvac"], np.uint8)])
    if swap:  # rotate local (x', y') by 90 degrees so the ridge follows the longer side
        v = v[:, [1, 0, 2]] * [1, -1, 1]
    c, s = np.cos(b["yaw"]), np.sin(b["yaw"])
    x, y = v[:, 0], v[:, 1]
    v = np.stack([b["x"] + c * x - s * y, b["y"] + s * x + c * y, v[:, 2]], -1)
    return v, f, m


def build_mesh(site: Site, night: bool) -> dict[str, np.ndarray]:
    """Mesh the site for the day or the night world.

    Returns:
        dict with ``vertices`` (V, 3) float64, ``triangles`` (T, 3) int64, ``material`` (T,) uint8
        (``TERRAIN`` = raster lookup), ``object`` (T,) int32 (-1 = terrain).
    """
    mb = _MeshBuilder()
    m = site.height.shape[0]
    half = site.extent_m / 2
    g = np.linspace(-half, half, m)
    X, Y = np.meshgrid(g, g[::-1])
    verts = np.stack([X.ravel(), Y.ravel(), site.height.ravel().astype(np.float64)], -1)
    r, c = np.mgrid[0 : m - 1, 0 : m - 1]
    v00 = (r * m + c).ravel()
    v01, v10, v11 = v00 + 1, v00 + m, v00 + m + 1
    faces = np.concatenate([np.stack([v00, v10, v01], -1), np.stack([v01, v10, v11], -1)])
    mb.add(verts, faces, TERRAIN, -1)

    key = "present_night" if night else "present_day"
    for oid, o in enumerate(site.objects):
        if not o[key]:
            continue
        t = o["type"]
        if t == "building":
            v, f, mat = _building(o)
            mb.add(v, f, mat, oid)
        elif t in ("tree", "shrub", "animal"):
            sub = 2 if t == "tree" else 1
            u, f = _icosphere(sub)
            scale = o.get("night_scale", 1.0) if night else 1.0
            if t == "tree":
                crown_h = o["height"] * o["crown_ratio"]
                semi = np.array([o["radius"] * scale, o["radius"] * scale, crown_h / 2 * scale])
                centre = np.array([o["x"], o["y"], o["z0"] + o["height"] - crown_h / 2])
            elif t == "shrub":
                semi = np.array([o["radius"], o["radius"], o["height"] / 2])
                centre = np.array([o["x"], o["y"], o["z0"] + o["height"] * 0.4])
            else:
                semi = np.array([o["length"] / 2, o["width"] / 2, o["height"] / 2])
                centre = np.array([o["x"], o["y"], o["z0"] + o["height"] / 2])
            # lumpy crowns: displace the unit sphere radially by world-independent noise
            lump = 1 + 0.28 * (
                fbm(
                    u[:, 0] * 2 + u[:, 2],
                    u[:, 1] * 2 - u[:, 2],
                    1.0,
                    o.get("shape_seed", oid),
                    octaves=3,
                )
                - 0.5
            ) * (t != "animal")
            v = u * lump[:, None] * semi
            if t == "animal":
                cy, sy = np.cos(o["yaw"]), np.sin(o["yaw"])
                v = np.stack(
                    [cy * v[:, 0] - sy * v[:, 1], sy * v[:, 0] + cy * v[:, 1], v[:, 2]], -1
                )
            mat = {"tree": M["tree_leaf"], "shrub": M["shrub"], "animal": M["animal_fur"]}[t]
            mb.add(v + centre, f, mat, oid)
        elif t == "vehicle":
            L, W, H = o["length"], o["width"], o["height"]
            body_h = H * (0.55 if o["kind"] == "car" else 0.9)
            v, f = _box(o["x"], o["y"], o["z0"] + 0.25, L, W, body_h - 0.25, o["yaw"])
            mb.add(v, f, M["car_body"], oid)
            if o["kind"] == "car":
                cab_v, cab_f = _box(
                    o["x"] - 0.05 * L * np.cos(o["yaw"]),
                    o["y"] - 0.05 * L * np.sin(o["yaw"]),
                    o["z0"] + body_h,
                    L * 0.5,
                    W * 0.88,
                    H - body_h,
                    o["yaw"],
                )
                mats = np.full(12, M["car_glass"], np.uint8)
                mats[:2] = M["car_body"]  # the cabin roof is painted
                mb.add(cab_v, cab_f, mats, oid)
    v, f, mat, obj = mb.arrays()
    return {"vertices": v, "triangles": f, "material": mat, "object": obj}


class World:
    """A ray-castable world: the site's mesh for one epoch (day or night)."""

    def __init__(self, site: Site, night: bool):
        self.site = site
        self.night = night
        mesh = build_mesh(site, night)
        self.vertices = mesh["vertices"]
        self.triangles = mesh["triangles"]
        self.tri_material = mesh["material"]
        self.tri_object = mesh["object"]
        tm = o3d.t.geometry.TriangleMesh()
        tm.vertex.positions = o3d.core.Tensor(self.vertices.astype(np.float32))
        tm.triangle.indices = o3d.core.Tensor(self.triangles.astype(np.uint32))
        self.scene = o3d.t.geometry.RaycastingScene(nthreads=0)
        self.scene.add_triangles(tm)
        logger.debug("world (%s): %d triangles", "night" if night else "day", len(self.triangles))

    def cast(self, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
        """Cast rays (N, 3) from ``origins`` along unit ``dirs``.

        Returns:
            ``t`` (N,) distance (inf = miss), ``point`` (N, 3), ``normal`` (N, 3) facing the ray,
            ``material`` (N,) uint8 (255 on a miss), ``cls`` (N,) uint8 (IGNORE on a miss),
            ``key`` (N,) int64 identifying the object or ground patch (for per-object variation).
        """
        rays = np.concatenate([origins, dirs], -1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        prim = np.where(hit, prim, 0)
        point = origins + dirs * np.where(hit, t, 0)[:, None]
        normal = ans["primitive_normals"].numpy().astype(np.float64)
        flip = np.sum(normal * dirs, -1) > 0
        normal[flip] *= -1
        mat = self.tri_material[prim].copy()
        obj = self.tri_object[prim].astype(np.int64)
        terr = hit & (mat == TERRAIN)
        if terr.any():
            r, c = self.site.world_to_cell(point[terr, 0], point[terr, 1])
            mat[terr] = self.site.material[r, c]
            obj[terr] = 1_000_000 + self.site.patch[r, c]
        mat[~hit] = 255
        obj[~hit] = -1
        return {
            "t": np.where(hit, t, np.inf),
            "point": point,
            "normal": normal,
            "material": mat,
            "cls": MATERIAL_CLASS[mat],
            "key": obj,
        }

    def occluded(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(N,) bool: does anything lie along each ray (used for sun shadows)?"""
        rays = np.concatenate([origins, dirs], -1).astype(np.float32)
        return self.scene.test_occlusions(o3d.core.Tensor(rays), tnear=0.05).numpy().astype(bool)

    def object_random(self, key: np.ndarray, salt: int = 0) -> np.ndarray:
        """A stable random value in [0, 1) per object/patch (its colour, warmth, ...)."""
        return _hash(key, key * 31 + salt, self.site.seed + 17)


def _nadir_cast(
    world: World, xy: np.ndarray, chunk: int = 1 << 20
) -> tuple[np.ndarray, np.ndarray]:
    """Nadir rays from 1 km above each point ``xy`` (N, 2): the hit heights (NaN on a miss) and
    classes (IGNORE on a miss)."""
    z = np.full(len(xy), np.nan)
    cls = np.empty(len(xy), np.uint8)
    for s in range(0, len(xy), chunk):
        part = xy[s : s + chunk]
        origins = np.column_stack([part, np.full(len(part), 1000.0)])
        hit = world.cast(origins, np.tile([0.0, 0.0, -1.0], (len(part), 1)))
        ok = np.isfinite(hit["t"])
        z[s : s + chunk][ok] = hit["point"][ok, 2]
        cls[s : s + chunk] = hit["cls"]
    return z, cls


def sample_top_surface(
    world: World, spacing_m: float, margin_m: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Nadir-orthographic samples of the visible top surface: what a nadir survey can map.

    Returns:
        xyz (N, 3) float64 ENU and cls (N,) uint8.
    """
    half = world.site.extent_m / 2 - margin_m
    g = np.arange(-half + spacing_m / 2, half, spacing_m)
    X, Y = np.meshgrid(g, g)
    xy = np.column_stack([X.ravel(), Y.ravel()])
    z, cls = _nadir_cast(world, xy)
    ok = np.isfinite(z)
    return np.column_stack([xy[ok], z[ok]]), cls[ok]


def top_surface_height(world: World, xy: np.ndarray) -> np.ndarray:
    """The height of the visible top surface under each point ``xy`` (N, 2) by a nadir ray cast
    there: what ``sample_top_surface`` samples on a grid, at exactly these points. NaN where
    the ray hits nothing (off the site)."""
    return _nadir_cast(world, np.asarray(xy, dtype=np.float64).reshape(-1, 2))[0]
