"""The digital twin against independent references: camera geometry, mounting, SIFT, thermal physics."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from lightsout.config import ConfigError
from lightsout.flight import read_depth_png, read_flight
from lightsout.recording import read_entities
from lightsout.taxonomy import BUILDING, IGNORE, IMPERVIOUS, LOW_VEGETATION, NUM_CLASSES
from lightsout.twin import (
    fly_night,
    generate_site,
    load_site,
    sample_surface_points,
    surface_height_at,
)
from lightsout.twin.flights import FlightPlanError, night_plan
from lightsout.twin.materials import MATERIAL_ID
from lightsout.twin.presets import SCALES
from lightsout.twin.render import THERMAL_DEFAULTS, surface_temperature
from lightsout.twin.world import World

MINI = {
    "extent_m": 200.0,
    "n_pairs": 2,
    "night_length_m": 60.0,
    "mapping_overlap": [0.3, 0.2],
    "rgb_scale": 0.06,
    "thermal_scale": 0.25,
}


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if (
            p.is_file() and p.suffix != ".rrd" and p.name != "site.yaml"
        ):  # site.yaml holds wall times
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def _projected_surface_agreement(site: Path, flight: str | Path) -> tuple[int, int, int]:
    """Project the site's true night surface points through a flight's true thermal poses:
    (points seen, of those landing on their own class in the label image, with the rendered
    depth). ``flight`` is a flight folder, or a name under ``site/flights``."""
    flight = read_flight(site / "flights" / flight if isinstance(flight, str) else flight)
    xyz, cls = sample_surface_points(site, spacing_m=1.0, night=True)
    R, C = flight.camera_pose("thermal", flight.truth)
    cam = flight.cameras["thermal"]
    checked = agree = depth_ok = 0
    for i in range(len(flight.truth)):
        fid = flight.truth.frame_id.iloc[i]
        labels = cv2.imread(str(flight.truth_path("labels", "thermal", fid)), cv2.IMREAD_UNCHANGED)
        depth = read_depth_png(flight.truth_path("depth", "thermal", fid))
        X = (xyz - C[i]) @ R[i]  # world -> camera: x_cam = R^T (x - C)
        uv, valid = cam.project(X)
        px = np.round(uv[valid]).astype(int)
        px = px[
            (px[:, 0] >= 0) & (px[:, 0] < cam.width) & (px[:, 1] >= 0) & (px[:, 1] < cam.height)
        ]
        sel = np.flatnonzero(valid)[: len(px)]
        d = depth[px[:, 1], px[:, 0]]
        # the pixel sees this point, not an occluder
        seen = np.abs(d - X[sel, 2]) < 0.05 * X[sel, 2] / 100 + 0.1
        checked += int(seen.sum())
        agree += int((labels[px[seen, 1], px[seen, 0]] == cls[sel][seen]).sum())
        depth_ok += int(seen.sum())
    return checked, agree, depth_ok


class TestGeneration:
    def test_same_seed_same_files_other_seed_differs(self, tmp_path):
        kw = {"preset": "vic", "scale": "tiny", "scale_overrides": MINI, "recording": False}
        a = generate_site(tmp_path / "a", seed=3, threads=1, **kw)
        b = generate_site(tmp_path / "b", seed=3, threads=3, **kw)  # frames on 3 threads
        c = generate_site(tmp_path / "c", seed=4, **kw)
        assert _digest(a) == _digest(b)
        assert _digest(a) != _digest(c)

    def test_presets_of_one_seed_fly_their_own_routes_and_drifts(self, tmp_path):
        # Same seed, same night altitude, same extent: only the preset differs. Seeded by the seed
        # alone, the two night flights had the same route and the same VIO drift fraction.
        kw = {"scale": "tiny", "scale_overrides": MINI, "recording": False, "night_agl_m": 120.0}
        nights = [
            read_flight(generate_site(tmp_path / p, preset=p, seed=3, **kw) / "flights" / "night")
            for p in ("vic", "city")
        ]
        (a, b) = (n.truth[["x_m", "y_m"]].to_numpy() for n in nights)
        assert a.shape == b.shape and not np.allclose(a, b, atol=1.0)
        fa, fb = (n.meta["vio_drift_fraction"] for n in nights)
        assert fa != fb
        for n, f in zip(nights, (fa, fb), strict=True):
            # the fraction recorded is what the files show: the prior's largest error along the
            # flight over the distance flown, at most the 3% the onboard defaults draw up to
            truth = n.truth[["x_m", "y_m"]].to_numpy()
            prior = n.frames[["x_m", "y_m"]].to_numpy()
            flown = np.linalg.norm(np.diff(truth, axis=0), axis=1).sum()
            assert np.hypot(*(prior - truth).T).max() / flown == pytest.approx(f, rel=1e-6)
            assert 0.0 < f <= 0.03 + 1e-9

    def test_layout(self, tiny_site):
        site = load_site(tiny_site)
        types = {o["type"] for o in site.objects}
        assert {"building", "tree", "shrub", "vehicle"} <= types
        heights = [o["height"] for o in site.objects if o["type"] == "building"]
        assert min(heights) >= 3.0 and max(heights) <= 40.0
        flights = {
            f: read_flight(tiny_site / "flights" / f) for f in ("day_mapping", "day_pairs", "night")
        }
        assert flights["night"].kind == "night" and set(flights["day_pairs"].cameras) == {
            "rgb",
            "thermal",
        }
        # onboard values differ from truth at night: the VIO prior drifts, attitude is noisy
        n = flights["night"]
        drift = np.hypot(n.frames.x_m - n.truth.x_m, n.frames.y_m - n.truth.y_m)
        assert drift.iloc[-1] > 0.5 and drift.iloc[0] < 1e-6
        assert 0 < np.abs(n.frames.gimbal_pitch_deg - n.truth.gimbal_pitch_deg).max() < 2

    def test_bad_input(self, tmp_path, tiny_site):
        with pytest.raises(ConfigError, match="'harbour'"):
            generate_site(tmp_path / "x", preset="harbour")
        with pytest.raises(ConfigError, match="unknown key 'twin.thermal.netd'"):
            generate_site(tmp_path / "x", thermal={"netd": 0.1})
        with pytest.raises(FileExistsError, match="overwrite"):
            generate_site(tiny_site)
        with pytest.raises(FlightPlanError, match="larger"):
            from lightsout.geometry import camera_preset

            night_plan(
                60.0, camera_preset("h20t_thermal"), 150.0, 500.0, 10.0, np.random.default_rng(0)
            )

    def test_recording_has_stable_layout(self, tiny_site):
        ents = read_entities(tiny_site / "twin.rrd")
        assert "AnnotationContext:context" in ents["/"]
        assert any(c.startswith("Mesh3D:") for c in ents["/world/site/mesh"])
        for e in (
            "/world/flights/night/thermal/image",
            "/world/flights/night/thermal/segmentation",
            "/world/flights/day_mapping/rgb/image",
            "/world/flights/night/path_prior",
        ):
            assert e in ents, e
        assert "Pinhole:image_from_camera" in ents["/world/flights/night/thermal"]


class TestGeometry:
    def test_projected_surface_points_hit_their_label_and_depth(self, tiny_site):
        checked, agree, depth_ok = _projected_surface_agreement(tiny_site, "night")
        assert checked > 1000
        assert agree / checked > 0.97  # boundary pixels may differ
        assert depth_ok / checked > 0.5

    def test_surface_height_is_the_terrain_or_an_object_above_it(self, tiny_site):
        """``surface_height_at`` against the terrain's own height field (bilinear on its grid,
        ``Site.ground_height``): where the nadir ray meets terrain, the two agree to the
        triangulation's error; where it meets an object, the surface is above the ground."""
        site = load_site(tiny_site)
        half = site.extent_m / 2
        xy = np.random.default_rng(0).uniform(-half, half, (20000, 2))
        z = surface_height_at(tiny_site, xy)
        assert not np.isnan(z).any()
        hit = World(site, night=False).cast(
            np.column_stack([xy, np.full(len(xy), 1000.0)]), np.tile([0.0, 0.0, -1.0], (len(xy), 1))
        )
        terrain = hit["key"] >= 1_000_000  # terrain patches (World.cast)
        above = z - site.ground_height(xy[:, 0], xy[:, 1])
        assert 0.5 < terrain.mean() < 0.99
        assert np.percentile(np.abs(above[terrain]), 99) < 0.02
        assert np.percentile(above[~terrain], 5) > 1.0
        off = surface_height_at(tiny_site, np.array([[half + 5.0, 0.0], [0.0, -half - 5.0]]))
        assert np.isnan(off).all()

    def test_rgb_and_thermal_pair_agree_under_mounting(self, tiny_site):
        f = read_flight(tiny_site / "flights" / "day_pairs")
        Rt, Ct = f.camera_pose("thermal", f.truth)
        Rr, Cr = f.camera_pose("rgb", f.truth)
        th, rgb = f.cameras["thermal"], f.cameras["rgb"]
        rays = th.pixel_rays().reshape(-1, 3)
        total = same = 0
        for i, fid in enumerate(f.truth.frame_id):
            d = read_depth_png(f.truth_path("depth", "thermal", fid)).ravel()
            lt = cv2.imread(
                str(f.truth_path("labels", "thermal", fid)), cv2.IMREAD_UNCHANGED
            ).ravel()
            lr = cv2.imread(str(f.truth_path("labels", "rgb", fid)), cv2.IMREAD_UNCHANGED)
            ok = np.isfinite(d)
            X = rays[ok] / rays[ok, 2:3] * d[ok, None]  # thermal camera frame
            W = X @ Rt[i].T + Ct[i]
            uv, valid = rgb.project((W - Cr[i]) @ Rr[i])
            px = np.round(uv[valid]).astype(int)
            inside = (
                (px[:, 0] >= 0) & (px[:, 0] < rgb.width) & (px[:, 1] >= 0) & (px[:, 1] < rgb.height)
            )
            a = lt[ok][valid][inside]
            b = lr[px[inside, 1], px[inside, 0]]
            total += len(a)
            same += (a == b).sum()
        assert total > 1000 and same / total > 0.9  # RGB is coarser: edges disagree a little

    def test_sift_matches_follow_true_epipolar_geometry(self, tiny_site):
        f = read_flight(tiny_site / "flights" / "day_mapping")
        R, C = f.camera_pose("rgb", f.truth)
        cam = f.cameras["rgb"]
        i, j = 9, 10  # the second line of the lawnmower: both images well inside the site
        imgs = [
            cv2.imread(str(f.image_path("rgb", f.truth.frame_id.iloc[k])), cv2.IMREAD_GRAYSCALE)
            for k in (i, j)
        ]
        sift = cv2.SIFT_create()
        (k1, d1), (k2, d2) = (sift.detectAndCompute(im, None) for im in imgs)
        matches = [
            m for m, n in cv2.BFMatcher().knnMatch(d1, d2, k=2) if m.distance < 0.8 * n.distance
        ]
        assert len(matches) > 80
        p1 = np.array([k1[m.queryIdx].pt for m in matches])
        p2 = np.array([k2[m.trainIdx].pt for m in matches])
        # true fundamental matrix from the poses: x2^T F x1 = 0
        R21 = R[j].T @ R[i]
        t21 = R[j].T @ (C[i] - C[j])
        tx = np.array([[0, -t21[2], t21[1]], [t21[2], 0, -t21[0]], [-t21[1], t21[0], 0]])
        K = cam.K
        F = np.linalg.inv(K).T @ tx @ R21 @ np.linalg.inv(K)
        x1 = np.column_stack([cam.undistort_pixels(p1), np.ones(len(p1))]) @ K.T
        x2 = np.column_stack([cam.undistort_pixels(p2), np.ones(len(p2))]) @ K.T
        l2 = x1 @ F.T
        dist = np.abs(np.sum(l2 * x2, 1)) / np.hypot(l2[:, 0], l2[:, 1])
        assert np.mean(dist < 2.0) > 0.8


