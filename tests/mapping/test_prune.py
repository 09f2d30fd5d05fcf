"""Edge pruning against a brute-force voxel neighbourhood reference."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lightsout.config import ConfigError
from lightsout.mapping.prune import PruneError, prune_to_class_edges


def brute_force_keep(xyz, cls, voxel, radius, connectivity, min_support=0, passes=0, step=0):
    """Per voxel, by dicts: majority class, mode filter, support among the 26 neighbours, transitions."""
    lab = cls != 255
    # voxel centres on the minimum corner: voxel k spans [k - 1/2, k + 1/2) voxels from it
    keys = np.floor((xyz[lab] - xyz[lab].min(0)) / voxel + 0.5).astype(int)
    votes: dict[tuple, dict[int, int]] = {}
    for k, c in zip(map(tuple, keys), cls[lab], strict=True):
        votes.setdefault(k, {}).setdefault(int(c), 0)
        votes[k][int(c)] += 1
    vclass = {k: max(sorted(v), key=lambda c: v[c]) for k, v in votes.items()}
    cube = [o for o in itertools.product((-1, 0, 1), repeat=3) if any(o)]
    for _ in range(passes):  # each voxel: the most frequent class of itself and its 26 neighbours
        new = {}
        for k, c in vclass.items():
            n = {c: 1}
            for o in cube:
                nc = vclass.get((k[0] + o[0], k[1] + o[1], k[2] + o[2]))
                if nc is not None:
                    n[nc] = n.get(nc, 0) + 1
            top = max(n.values())
            new[k] = c if n[c] == top else min(x for x in n if n[x] == top)
        vclass = new
    support = {
        k: sum(vclass.get((k[0] + o[0], k[1] + o[1], k[2] + o[2])) == c for o in cube)
        for k, c in vclass.items()
    }
    vclass = {k: c for k, c in vclass.items() if support[k] >= min_support}
    offs = [o for o in itertools.product(range(-radius, radius + 1), repeat=3) if any(o)]
    if connectivity == 6:
        offs = [o for o in offs if sum(x != 0 for x in o) == 1]
    faces = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    offs += [(a, b, dz) for a, b in faces for dz in range(-step, step + 1)]  # repeats do no harm
    edge = {k: False for k in votes}
    for k, c in vclass.items():
        e = len(votes[k]) > 1 and not passes  # filtered: the points take the voxel's class
        for o in offs:
            n = (k[0] + o[0], k[1] + o[1], k[2] + o[2])
            if n in vclass and vclass[n] != c:
                e = True
                break
        edge[k] = e
    keep = np.zeros(len(xyz), bool)
    keep[np.nonzero(lab)[0]] = [edge[tuple(k)] for k in keys]
    return keep


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 20, (6000, 3)) * [1, 1, 0.2]
    cls = np.where(xyz[:, 0] + 0.3 * xyz[:, 1] < 10, 3, 2).astype(np.uint8)
    cls[(xyz[:, 0] - 15) ** 2 + (xyz[:, 1] - 5) ** 2 < 4] = 1
    cls[rng.random(len(xyz)) < 0.05] = 255
    return xyz, cls


@pytest.fixture(scope="module")
def noisy_cloud(cloud):
    """``cloud`` with 8 % of its labelled points given a random class: specks and ragged edges."""
    xyz, cls = cloud
    rng = np.random.default_rng(1)
    cls = cls.copy()
    flip = (rng.random(len(cls)) < 0.08) & (cls != 255)
    cls[flip] = rng.integers(0, 8, flip.sum())
    return xyz, cls


class TestPrune:
    @pytest.mark.parametrize(
        "noisy,radius,conn,support,passes,step",
        [(False, 1, 26, 0, 0, 0), (False, 1, 6, 0, 0, 0), (False, 2, 26, 0, 0, 0),
         (False, 1, 6, 2, 0, 0), (False, 2, 26, 3, 0, 0), (True, 1, 6, 2, 0, 0),
         (True, 1, 6, 2, 1, 0), (True, 1, 26, 0, 2, 0), (False, 1, 6, 0, 0, 2),
         (True, 1, 6, 2, 0, 3), (True, 2, 26, 2, 1, 3)],
    )  # fmt: skip
    def test_matches_brute_force(
        self, cloud, noisy_cloud, noisy, radius, conn, support, passes, step
    ):
        xyz, cls = noisy_cloud if noisy else cloud
        conf = {
            "voxel_size_m": 1.0,
            "neighbourhood": radius,
            "connectivity": conn,
            "min_support": support,
            "mode_filter_passes": passes,
            "step_voxels": step,
        }
        res = prune_to_class_edges(xyz, cls, conf=conf)
        ref = brute_force_keep(xyz, cls, 1.0, radius, conn, support, passes, step)
        np.testing.assert_array_equal(res.keep, ref)
        assert res.stats["num_kept"] == ref.sum()
        assert res.stats["kept_fraction"] == pytest.approx(ref.sum() / len(xyz))
        assert res.stats["num_unlabelled_dropped"] == int((cls == 255).sum())
        assert 0 < res.stats["kept_fraction"] < (0.9 if noisy else 0.6)
        if passes:  # the filter removes the label noise's edges
            rough = prune_to_class_edges(xyz, cls, conf={**conf, "mode_filter_passes": 0})
            assert res.stats["num_kept"] < 0.8 * rough.stats["num_kept"]
            assert res.stats["num_relabelled_voxels"] > 0

    def test_single_class_keeps_nothing_and_larger_radius_keeps_more(self, cloud):
        xyz, cls = cloud
        one = prune_to_class_edges(xyz, np.full(len(xyz), 4, np.uint8))
        assert one.stats["num_kept"] == 0
        k1 = prune_to_class_edges(xyz, cls, conf={"neighbourhood": 1}).stats["num_kept"]
        k2 = prune_to_class_edges(xyz, cls, conf={"neighbourhood": 2}).stats["num_kept"]
        assert k1 > 0
        assert k2 > k1

    def test_voxel_output(self, cloud):
        xyz, cls = cloud
        pts = prune_to_class_edges(xyz, cls)
        vox = prune_to_class_edges(xyz, cls, conf={"output": "voxels"})
        assert len(vox.xyz) < len(pts.xyz) and vox.keep is None
        assert set(np.unique(vox.cls)) <= set(np.unique(pts.cls))
        # every voxel centroid lies inside the bounding box of the kept points
        assert np.all(vox.xyz >= pts.xyz.min(0) - 1e-9) and np.all(vox.xyz <= pts.xyz.max(0) + 1e-9)

    def test_bad_input(self, cloud):
        xyz, cls = cloud
        with pytest.raises(PruneError, match="empty"):
            prune_to_class_edges(np.zeros((0, 3)), np.zeros(0, np.uint8))
        with pytest.raises(PruneError, match="no point is labelled"):
            prune_to_class_edges(xyz, np.full(len(xyz), 255, np.uint8))
        with pytest.raises(ConfigError):
            prune_to_class_edges(xyz, cls, conf={"connectivity": 8})
        with pytest.raises(ConfigError):
            prune_to_class_edges(xyz, cls, conf={"voxel": 1.0})
        with pytest.raises(ConfigError, match="auto"):
            prune_to_class_edges(xyz, cls, conf={"voxel_size_m": "big"})
        with pytest.raises(ConfigError, match="mode_filter_passes"):
            prune_to_class_edges(xyz, cls, conf={"mode_filter_passes": -1})
        with pytest.raises(ConfigError, match="min_support"):
            prune_to_class_edges(xyz, cls, conf={"min_support": 1.5})
        with pytest.raises(PruneError, match="duplicated"):
            prune_to_class_edges(np.zeros((5, 3)), np.full(5, 2, np.uint8))


def grid(nx: int = 80, ny: int = 60, step: float = 0.5) -> np.ndarray:
    """(nx * ny, 3) points of a flat grid, point (i, j) at (i * step, j * step, 0); i-major."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    return np.stack([i.ravel() * step, j.ravel() * step, np.zeros(i.size)], 1), i.ravel(), j.ravel()


