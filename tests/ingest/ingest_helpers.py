"""Shared helpers for the ingestion tests: fixture folders and synthetic DJI-like JPEGs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from lightsout.ingest.dji_export import write_dji_jpeg

FIXTURES = Path(__file__).resolve().parents[2] / ".." / "shared" / "fixtures"


def fixture_dir(*parts: str) -> Path:
    """A folder under ../shared/fixtures, or skip the test with the reason."""
    p = FIXTURES.joinpath(*parts)
    if not p.is_dir():
        pytest.skip(f"{p} is absent (shared fixtures not mounted)")
    return p


def needs_exiftool() -> str:
    exe = shutil.which("exiftool")
    if exe is None:
        pytest.skip("exiftool is not installed (Debian: libimage-exiftool-perl)")
    return exe


make_dji_jpeg = write_dji_jpeg  # the library's writer (lightsout/ingest/dji_export.py)
