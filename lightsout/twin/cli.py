"""``lightsout twin``: generate a digital-twin site."""

from __future__ import annotations

import argparse
import json

from .presets import SCALES, SITE_PRESETS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", required=True, help=f"site preset: {', '.join(SITE_PRESETS)}")
    p.add_argument(
        "--scale", default="default", help=f"scale: {', '.join(SCALES)} (default: default)"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output site folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing site folder")
    p.add_argument(
        "--set", default="{}", help='JSON overrides, e.g. \'{"thermal": {"netd_K": 0.08}}\''
    )
    p.add_argument("--no-recording", action="store_true", help="skip twin.rrd")
    p.add_argument("--threads", type=int, default=0,
                   help="frames rendered at once (0 = the CPUs available, up to 4); same files")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from .generate import main

    conf = {"preset": args.preset, "scale": args.scale, "seed": args.seed, **json.loads(args.set)}
    if args.no_recording:
        conf["recording"] = False
    main(conf, args.out, overwrite=args.overwrite, threads=args.threads)
    return 0
