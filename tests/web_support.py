"""Shared parts of the inspection-page tests (``tests/web/``); no tests of its own.

The data: a few 640x480 frames of the demo box rendered by ``kppaf_core.data.synth`` (seed 1000, which the demo
models never saw) and the shipped demo box model, so that predictions, poses and metrics are real. The
frames are rendered once per test session (about 2 s) into pytest's base temporary folder.
"""

from __future__ import annotations

import re
import time
from contextlib import contextmanager
from pathlib import Path

from kppaf_core.cli.demo import demo_model_path

BOX_CHECKPOINT = demo_model_path("box")
BOX_FRAMES = 6
TIMEOUT_MS = 30_000  # the longest a browser test waits for the page


@contextmanager
def watched_page(chromium):
    """A new page of the session's browser that collects console errors, page errors and HTTP errors in
    ``page.problems`` (a test ends by asserting it empty)."""
    page = chromium.new_page()
    problems: list[str] = []
    page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("response", lambda r: problems.append(f"HTTP {r.status}: {r.url}") if r.status >= 400 else None)
    page.problems = problems
    try:
        yield page
    finally:
        page.close()


def wait_idle(page, renders_before: int | None = None) -> None:
    """Until nothing is loading and (if given) the canvas was redrawn since ``renders_before``."""
    cond = "window.kppaf && window.kppaf.busy === 0 && window.kppaf.renders > 0"
    if renders_before is not None:
        cond += f" && window.kppaf.renders > {renders_before}"
    page.wait_for_function(f"() => {cond}", timeout=TIMEOUT_MS)


def box_dataset(tmp_path_factory) -> Path:
    """The session's demo-box test set (640x480, ``BOX_FRAMES`` frames over its train and test splits)."""
    from kppaf_core.cli.bench_web import make_bench_dataset

    root = tmp_path_factory.getbasetemp() / "web_box_640"
    return make_bench_dataset(root, BOX_FRAMES)  # resumable: a second call finds the frames written


@contextmanager
def one_torch_thread():
    """Run the network on one thread while a test's server is up, as ``kppaf bench`` does: on a 2-core
    machine shared with other jobs, several intra-op threads per forward pass slow each other down."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextmanager
def scored_box_server(tmp_path_factory):
    """A real uvicorn server of the inspection app on the session's demo-box set (all splits) with the
    demo box model, every frame predicted and scored; yields ``(server, app)``."""
    from kppaf_core.data.bop import BopDataset
    from kppaf_web.api import create_app
    from kppaf_web.server import ServerThread

    root = box_dataset(tmp_path_factory)
    app = create_app(root, checkpoints=[BOX_CHECKPOINT], splits=BopDataset(root).splits())
    with one_torch_thread(), ServerThread(app) as srv:
        assert app.state.inspector.wait_scored(timeout=300)
        yield srv, app


def wait_for_url(proc, pattern: str, timeout_s: float) -> tuple[str | None, list[str]]:
    """Read a server process's output until a line matches ``pattern`` (its group 1 is the URL); returns
    the URL (None on timeout or exit) and the lines read."""
    lines: list[str] = []
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(pattern, line)
        if m:
            return m.group(1), lines
    return None, lines
