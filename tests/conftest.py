"""Shared test fixtures. Test helper modules beside this file (e.g. ``dataset_factory``) are importable."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
SHARED_YCB = REPO.parent / "shared" / "ycb_models"
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

from browser import chromium  # noqa: E402,F401  (the headless-Chromium fixture of the browser tests)


def ycb_mesh(name: str) -> Path:
    """A real YCB mesh from ../shared/ycb_models (metres); skips the test when it is absent."""
    folder = SHARED_YCB / name
    for candidate in ("textured.obj", "mesh.ply"):
        if (folder / candidate).is_file():
            return folder / candidate
    pytest.skip(f"{folder} is absent")


@pytest.fixture
def repo() -> Path:
    return REPO
