"""``lightsout bench localize`` runs end to end on a small scene and reports what it measured."""

from __future__ import annotations

import json

from lightsout.cli import main


def test_bench_localize_small_scene(capsys):
    rc = main([
        "bench", "localize", "--size-m", "160", "--frames", "2", "--reference-frames", "1",
        "--camera-scale", "0.25", "--radius-m", "4", "--prior-offset-m", "2",
        "--conf", "splat_tol=0.5", "--miss-frames", "1",
    ])  # fmt: skip
    assert rc in (0, None)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["fast"]["n"] == 2 and out["reference_frames"] == 1
    assert out["fast_conf_overrides"] == {"splat_tol": 0.5}
    # fast path and reference agree on the frame both ran (the benchmark's own check)
    assert out["max_diff_to_reference_m"] is not None and out["max_diff_to_reference_m"] < 0.1
    assert out["image"] == "160x128"
    # the miss-rate study compared one frame with an exhaustive search of its region
    assert out["miss_frames"] == 1 and len(out["miss_diffs_m"]) == 1
    # both optima lie on the 0.25 m grid about the prior: their squared distance is k * 0.25^2
    k = out["miss_diffs_m"][0] ** 2 / 0.25**2
    assert abs(k - round(k)) < 0.05 and out["miss_rate"] in (0.0, 1.0)
