"""The digital twin: procedurally generated sites with exact ground truth (see ``generate.py``)."""

from .generate import (
    default_conf,
    fly_night,
    load_site,
    sample_surface_points,
    surface_height_at,
)
from .generate import main as _main
from .presets import SCALES, SITE_PRESETS


def generate_site(
    out_dir,
    preset: str = "city",
    scale: str = "tiny",
    seed: int = 0,
    overwrite: bool = False,
    threads: int | None = None,
    **conf,
):
    """Generate a site into ``out_dir`` (see ``lightsout.twin.generate`` for the config keys).

    ``threads``: frames rendered at once (default: the CPUs available, up to 4); the files are
    the same for any value.
    """
    return _main(
        {"preset": preset, "scale": scale, "seed": seed, **conf},
        out_dir,
        overwrite=overwrite,
        threads=threads,
    )


__all__ = [
    "SCALES",
    "SITE_PRESETS",
    "default_conf",
    "fly_night",
    "generate_site",
    "load_site",
    "sample_surface_points",
    "surface_height_at",
]
