"""Strict configuration merging, after OrienterNet/pixloc.

Defaults are declared next to the code that uses them (a module-level ``default_conf`` or a
``confs`` preset dict). Overrides are merged over them recursively; a key that the defaults do not
declare is an error naming the key, never a silent no-op. A default of ``{}`` declares an override section whose keys are checked later
against the defaults of the code that reads it (e.g. ``twin.thermal`` against ``THERMAL_DEFAULTS``).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np


class ConfigError(ValueError):
    """An unknown key, or a value of the wrong type, in a configuration."""


def merge_conf(
    defaults: Mapping[str, Any], overrides: Mapping[str, Any] | None, where: str = "conf"
) -> dict[str, Any]:
    """Return ``defaults`` updated with ``overrides``, refusing keys the defaults lack.

    Args:
        defaults: the declared configuration (nested dicts allowed).
        overrides: user values; nested dicts are merged, other values replace.
        where: a dotted name for error messages (e.g. ``"twin.thermal"``).

    Returns:
        A new dict; neither input is modified.

    Raises:
        ConfigError: for an unknown key, or a dict given where a scalar is declared (or vice versa).
    """
    out = copy.deepcopy(dict(defaults))
    for key, value in (overrides or {}).items():
        if key not in out:
            known = ", ".join(sorted(out)) or "(none)"
            raise ConfigError(f"unknown key '{where}.{key}'; known keys: {known}")
        if isinstance(out[key], Mapping) and not out[key]:
            # an empty mapping declares an override section validated downstream against its own defaults
            if not isinstance(value, Mapping):
                raise ConfigError(f"'{where}.{key}' must be a mapping, got {type(value).__name__}")
            out[key] = copy.deepcopy(dict(value))
        elif isinstance(out[key], Mapping):
            if not isinstance(value, Mapping):
                raise ConfigError(f"'{where}.{key}' must be a mapping, got {type(value).__name__}")
            out[key] = merge_conf(out[key], value, f"{where}.{key}")
        elif isinstance(value, Mapping) and out[key] is not None:
            raise ConfigError(f"'{where}.{key}' is a scalar, got a mapping")
        else:
            out[key] = _as_declared(out[key], copy.deepcopy(value), f"{where}.{key}")
    return out


def _as_declared(default: Any, value: Any, where: str) -> Any:
    """A string where the default is a number becomes the number it spells: YAML 1.1 reads
    ``1e-3`` as a string (it wants ``1.0e-3``), which used to fail deep inside the code that read
    it. Other values pass unchanged (some numeric keys also take a list or a keyword)."""
    if (
        isinstance(default, bool)
        or not isinstance(default, (int, float))
        or not isinstance(value, str)
    ):
        return value
    try:
        number = float(value)
    except ValueError:
        return value
    return int(number) if isinstance(default, int) and number.is_integer() else number


def conf_digest(conf: Mapping[str, Any]) -> str:
    """A stable hash of a configuration, used to refuse resuming with a changed config."""
    return hashlib.sha256(json.dumps(conf, sort_keys=True, default=str).encode()).hexdigest()[:16]


def jsonable(o: Any) -> Any:
    """``o`` made strict-JSON safe for metrics files: mapping keys as strings, tuples as lists,
    NumPy scalars as Python numbers, and NaN or infinite floats as ``None`` (JSON has no NaN)."""
    if isinstance(o, Mapping):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [jsonable(v) for v in o]
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o
