"""Headless Chromium for the browser tests: Debian's ``chromium`` driven by Playwright.

Playwright's own browser download cannot work here, so the tests launch ``/usr/bin/chromium`` (or
``$KPPAF_CHROMIUM``) with WebGL in software (SwiftShader). Locally the browser tests skip when that binary
is absent; under CI (``CI`` set) they fail instead, because ``.ci/run`` installs it.
Screenshots go to ``test-artifacts/`` (or ``$KPPAF_TEST_ARTIFACTS``) and are kept after the run.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = Path(os.environ.get("KPPAF_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS = Path(os.environ.get("KPPAF_TEST_ARTIFACTS", REPO / "test-artifacts"))
CHROMIUM_ARGS = [
    "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
    "--no-sandbox", "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-quic", "--no-first-run",
]


def artifact_path(name: str) -> Path:
    """Where a test keeps an artifact (a screenshot) named ``name``."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS / name


@pytest.fixture(scope="session")
def chromium():
    """A launched Playwright Chromium browser, shared by the session's browser tests."""
    if not CHROMIUM.is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{CHROMIUM} is absent: .ci/run should have installed Debian's chromium package")
        pytest.skip(f"{CHROMIUM} is absent (install Debian's chromium package)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with tempfile.TemporaryDirectory(prefix="kppaf-chromium-") as profile:
        with sync_api.sync_playwright() as pw:
            context = pw.chromium.launch_persistent_context(
                profile, executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS,
                viewport={"width": 1280, "height": 800})
            try:
                yield context
            finally:
                context.close()