class TestExtraNightFlights:
    """``fly_night``: more night flights over one site, to measure a localiser on many."""

    def test_streams_apart_from_every_site_flight(self):
        """The extra flight's stream differs from the site's own and from any other site's.

        Independent reference: the site's own flights draw from ``default_rng([seed + 1000,
        crc32(preset)])`` (``generate_twin``); session 29's stream equalled it on seed-0 sites.
        """
        import zlib

        from lightsout.twin.generate import night_rng

        def draws(rng):
            return rng.random(8)

        for preset in ("pier", "west"):
            crc = zlib.crc32(preset.encode())
            site_streams = {k: draws(np.random.default_rng([k + 1000, crc])) for k in range(4)}
            # the flaw it fixes: without the tag, a seed-0 site's night seed K is site K's stream
            legacy = draws(np.random.default_rng([2 + 1000, crc, 0]))
            assert np.array_equal(legacy, site_streams[2])
            ours = {(s, k): draws(night_rng(preset, s, k)) for s in range(3) for k in range(4)}
            for a in ours.values():
                assert not any(np.array_equal(a, b) for b in site_streams.values())
            keys = list(ours)
            for i, a in enumerate(keys):
                for b in keys[i + 1 :]:
                    assert not np.array_equal(ours[a], ours[b]), (a, b)
            # same inputs, same stream
            assert np.array_equal(draws(night_rng(preset, 0, 3)), ours[(0, 3)])

    def test_same_world_and_camera_new_route_and_errors(self, tiny_site, tmp_path):
        own = read_flight(tiny_site / "flights" / "night")
        a = fly_night(tiny_site, tmp_path / "a", seed=1, threads=1)
        b = fly_night(tiny_site, tmp_path / "b", seed=1, threads=2)
        c = fly_night(tiny_site, tmp_path / "c", seed=2)
        assert _digest(a) == _digest(b)
        assert _digest(a) != _digest(c)
        # the world is the site's: its true night surface lands on the new flight's labels
        checked, agree, depth_ok = _projected_surface_agreement(tiny_site, a)
        assert checked > 1000
        assert agree / checked > 0.97
        assert depth_ok / checked > 0.5
        fa, fc = read_flight(a), read_flight(c)
        for f in (fa, fc):
            assert f.kind == "night"
            assert f.cameras == own.cameras and f.meta["time_of_day_h"] == own.meta["time_of_day_h"]
            assert f.meta["agl_m"] == own.meta["agl_m"]
            assert (f.frames.position_source == "vio").all()
        assert (fa.meta["night_seed"], fc.meta["night_seed"]) == (1, 2)
        # another route and another draw of the onboard prior's drift than the site's own
        routes = [f.truth[["x_m", "y_m"]].to_numpy() for f in (own, fa, fc)]
        n = min(len(r) for r in routes)
        for i, j in ((0, 1), (0, 2), (1, 2)):
            assert not np.allclose(routes[i][:n], routes[j][:n], atol=1.0)
        drifts = {f.meta["vio_drift_fraction"] for f in (own, fa, fc)}
        assert len(drifts) == 3
        # the command line writes the same flight
        from lightsout.cli import main

        assert (
            main(["twin-night", str(tiny_site), "--seed", "1", "--out", str(tmp_path / "d")]) == 0
        )
        assert _digest(tmp_path / "d") == _digest(a)

    def test_length_and_height(self, tiny_site, tmp_path):
        own = read_flight(tiny_site / "flights" / "night")
        own_xy = own.truth[["x_m", "y_m"]].to_numpy()
        own_len = np.linalg.norm(np.diff(own_xy, axis=0), axis=1).sum()
        f = read_flight(fly_night(tiny_site, tmp_path / "a", seed=1, length_m=2 * own_len,
                                  agl_m=80.0))  # fmt: skip
        xy = f.truth[["x_m", "y_m"]].to_numpy()
        flown = np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
        # frames every `night_spacing_m` of arc along a route of the length asked for (a route
        # clipped at the site's edge may lose up to one spacing): the chords between them add
        # up to no more than that length, and the frame count is the length over the spacing
        length, spacing = 2 * own_len, SCALES["tiny"]["night_spacing_m"]
        assert 0.8 * length < flown <= length
        assert np.floor(length / spacing) <= len(xy) <= np.ceil(length / spacing)
        assert f.meta["agl_m"] == [80.0, 80.0]
        take_off = yaml.safe_load((tiny_site / "site.yaml").read_text())["take_off_z_m"]
        np.testing.assert_allclose(f.truth.z_m, take_off + 80.0)
        with pytest.raises(FlightPlanError):  # its footprint does not fit the tiny site
            fly_night(tiny_site, tmp_path / "b", seed=1, agl_m=2000.0)
        with pytest.raises(ValueError, match="> 0"):
            fly_night(tiny_site, tmp_path / "b", seed=1, length_m=0.0)

    def test_bad_input(self, tiny_site, tmp_path):
        with pytest.raises(FileNotFoundError, match="not a twin site"):
            fly_night(tiny_site / "flights", tmp_path / "x", seed=1)
        with pytest.raises(ValueError, match=">= 0"):
            fly_night(tiny_site, tmp_path / "x", seed=-1)
        out = fly_night(tiny_site, tmp_path / "x", seed=3)
        before = _digest(out)
        with pytest.raises(FileExistsError, match="overwrite"):
            fly_night(tiny_site, out, seed=4)
        assert _digest(out) == before  # the refused call wrote nothing
        assert fly_night(tiny_site, out, seed=4, overwrite=True) == out
        assert read_flight(out).meta["night_seed"] == 4


