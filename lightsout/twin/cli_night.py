"""``lightsout twin-night``: fly another night flight over a generated twin site."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("site", help="a site folder written by `lightsout twin`")
    p.add_argument("--seed", type=int, required=True,
                   help="the flight's seed: route, onboard errors and frame noise (>= 0)")  # fmt: skip
    p.add_argument("--out", required=True, help="output flight folder")
    p.add_argument(
        "--length-m",
        type=float,
        default=None,
        help="route length in metres (default: the site's night flight's)",
    )
    p.add_argument(
        "--agl-m",
        type=float,
        default=None,
        help="height above take-off in metres (default: the site's night flight's)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing flight folder")
    p.add_argument("--threads", type=int, default=0,
                   help="frames rendered at once (0 = the CPUs available, up to 4); same files")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from .generate import fly_night

    fly_night(
        args.site,
        args.out,
        args.seed,
        overwrite=args.overwrite,
        threads=args.threads,
        length_m=args.length_m,
        agl_m=args.agl_m,
    )
    return 0
