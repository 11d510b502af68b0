"""The authoring app's heavy analyses, run after the app is on screen (no viser).

The shape's symmetries (as ``kppaf symmetries`` finds them: 20,000 surface samples, seed 0) are searched
once in a background thread, then the quality report; both are slow next to an edit. The training
foresight (:mod:`kppaf_core.objects.foresight`) is then recomputed from the cached symmetries on every
edit, in milliseconds. ``progress`` says what is running, for the page's progress note.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable

import numpy as np

from kppaf_core.objects.foresight import Foresight, foresight, shape_symmetries

log = logging.getLogger(__name__)


class Analyses:
    """Background analyses of one mesh. ``start()`` runs them in a thread; ``on_change`` is called (from
    that thread) after each step; ``wait()`` blocks until they are done.

    Args:
        mesh: the full mesh, mm (trimesh).
        diameter_mm: the object's diameter.
        quality: a function returning the quality report's text, run last (None: no report).
        first: a step run before the others (the app loads the mesh's texture there).
    """

    def __init__(self, mesh: Any, diameter_mm: float, *, quality: Callable[[], str] | None = None,
                 on_change: Callable[[], None] | None = None, first: Callable[[], None] | None = None):
        self.mesh = mesh
        self.diameter_mm = float(diameter_mm)
        self.quality = quality
        self.on_change = on_change
        self.first = first
        self.suggestions: list | None = None
        self.quality_text: str | None = None
        self.error: str | None = None
        self.progress = "waiting to start"
        self.timings: dict[str, float] = {}
        self._done = threading.Event()
        self._finished = False
        self._thread: threading.Thread | None = None
        self._cache: tuple[Any, Foresight] | None = None

    @property
    def done(self) -> bool:
        """The results are in (``on_change`` is then called once more; ``wait`` returns after it)."""
        return self._finished

    @property
    def started(self) -> bool:
        return self._thread is not None

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="kppaf-analyses", daemon=True)
        self._thread.start()

    def wait(self, timeout: float | None = None) -> bool:
        return self._done.wait(timeout)

    def _step(self, what: str) -> None:
        self.progress = what
        self._changed()

    def _changed(self) -> None:
        if self.on_change is not None:
            try:
                self.on_change()
            except Exception:
                log.exception("analysis callback failed")

    def _run(self) -> None:
        try:
            if self.first is not None:
                self._step("loading the texture ...")
                t0 = time.perf_counter()
                try:
                    self.first()
                except Exception as err:  # the geometry is shown without it
                    log.exception("loading the texture failed")
                    self.error = f"the texture could not be loaded ({type(err).__name__}: {err})"
                self.timings["texture"] = time.perf_counter() - t0
            self._step("searching the shape's symmetries (texture ignored) ...")
            t0 = time.perf_counter()
            self.suggestions = shape_symmetries(self.mesh)
            self.timings["symmetries"] = time.perf_counter() - t0
            if self.quality is not None:
                self._step(f"shape symmetries found ({len(self.suggestions)}); computing the quality report ...")
                t0 = time.perf_counter()
                try:
                    self.quality_text = self.quality()
                except ValueError as err:  # too few keypoints yet: the button computes it later
                    self.quality_text = f"Quality report: {err}"
                self.timings["quality"] = time.perf_counter() - t0
            self.progress = "analyses done (" + ", ".join(f"{k} {v:.1f} s" for k, v in self.timings.items()) + ")" + (
                f"; {self.error}" if self.error else "")
        except Exception as err:  # the app keeps running without them; the note says why
            log.exception("background analyses failed")
            self.error = f"{type(err).__name__}: {err}"
            self.progress = f"analyses failed: {self.error}"
        finally:
            self._finished = True
            self._changed()
            self._done.set()

    def foresight(self, xyz_mm: np.ndarray, edges: list[tuple[int, int]], declared_discrete: np.ndarray,
                  declared_continuous: list) -> Foresight | None:
        """The foresight of a document (cached on its arguments), or None while the symmetries are unknown."""
        if self.suggestions is None:
            return None
        key = (np.asarray(xyz_mm).tobytes(), tuple(edges), np.asarray(declared_discrete).tobytes(),
               tuple((c.axis.tobytes(), c.offset.tobytes()) for c in declared_continuous))
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        f = foresight(xyz_mm, edges, self.suggestions, diameter_mm=self.diameter_mm,
                      declared_discrete=declared_discrete, declared_continuous=declared_continuous)
        self._cache = (key, f)
        return f
