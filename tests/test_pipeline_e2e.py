"""End to end: the whole DVC pipeline on the `tiny` profile, in a copy of the repository.

Checks the declared outputs exist and are sane, that a second `dvc repro` is a no-op, and reads
every stage's recording back. Takes a few minutes on 2 cores.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from lightsout.recording import read_entities

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.update(DVC_NO_ANALYTICS="1", HF_HUB_OFFLINE="1", MPLBACKEND="Agg")
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        raise AssertionError(
            f"{' '.join(cmd)} failed ({res.returncode}):\n{res.stdout[-4000:]}\n{res.stderr[-6000:]}"
        )
    return res


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> Path:
    if shutil.which("git") is None:
        pytest.skip("git is needed to copy the repository")
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    work = tmp_path_factory.mktemp("e2e") / "repo"
    for f in files:
        if (REPO / f).is_file():
            (work / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / f, work / f)
    shutil.copy(work / "environment" / "profiles" / "tiny.yaml", work / "params.yaml")
    _add_real_site(work, tmp_path_factory.mktemp("dji"))
    _run(["git", "init", "-q"], work)
    _run(["git", "-c", "user.email=ci@lightsout", "-c", "user.name=ci", "add", "-A"], work)
    _run(
        ["git", "-c", "user.email=ci@lightsout", "-c", "user.name=ci", "commit", "-qm", "copy"],
        work,
    )
    _run(["dvc", "repro"], work)
    return work


REAL = "realcity"  # a real site: a tiny twin (another seed) written as DJI folders, then ingested
_REAL_TWIN: dict = {}  # the twin behind it, whose truth the test may use


def _add_real_site(work: Path, raw: Path) -> None:
    """Declare a real site in the copy's params.yaml, from DJI folders outside the repository."""
    from lightsout.ingest.dji_export import export_site, ingest_site_conf
    from lightsout.twin import generate_site

    twin = generate_site(raw / "twin", preset="city", scale="tiny", seed=1, recording=False)
    _REAL_TWIN["root"] = Path(twin)
    params = yaml.safe_load((work / "params.yaml").read_text())
    params["sites"].append(REAL)
    # no mountings in its calibration file, as most users' DJI flights: ingest fits the boresight
    # to the clicked pairs
    params["ingest"]["sites"][REAL] = ingest_site_conf(
        export_site(twin, raw / "dji", boresight=False)
    )
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))


