"""``lightsout bench WHAT``: benchmarks that print figures (never asserted in unit tests).

Each benchmark is a module ``lightsout.bench.<what>`` with ``add_arguments(parser)`` and ``run(args)``.
"""

from __future__ import annotations

import argparse
import importlib

BENCHMARKS = {
    "localize": "lightsout.bench.localize",
    "fusion": "lightsout.bench.fusion",
    "render": "lightsout.bench.render",
    "train": "lightsout.bench.train",
    "yaw": "lightsout.bench.yaw",
    "track": "lightsout.bench.track",
    "calibrate": "lightsout.bench.calibrate",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, module in BENCHMARKS.items():
        p = sub.add_parser(name, help=f"benchmark: {name}")
        try:
            importlib.import_module(module).add_arguments(p)
        except ModuleNotFoundError as e:
            if e.name != module:
                raise
            p.set_defaults(_missing=module)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "_missing", None):
        raise SystemExit(f"benchmark module {args._missing} is not available in this build")
    return int(importlib.import_module(BENCHMARKS[args.benchmark]).run(args) or 0)