class TestThermalPhysics:
    def _temps(self, site, material: str, time_h: float) -> float:
        world = World(site, night=False)
        n = 200
        hit = {
            "t": np.ones(n), "point": np.random.default_rng(0).uniform(-50, 50, (n, 3)), "normal": np.tile([0.0, 0, 1], (n, 1)),
            "material": np.full(n, MATERIAL_ID[material], np.uint8), "key": np.arange(n) + 1_000_000,
        }  # fmt: skip
        return float(np.mean(surface_temperature(world, hit, time_h, dict(THERMAL_DEFAULTS), None)))

    def test_foliage_is_mottled_by_day_and_less_at_night(self, tiny_site):
        # one crown (one object key) over a 20 m patch: its spread is the texture alone
        world = World(load_site(tiny_site), night=False)
        n = 4000
        xy = np.random.default_rng(1).uniform(0, 20, (n, 2))

        def temps(material, time_h, amps):
            hit = {
                "t": np.ones(n), "point": np.c_[xy, np.full(n, 8.0)], "normal": np.tile([0.0, 0, 1], (n, 1)),
                "material": np.full(n, MATERIAL_ID[material], np.uint8), "key": np.full(n, 1_000_000),
            }  # fmt: skip
            conf = dict(THERMAL_DEFAULTS, foliage_texture_K=amps)
            return surface_temperature(world, hit, time_h, conf, None)

        on, off = THERMAL_DEFAULTS["foliage_texture_K"], [0.0, 0.0]
        day_on, day_off = temps("tree_leaf", 14.0, on), temps("tree_leaf", 14.0, off)
        night_on, night_off = temps("tree_leaf", 23.5, on), temps("tree_leaf", 23.5, off)
        assert day_on.std() > 3 * day_off.std() and night_on.std() > 1.5 * night_off.std()
        assert night_on.std() < 0.6 * day_on.std()  # the sun's share of the mottling goes at night
        assert np.abs(day_on - day_off).max() <= on[0] + 1e-4  # within the peak amplitude
        assert abs(day_on.mean() - day_off.mean()) < 0.25 * day_on.std()  # about zero-mean
        assert temps("shrub", 14.0, on).std() > 2 * temps("shrub", 14.0, off).std()  # foliage too
        np.testing.assert_array_equal(temps("lawn", 14.0, on), temps("lawn", 14.0, off))
        for bad in ([1.0], [-1.0, 0.0]):
            with pytest.raises(ValueError, match="foliage_texture_K"):
                temps("tree_leaf", 14.0, bad)

    def test_documented_directions(self, tiny_site):
        site = load_site(tiny_site)
        day, night = 15.0, 23.0
        water_d, water_n = self._temps(site, "water", day), self._temps(site, "water", night)
        lawn_d, lawn_n = self._temps(site, "lawn", day), self._temps(site, "lawn", night)
        asph_d, asph_n = self._temps(site, "asphalt", day), self._temps(site, "asphalt", night)
        assert water_d < lawn_d and water_n > lawn_n  # contrast inverts between day and night
        assert asph_n > lawn_n + 3 and asph_d > lawn_d  # pavement heats by day and keeps its heat
        assert (lawn_d - lawn_n) > (water_d - water_n)  # grass cools fast, water slowly

    def test_night_images_per_class(self, tiny_site):
        f = read_flight(tiny_site / "flights" / "night")
        means = {k: [] for k in range(NUM_CLASSES)}
        for fid in f.truth.frame_id:
            img = cv2.imread(str(f.image_path("thermal", fid)), cv2.IMREAD_UNCHANGED).astype(float)
            lab = cv2.imread(str(f.truth_path("labels", "thermal", fid)), cv2.IMREAD_UNCHANGED)
            assert lab.max() < NUM_CLASSES or lab.max() == IGNORE
            for k in np.unique(lab):
                if k < NUM_CLASSES and (lab == k).sum() > 200:
                    means[int(k)].append(img[lab == k].mean())
        assert np.mean(means[IMPERVIOUS]) > np.mean(
            means[LOW_VEGETATION]
        )  # warm pavement, cold lawns at night
        assert len(means[BUILDING]) > 0
