"""``lightsout fuse``: fuse segmentation labels into a cloud, prune to class edges, write the map."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import yaml

from ..geometry.geodesy import LocalFrame

logger = logging.getLogger(__name__)


def _given(**flags) -> dict:
    """The flags the user gave (not None): config overrides that leave the rest at the defaults."""
    return {k: v for k, v in flags.items() if v is not None}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--reconstruction",
        help="output of `lightsout reconstruct` (site origin, model, sparse cloud)",
    )
    parser.add_argument(
        "--cloud", help="dense cloud to label (.ply/.las/.laz); default the reconstruction's points"
    )
    parser.add_argument(
        "--crs", help="the cloud's CRS if the file has none (EPSG:xxxx, or local_enu)"
    )
    parser.add_argument(
        "--flight", help="take view poses from this flight instead of the reconstruction"
    )
    parser.add_argument("--camera", default="rgb")
    parser.add_argument(
        "--truth-poses", action="store_true", help="with --flight: use truth/poses.csv"
    )
    parser.add_argument(
        "--labels", help="folder of <image stem>.png label images (default: the flight's truth)"
    )
    parser.add_argument(
        "--origin", help="site origin lat,lon,h when neither the reconstruction nor flight gives it"
    )
    parser.add_argument("--voxel", type=float, default=None, help="pruning voxel size in metres")
    parser.add_argument("--neighbourhood", type=int, default=None, help="pruning radius in voxels")
    parser.add_argument("--connectivity", type=int, choices=[6, 26], default=None)
    parser.add_argument("--prune-output", choices=["points", "voxels"], default=None)
    parser.add_argument(
        "--terrain-rule",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="tree and building points on the ground take their next class (mapping/terrain.py)",
    )
    parser.add_argument(
        "--terrain-window", type=float, default=None,
        help="terrain opening width in metres: wider than the largest building's narrow side",
    )  # fmt: skip
    parser.add_argument("--recording", action="store_true", help="also write map.rrd (rerun)")
    parser.add_argument("--no-las", action="store_true", help="skip the LAS/LAZ export")
    parser.add_argument("--out", required=True)
    parser.add_argument("--overwrite", action="store_true")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from .colmap_io import model_points
    from .fuse import main, views_from_flight, views_from_model
    from .import_cloud import read_cloud

    frame = None
    if args.origin:
        lat, lon, h = (float(x) for x in args.origin.split(","))
        frame = LocalFrame(lat, lon, h)
    elif args.reconstruction:
        o = yaml.safe_load((Path(args.reconstruction) / "report.yaml").read_text())["origin"]
        frame = LocalFrame(o["lat0"], o["lon0"], o["h0"])
    elif args.flight:
        from ..flight import read_flight

        frame = read_flight(args.flight).frame
    else:
        raise SystemExit("give --reconstruction, --flight or --origin so the map has a site origin")
    if args.cloud:
        xyz, rgb, info = read_cloud(args.cloud, frame, args.crs)
    elif args.reconstruction and (Path(args.reconstruction) / "dense.ply").exists():
        xyz, rgb, info = read_cloud(Path(args.reconstruction) / "dense.ply", frame, "local_enu")
    elif args.reconstruction:
        logger.warning("%s has no dense.ply: labelling the sparse SfM points", args.reconstruction)
        xyz, rgb = model_points(Path(args.reconstruction) / "sparse")
        info = {"source": f"{args.reconstruction}/sparse (SfM points)"}
    else:
        raise SystemExit("give --cloud or --reconstruction: there is no cloud to label")
    if len(xyz) == 0:
        raise SystemExit("the cloud is empty: nothing to label")
    if args.flight:
        views, missing = views_from_flight(args.flight, args.camera, args.labels, args.truth_poses)
    elif args.reconstruction and args.labels:
        views, missing = views_from_model(Path(args.reconstruction) / "sparse", args.labels)
    else:
        raise SystemExit(
            "give --flight (poses) or --reconstruction with --labels (segmented images)"
        )
    prune = _given(
        voxel_size_m=args.voxel, neighbourhood=args.neighbourhood,
        connectivity=args.connectivity, output=args.prune_output,
    )  # fmt: skip
    terrain = _given(enabled=args.terrain_rule, window_m=args.terrain_window)
    conf = {"prune": prune, "terrain": terrain, "write_las": not args.no_las,
            "write_recording": args.recording}  # fmt: skip
    prov = {"cloud": info, "num_views": len(views), "views_without_labels": int(missing)}
    main(
        conf,
        np.asarray(xyz),
        rgb,
        views,
        frame,
        args.out,
        overwrite=args.overwrite,
        provenance=prov,
    )
    return 0