def on_diagonal(k: int, nx: int, ny: int) -> int:
    """Number of grid cells (i, j), 0 <= i < nx, 0 <= j < ny, with i + j = k."""
    return max(0, min(k, nx - 1) - max(0, k - ny + 1) + 1)


class TestBoundaryAnalytic:
    """Two classes split by one straight boundary on a 0.5 m grid: the kept fraction in closed form."""

    def test_auto_voxel_is_the_spacing_and_keeps_one_voxel_each_side(self):
        xyz, i, _ = grid()
        cls = np.where(i < 40, 2, 3).astype(np.uint8)
        for conn in (6, 26):
            res = prune_to_class_edges(xyz, cls, conf={"connectivity": conn})
            assert res.stats["voxel_size_m"] == pytest.approx(0.5) and res.stats["voxel_size_auto"]
            # exactly the columns i = 39 and 40 (the default is 6-connected, support 2)
            np.testing.assert_array_equal(res.keep, (i == 39) | (i == 40))
            assert res.stats["kept_fraction"] == pytest.approx(2 / 80)
            assert res.stats["num_speck_voxels"] == 0
        wide = prune_to_class_edges(xyz, cls, conf={"neighbourhood": 2})
        assert wide.stats["kept_fraction"] == pytest.approx(4 / 80)

    @pytest.mark.parametrize("conn,band", [(6, (-1, 0)), (26, (-2, -1, 0, 1))])
    def test_diagonal_boundary(self, conn, band):
        nx, ny, c = 80, 60, 70
        xyz, i, j = grid(nx, ny)
        cls = np.where(i + j < c, 2, 3).astype(np.uint8)
        res = prune_to_class_edges(xyz, cls, conf={"connectivity": conn})
        # 6-connected: the cells with a face neighbour across, i + j in {c - 1, c};
        # 26-connected: also the corner neighbours, i + j in {c - 2, ..., c + 1}. Counted away
        # from the grid's border (where a 26-connected cell can lack its corner neighbour): the
        # interior is an (nx - 2) x (ny - 2) grid shifted by (1, 1)
        inner = (i > 0) & (i < nx - 1) & (j > 0) & (j < ny - 1)
        expected = sum(on_diagonal(c + b - 2, nx - 2, ny - 2) for b in band)
        assert (res.keep & inner).sum() == expected
        assert set(np.unique(i[res.keep] + j[res.keep]) - c) == set(band)
        if conn == 6:  # no border effect: every diagonal cell has its face neighbours
            expected = sum(on_diagonal(c + b, nx, ny) for b in band)
            assert res.stats["kept_fraction"] == pytest.approx(expected / (nx * ny))

    def test_a_height_step_is_an_edge_only_within_reach(self):
        """A crown 8 m over the lawn beside it, with nothing between: no face neighbour crosses
        the step, so only ``step_voxels`` >= 8 m / 0.5 m finds it, and then exactly the column
        on each side."""
        xyz, i, _ = grid()
        xyz[:, 2] = np.where(i >= 40, 8.0, 0.0)
        cls = np.where(i >= 40, 4, 5).astype(np.uint8)
        for step in (0, 15):
            res = prune_to_class_edges(xyz, cls, conf={"step_voxels": step})
            assert res.stats["num_kept"] == 0
        for step in (16, 20):
            res = prune_to_class_edges(xyz, cls, conf={"step_voxels": step})
            np.testing.assert_array_equal(res.keep, (i == 39) | (i == 40))
            assert res.stats["step_voxels"] == step
        # the same step with one class on both sides is no edge
        same = prune_to_class_edges(xyz, np.full(len(xyz), 5, np.uint8), conf={"step_voxels": 20})
        assert same.stats["num_kept"] == 0

    def test_specks_make_no_edges(self):
        xyz, i, j = grid()
        cls = np.where(i < 40, 2, 3).astype(np.uint8)
        speck = (i == 15) & (j == 30)  # one voxel of another class inside class 2
        pair = (i == 60) & ((j == 10) | (j == 11))  # a two-voxel speck inside class 3
        block = (i >= 20) & (i < 23) & (j >= 45) & (j < 48)  # a 3x3 region: real
        cls[speck], cls[pair], cls[block] = 5, 6, 4
        res = prune_to_class_edges(xyz, cls)
        # the block's border cells (not its centre) and their face neighbours outside it
        bi, bj = np.meshgrid(np.arange(20, 23), np.arange(45, 48), indexing="ij")
        cells = {(a, b) for a, b in zip(bi.ravel(), bj.ravel(), strict=True)} - {(21, 46)}
        for a, b in zip(bi.ravel(), bj.ravel(), strict=True):
            for da, db in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                if not (20 <= a + da < 23 and 45 <= b + db < 48):
                    cells.add((a + da, b + db))
        ring = np.array([(a, b) in cells for a, b in zip(i, j, strict=True)])
        np.testing.assert_array_equal(res.keep, (i == 39) | (i == 40) | ring)
        assert res.stats["num_speck_voxels"] == 3
        off = prune_to_class_edges(xyz, cls, conf={"min_support": 0})
        # without the support test each speck keeps itself and its in-plane face neighbours:
        # 1 + 4 for the single voxel, 2 + 6 for the pair
        assert off.stats["num_kept"] == res.stats["num_kept"] + 5 + 8

    def test_mode_filter_straightens_a_ragged_boundary(self):
        xyz, i, j = grid()
        straight = np.where(i < 40, 2, 3).astype(np.uint8)
        ragged = straight.copy()
        # one-cell teeth of class 2 into class 3 and notches of 3 into 2, off the grid's border
        ragged[(i == 40) & (j % 4 == 1)] = 2
        ragged[(i == 39) & (j % 4 == 3) & (j < 58)] = 3
        raw = prune_to_class_edges(xyz, ragged, conf={"min_support": 0})
        res = prune_to_class_edges(xyz, ragged, conf={"min_support": 0, "mode_filter_passes": 1})
        # in its 3 x 3 a tooth or a notch has 4 cells of its class and 5 of the other: both are
        # voted away, and the band is the straight boundary's, its points of the straight classes
        np.testing.assert_array_equal(res.keep, (i == 39) | (i == 40))
        np.testing.assert_array_equal(res.cls, straight[res.keep])
        assert res.stats["num_relabelled_voxels"] == int((ragged != straight).sum())
        # unfiltered, each tooth or notch shifts the band by a cell there (6-connected, it keeps
        # as many cells: the noise of the noisy cloud above is what widens the band)
        assert (raw.keep != ((i == 39) | (i == 40))).sum() == 2 * int((ragged != straight).sum())
        # a 3 x 3 block loses its corners (4 of their class against 5), keeps its edge cells (6)
        block = (i >= 20) & (i < 23) & (j >= 45) & (j < 48)
        cls = straight.copy()
        cls[block] = 4
        out = prune_to_class_edges(xyz, cls, conf={"mode_filter_passes": 1}).stats
        assert out["num_relabelled_voxels"] == 4  # the block's four corners
