"""Torch's intra-op thread count for one run, given back to the caller afterwards.

``torch.set_num_threads`` is process-wide: a stage, a training or a localiser that sets it for
itself and returns leaves its setting to whatever runs next (session 10: a realcheck run's one
thread slowed, and changed, the training that a later test ran). Every place in lightsout that
sets it does so through :func:`torch_threads`.

The thread count changes speed, not what is computed, so this module is not a DVC dependency of
the stages that use it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch threads (``0`` or ``None``: as set) and restore the count."""
    if not n:
        yield
        return
    if int(n) < 0:
        raise ValueError(f"torch_threads: a thread count must be >= 0, got {n!r}")
    before = torch.get_num_threads()
    torch.set_num_threads(int(n))
    try:
        yield
    finally:
        torch.set_num_threads(before)
