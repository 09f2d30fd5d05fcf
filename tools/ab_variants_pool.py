"""Variants for tools/ab_localize.py: the distance-transform worker pool against none."""

from lightsout.localization import loss

DEFAULT = loss.MIN_POOL_PIXELS


def _pool_from(pixels: int):
    def apply():
        loss.MIN_POOL_PIXELS = pixels
        return lambda: setattr(loss, "MIN_POOL_PIXELS", DEFAULT)

    return apply


VARIANTS = {"pool": _pool_from(DEFAULT), "no_pool": _pool_from(10**12)}