def test_outputs_exist_and_are_sane(pipeline):
    d = pipeline / "data"
    sites = yaml.safe_load((pipeline / "params.yaml").read_text())["sites"]
    report = (d / "report" / "report.md").read_text()
    assert "Table II" in report and "Table III" in report and "Ablations" in report
    metrics = json.loads((d / "report" / "metrics.json").read_text())
    for site in sites:
        est = pd.read_csv(d / "loc" / site / "estimates.csv", dtype={"frame_id": str})
        truth = pd.read_csv(
            d / "sites" / site / "flights" / "night" / "truth" / "poses.csv",
            dtype={"frame_id": str},
        )
        assert len(est) == len(truth)  # every frame has a row, with a status
        assert est["status"].notna().all()
        m = metrics["localisation"][site]
        assert m["frames"] >= 1 and 0 <= m["median_2d"] < 60.0  # inside the search region's reach
        # evo, reading the report's TUM files, agrees with our RMSE (TUM rows carry 6 decimals)
        assert m["evo_ape_rmse"] == pytest.approx(m["rmse_2d"], rel=1e-4, abs=1e-5)
        fusion = yaml.safe_load((d / "map" / site / "map" / "fusion.yaml").read_text())
        kept = json.dumps(fusion)
        assert "kept" in kept
        # the report's map metrics carry the pruning, and on twin sites the map against the truth
        row = metrics["map"][site]
        assert row["prune_kept_fraction"] == fusion["prune"]["kept_fraction"]
        if site != REAL:
            assert 0 < row["dense_median_m"] < 1.0, row
            # heights against the true surface under each point, not biased by metres
            assert 0 < row["dense_height_median_m"] < 1.0, row
            assert abs(row["dense_height_bias_m"]) < 0.5, row
            # mapped with the RTK priors: the cameras sit within centimetres of the true poses
            assert row["cameras_num_cameras"] == row["num_registered_images"]
            assert row["cameras_horizontal_rmse_m"] < 0.1, row
        assert (d / "map" / site / "map" / "map" / "map.ply").exists()
        for tum in ("estimate", "truth", "prior"):
            assert (d / "report" / "trajectories" / f"{site}_{tum}.tum").exists()
    for model in ("teacher", "student"):
        m = json.loads((d / "seg" / model / "metrics.json").read_text())
        key = "heldout" if model == "teacher" else "night"
        assert 0.0 < m[key]["mean"]["iou"] <= 1.0
    # the student's supervision scored against truth: pooled over the twin's flights only
    aligned = json.loads((d / "seg" / "aligned" / "summary.json").read_text())
    assert aligned["pseudo_labels"][f"{REAL}_day_pairs"]["vs_truth_miou"] is None
    per_flight = [
        json.loads((d / "seg" / "aligned" / k / "summary.json").read_text())
        for k in aligned["pseudo_labels"]
    ]
    pixels = sum(int(np.sum(f["pseudo_label_confusion"])) for f in per_flight)
    assert aligned["pseudo_label_vs_truth"]["pixels"] == pixels > 0
    assert m["pseudo_labels"] == aligned["pseudo_label_vs_truth"]  # m: the student's metrics
    miou = metrics["segmentation"]["pseudo_labels"]["miou"]
    assert miou == aligned["pseudo_label_vs_truth"]["mean"]["iou"] and 0 < miou <= 1
    conf = json.loads((d / "seg" / "student" / "confusion" / "confusion.json").read_text())
    np.testing.assert_allclose(np.asarray(conf["matrix"]).sum(1), 1.0, atol=1e-6)
    for t in (d / "timings").glob("*.json"):
        assert json.loads(t.read_text())["wall_s"] > 0


def test_real_site_runs_through_every_stage(pipeline):
    """The real site gets the twin sites' outputs, and what needs truth it lacks is reported."""
    from lightsout.flight import read_flight
    from lightsout.segmentation.align import correspondences_from_depth, fit_homography, transfer

    d = pipeline / "data"
    site = d / "sites" / REAL
    meta = yaml.safe_load((site / "site.yaml").read_text())
    assert meta["source"] == "real"
    # its boresight, fitted to the clicks, against the twin's (0.37 deg; optical axis 0.36 deg)
    assert meta["boresight"]["source"] == "clicks", meta["boresight"]
    R = read_flight(site / "flights" / "night").mountings["thermal"].R_gimbal_from_cam
    R_twin = read_flight(_REAL_TWIN["root"] / "flights" / "night").mountings["thermal"]
    axis = np.degrees(np.arccos(np.clip(R[:, 2] @ R_twin.R_gimbal_from_cam[:, 2], -1, 1)))
    assert axis < 0.12, axis
    assert not (site / "flights" / "night" / "truth" / "labels").exists()
    agg = json.loads((d / "seg" / "dataset" / "summary.json").read_text())["sources"]["twin"]
    assert any(REAL in k for k in agg["skipped_folders"]), agg
    assert (
        f"{REAL}_day_pairs"
        in json.loads((d / "seg" / "teacher" / "metrics.json").read_text())["heldout_skipped"]
    )
    assert (
        f"{REAL}_night"
        in json.loads((d / "seg" / "student" / "metrics.json").read_text())["night_skipped"]
    )
    # its homography, from the clicked pairs, against the one the twin's true depth gives
    aligned = d / "seg" / "aligned" / f"{REAL}_day_pairs"
    H = np.asarray(json.loads((aligned / "homography.json").read_text())["H_T_from_R"])
    twin_pairs = read_flight(_REAL_TWIN["root"] / "flights" / "day_pairs")
    H_true = fit_homography(*correspondences_from_depth(twin_pairs)).H_T_from_R
    cam = twin_pairs.cameras["rgb"]
    grid = np.stack(np.meshgrid(np.linspace(0, cam.width, 9), np.linspace(0, cam.height, 9)), -1)
    grid = grid.reshape(-1, 2)
    assert np.median(np.linalg.norm(transfer(H, grid) - transfer(H_true, grid), axis=1)) < 2.0
    m = json.loads((d / "report" / "metrics.json").read_text())["localisation"][REAL]
    assert m["frames"] >= 1 and 0 <= m["median_2d"] < 60.0
    assert not (d / "map" / REAL / "reconstruction" / "evaluation.yaml").exists()  # no true surface
    row = json.loads((d / "report" / "metrics.json").read_text())["map"][REAL]
    assert not any(k.startswith(("dense_", "cameras_")) for k in row), row  # nothing made up
    # its DJI positions are RTK-fixed (RtkFlag 50), so the mapper held every camera to them
    rec = yaml.safe_load((d / "map" / REAL / "reconstruction" / "report.yaml").read_text())
    assert rec["position_priors"]["num_images"] == rec["num_input_images"], rec["position_priors"]
    assert (d / "map" / REAL / "map" / "map" / "map.ply").exists()
    assert f"Real sites: {REAL};" in (d / "report" / "report.md").read_text()
    fit = json.loads((d / "seg" / "aligned" / "summary.json").read_text())["homography_fit"]
    assert fit[f"{REAL}_day_pairs"]["correspondences"].endswith(f"{REAL}/correspondences.csv")
    assert fit["city_day_pairs"]["correspondences"].startswith("automatic")


