"""The ``lightsout`` command line: one subcommand per pipeline step, over the library.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and ``run(args) -> int``;
modules are imported only when their subcommand runs, so ``lightsout --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from . import __version__, setup_logging

#: subcommand -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "stage": (
        "lightsout.pipeline",
        "run one pipeline stage's notebook with papermill (used by dvc.yaml)",
    ),
    "twin": ("lightsout.twin.cli", "generate a digital-twin site with day and night flights"),
    "twin-night": (
        "lightsout.twin.cli_night",
        "fly another night flight (new route, onboard errors and noise) over a twin site",
    ),
    "twin-export": (
        "lightsout.ingest.dji_export",
        "write a twin site's flights as DJI photo folders (to rehearse the real-data path)",
    ),
    "ingest": (
        "lightsout.ingest.cli",
        "convert a DJI flight folder (or geotagged photos) into the flight format",
    ),
    "boresight": (
        "lightsout.ingest.boresight",
        "fit the RGB-thermal boresight to clicked pairs; write a calibration file with it",
    ),
    "deny-gnss": (
        "lightsout.ingest.deny_gnss",
        "make a GNSS-denied test flight: GNSS to truth/, a drifting VIO-like prior in frames.csv",
    ),
    "aggregate": (
        "lightsout.segmentation.cli_aggregate",
        "aggregate segmentation data sets into 512x512 tiles",
    ),
    "train": ("lightsout.segmentation.cli_train", "train the RGB teacher or the thermal student"),
    "align": (
        "lightsout.segmentation.cli_align",
        "fit the RGB-thermal homography and write pseudo-labels",
    ),
    "segment": ("lightsout.segmentation.cli_segment", "run a trained model on a folder or flight"),
    "realcheck": (
        "lightsout.segmentation.realcheck",
        "run a thermal student on real thermal frames: box coverage, class mix, contact sheet",
    ),
    "reconstruct": (
        "lightsout.mapping.cli_reconstruct",
        "pycolmap SfM + georeferencing + densification",
    ),
    "fuse": (
        "lightsout.mapping.cli_fuse",
        "fuse segmentation labels into the point cloud and prune to class edges",
    ),
    "localize": ("lightsout.localization.cli", "localise a night flight against a semantic map"),
    "track": (
        "lightsout.tracking.cli",
        "fuse semantic fixes with the drifting onboard prior into one track",
    ),
    "bench": (
        "lightsout.bench",
        "benchmarks that print figures (localize, calibrate, fusion, render, train, yaw, track)",
    ),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lightsout", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"lightsout {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        if name == only:
            importlib.import_module(module).add_arguments(p)
        else:
            p.add_argument("rest", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if a in SUBCOMMANDS), None)
    parser = build_parser(command)
    args = parser.parse_args(argv)
    setup_logging(logging.DEBUG if args.verbose else logging.INFO)
    if args.command is None:
        parser.print_help()
        return 0
    module = importlib.import_module(SUBCOMMANDS[args.command][0])
    return int(module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
