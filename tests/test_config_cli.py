import subprocess
import sys

import pytest

from lightsout.cli import SUBCOMMANDS, main
from lightsout.config import ConfigError, conf_digest, merge_conf


class TestMergeConf:
    def test_merges_nested_and_refuses_unknown(self):
        d = {"a": 1, "b": {"c": 2, "d": 3}}
        assert merge_conf(d, {"b": {"c": 5}}) == {"a": 1, "b": {"c": 5, "d": 3}}
        with pytest.raises(ConfigError, match="conf.b.x"):
            merge_conf(d, {"b": {"x": 1}})
        with pytest.raises(ConfigError, match="mapping"):
            merge_conf(d, {"b": 3})
        assert d == {"a": 1, "b": {"c": 2, "d": 3}}  # inputs untouched

    def test_numbers_yaml_left_as_strings_are_parsed(self):
        import yaml

        d = {"lr": 0.5, "epochs": 10, "flag": True, "name": "x", "maybe": None}
        lr = yaml.safe_load("1e-3")  # YAML 1.1: a string, not a float
        assert isinstance(lr, str)
        out = merge_conf(d, {"lr": lr, "epochs": "12"})
        assert out["lr"] == pytest.approx(0.001) and isinstance(out["lr"], float)
        assert out["epochs"] == 12 and isinstance(out["epochs"], int)
        assert merge_conf(d, {"epochs": "2.5"})["epochs"] == 2.5
        # a list or a keyword for a numeric key passes (pyramid_target_px takes one per level)
        assert merge_conf(d, {"lr": [1.5, 0.6], "epochs": "auto"}) == {
            **d,
            "lr": [1.5, 0.6],
            "epochs": "auto",
        }
        # non-numeric defaults are not converted
        assert merge_conf(d, {"name": "1e-3", "maybe": "1e-3"})["maybe"] == "1e-3"

    def test_digest_is_order_free(self):
        assert (
            conf_digest({"a": 1, "b": 2})
            == conf_digest({"b": 2, "a": 1})
            != conf_digest({"a": 2, "b": 2})
        )


class TestCli:
    def test_help_lists_subcommands(self):
        out = subprocess.run(
            [sys.executable, "-m", "lightsout", "--help"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        for name in SUBCOMMANDS:
            assert name in out

    def test_twin_unknown_preset_names_itself(self, tmp_path):
        with pytest.raises(ConfigError, match="harbour"):
            main(["twin", "--preset", "harbour", "--scale", "tiny", "--out", str(tmp_path / "s")])


def test_jsonable_makes_strict_json():
    import json
    import math

    import numpy as np

    from lightsout.config import jsonable

    o = {
        1: (np.float32(0.5), float("nan")),
        "x": [np.int64(3), np.float64("inf"), {"y": -math.inf}],
    }
    out = jsonable(o)
    assert out == {"1": [0.5, None], "x": [3, None, {"y": None}]}
    assert type(out["x"][0]) is int
    json.dumps(out, allow_nan=False)  # raises on any NaN or infinity left