def test_dvc_plots_and_metrics_cover_every_site(pipeline):
    sites = yaml.safe_load((pipeline / "params.yaml").read_text())["sites"]
    plots = json.loads(_run(["dvc", "plots", "show", "--json"], pipeline).stdout)["data"]
    assert {f"data/report/plots/errors/{s}.csv" for s in sites} <= set(plots), sorted(plots)
    metrics = json.loads(_run(["dvc", "metrics", "show", "--json"], pipeline).stdout)
    assert REAL in json.dumps(metrics)


def test_second_repro_is_a_no_op(pipeline):
    out = _run(["dvc", "status"], pipeline).stdout
    assert "up to date" in out.lower(), out


def test_recordings_read_back(pipeline):
    d = pipeline / "data"
    site = yaml.safe_load((pipeline / "params.yaml").read_text())["sites"][0]
    expected = {
        d / "sites" / site / "twin.rrd": ["/world/site/mesh", "/world/flights/night/thermal/image"],
        d / "seg" / "dataset" / "aggregate.rrd": ["/tiles/twin/image", "/classes/twin"],
        d / "seg" / "teacher" / "teacher.rrd": ["/samples"],
        d / "seg" / "aligned" / "align.rrd": [
            f"/align/{site}_day_pairs/thermal/transferred",
            f"/align/{REAL}_day_pairs/thermal/points",
            f"/align/{REAL}_day_pairs/crop/pseudo_label",
        ],
        d / "report" / "report.rrd": [f"/errors/{site}/err_2d", f"/trajectories/{REAL}/estimate"],
        d / "seg" / "student" / "student.rrd": ["/samples"],
        d / "loc" / site / "localize.rrd": ["/world/trajectory/estimate", "/world/uav/thermal"],
        d / "track" / site / "track.rrd": [
            "/world/trajectory/fused/position",
            "/world/trajectory/closed_loop/position",
            "/world/trajectory/closed_loop/search",
            "/world/trajectory/closed_loop_smoothed",
        ],
    }
    for rrd, prefixes in expected.items():
        ents = read_entities(rrd)
        assert "AnnotationContext:context" in ents.get("/", set()), rrd
        for p in prefixes:
            assert any(e.startswith(p) for e in ents), (rrd, p, sorted(ents)[:20])
    ents = read_entities(d / "sites" / REAL / "site.rrd")
    assert "AnnotationContext:context" in ents.get("/", set())
    assert any(e.startswith("/world/flights/night/thermal") for e in ents), sorted(ents)[:20]
    maps = list((d / "map" / site).rglob("*.rrd"))
    assert maps, "the map stages wrote no recording"
