"""Shared inputs of the benchmarks that run the localiser over a real twin night flight
(``lightsout bench track`` and ``lightsout bench yaw``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..flight import Flight, read_flight
from ..localization.localize import load_confusion
from ..localization.search import Localizer
from ..semantic_map import read_map


def add_flight_arguments(parser: argparse.ArgumentParser) -> None:
    """``--flight``, ``--map``, ``--labels`` and ``--confusion``."""
    parser.add_argument("--flight", type=Path, required=True, help="night flight folder")
    parser.add_argument("--map", type=Path, required=True, help="semantic map folder")
    parser.add_argument("--labels", type=Path, default=None, help="class maps (default: truth)")
    parser.add_argument("--confusion", type=Path, default=None, help="confusion.json")


def load_flight_and_localizer(args: argparse.Namespace, what: str) -> tuple[Flight, Localizer]:
    """The flight (it must have truth: ``what`` names the benchmark in the error) and a localiser
    over the map with the confusion matrix and the default configuration."""
    flight = read_flight(args.flight)
    if flight.truth is None:
        raise SystemExit(f"{args.flight}: {what} needs the flight's truth")
    return flight, Localizer(read_map(args.map), load_confusion(args.confusion), {})
