"""Saving, loading, exporting and autosaving the authoring state (files only, no viser).

The file rules (atomic writes, the previous version kept as ``<name>.bak``, errors naming the file and
every field) are ``keypoint_set``'s; this module only turns the editing state into keypoint-set data and
back.

- ``save_validated``: the keypoint set is validated first; an invalid set is refused with every problem
  named. Writing goes through ``keypoint_set.save``.
- ``load_validated``: ``keypoint_set.load``, every problem named with its JSON path.
- ``save_draft`` / ``load_draft``: ``keypoint_set.save_draft`` / ``load_draft``, for a set still incomplete
  (fewer than 4 keypoints, a graph not yet connected): well-formed, not yet valid. Format errors are still
  refused on loading.
- :class:`Autosaver`: every edit is written to the file within ``delay_s`` (debounced, default 0.25 s),
  valid or not, so that a closed tab or a killed server loses at most the last edit (``save_draft``), and
  ``kppaf validate`` names what is missing.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path
from typing import Any, Callable

from kppaf_core.atomic import atomic_write_text
from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects.mesh import LoadedMesh

from kppaf_app.state import AuthoringState

log = logging.getLogger(__name__)


def mesh_ref(loaded: LoadedMesh, keypoint_file: Path | None) -> kps.MeshRef:
    """How a keypoint set saved at ``keypoint_file`` names its mesh: relative to the set's folder."""
    if keypoint_file is None:
        file = loaded.path.name
    else:
        file = Path(os.path.relpath(loaded.path.resolve(), Path(keypoint_file).resolve().parent)).as_posix()
    return kps.MeshRef(file=file, sha256=loaded.sha256, units=loaded.file_units)


class Backups:
    """Which files this editing session has written: the ``.bak`` of a file is made at the session's first
    write to it only, so that it holds the file as it was before the session (a real previous version),
    not the previous autosave a second earlier."""

    def __init__(self) -> None:
        self._written: set[Path] = set()
        self._lock = threading.Lock()

    def first_write(self, path: Path) -> bool:
        """True the first time ``path`` is asked about (then it is counted as written)."""
        key = Path(os.path.abspath(path))
        with self._lock:
            first = key not in self._written
            self._written.add(key)
            return first


def save_validated(state: AuthoringState, path: Path | str, loaded: LoadedMesh, *,
                   backups: Backups | None = None) -> Path:
    """Validate and save; raises ``KeypointSetError`` (naming ``path`` and every problem) when invalid.
    With ``backups`` the ``.bak`` is written at the session's first write to ``path`` only."""
    path = Path(path)
    try:
        ks = state.to_keypoint_set(mesh_ref(loaded, path))
    except kps.KeypointSetError as err:
        raise kps.KeypointSetError(path, err.problems) from None
    path.parent.mkdir(parents=True, exist_ok=True)
    kps.save(ks, path, backup=backups is None or backups.first_write(path))
    return path


def save_draft(state: AuthoringState, path: Path | str, loaded: LoadedMesh, *,
               backups: Backups | None = None) -> tuple[Path, list[str]]:
    """Save whatever the state holds: validated when it is valid, else as a draft (atomic, ``.bak`` kept,
    with ``backups`` at the session's first write only).
    Returns the path and the problems that keep it from being valid (empty when valid)."""
    path = Path(path)
    data = state.to_data(mesh_ref(loaded, path))
    path.parent.mkdir(parents=True, exist_ok=True)
    return kps.save_draft(data, path, backup=backups is None or backups.first_write(path))


def load_validated(path: Path | str) -> kps.KeypointSet:
    """``keypoint_set.load``: raises ``KeypointSetError`` naming the file and every problem."""
    return kps.load(path)


def load_draft(path: Path | str) -> tuple[dict[str, Any], list[str]]:
    """``keypoint_set.load_draft``: a keypoint-set file that may still be incomplete, its data and the
    problems that keep it from being valid. Raises ``KeypointSetError`` when it is not even a well-formed
    draft (not JSON, wrong types ...)."""
    return kps.load_draft(path)


def export_files(state: AuthoringState, loaded: LoadedMesh, folder: Path | str, stem: str) -> list[Path]:
    """Write the BOP ``models_info.json`` entry (symmetries, diameter, bounds) and the COCO-keypoints
    category (names, 1-based skeleton) of the current, validated set into ``folder``.

    Files: ``<stem>_models_info.json`` and ``<stem>_coco.json``. Raises ``KeypointSetError`` when the set is
    invalid, ``ValueError`` when the BOP entry has no object id.
    """
    from kppaf_core.objects.export import export

    folder = Path(folder)
    ks = state.to_keypoint_set(mesh_ref(loaded, folder / f"{stem}.json"))
    if ks.object.obj_id is None:
        raise ValueError("the BOP export needs the object's BOP id: set 'BOP object id' (object.obj_id) first")
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt, suffix in (("bop", "models_info"), ("coco", "coco")):
        (text,) = export(ks, fmt, vertices_mm=loaded.vertices_mm).values()
        out = folder / f"{stem}_{suffix}.json"
        atomic_write_text(out, text)
        written.append(out)
    return written


class Autosaver:
    """Writes the state to ``path`` after every change, at most ``delay_s`` later (edits within the delay
    are written together). A background thread does the writing; ``flush`` writes now and waits.

    With ``saved`` the state's current document is taken to be what the file already holds (it was just
    loaded from it), so nothing is written until the first edit.

    ``last_problems`` holds what kept the last write from being a valid set (empty when it was valid),
    ``last_error`` the error of a failed write (the next change retries). With ``lock`` (the file's
    :class:`EditLock`) each new version of the file is locked as it is written.
    """

    def __init__(self, state: AuthoringState, path: Path | str, loaded: LoadedMesh, *, delay_s: float = 0.25,
                 saved: bool = False, on_write: Callable[[], None] | None = None, lock: "EditLock | None" = None,
                 backups: Backups | None = None):
        if not 0 <= delay_s <= 1.0:
            raise ValueError(f"delay_s should be in [0, 1] (edits must reach the file within a second), got {delay_s}")
        self.state = state
        self.path = Path(path)
        self.loaded = loaded
        self.delay_s = float(delay_s)
        self.backups = backups
        # The Document last written (documents are immutable); ``saved``: the current one is the file's.
        self._saved_doc: object = state.doc if saved else None
        self.on_write = on_write  # called after every write attempt (e.g. to refresh a status line)
        self.lock = lock  # the file's EditLock: it follows the file to each new version written
        self.saves = 0
        self.last_problems: list[str] = []
        self.last_error: str | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._write_lock = threading.Lock()
        self._unsubscribe = state.subscribe(lambda _rev: self._wake.set())
        self._thread = threading.Thread(target=self._run, name="kppaf-autosave", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            if self._stop.is_set():
                break
            # Debounce: edits arriving within the delay are written together.
            self._stop.wait(self.delay_s)
            self._wake.clear()
            self.flush()

    def flush(self) -> None:
        """Write the current state now if it changed since the last write."""
        with self._write_lock:
            doc = self.state.doc
            if doc is self._saved_doc:
                return  # selection changes bump the revision but are not saved
            try:
                _, self.last_problems = save_draft(self.state, self.path, self.loaded, backups=self.backups)
                self.last_error = None
                self._saved_doc = doc
                self.saves += 1
                if self.lock is not None:
                    self.lock.hold_file()
            except Exception as err:  # keep the editor running; the next change tries again
                self.last_error = f"{type(err).__name__}: {err}"
                log.error("autosave to %s failed: %s", self.path, self.last_error)
        if self.on_write is not None:
            try:
                self.on_write()
            except Exception:
                log.exception("autosave callback failed")

    def close(self) -> None:
        """Write what is pending and stop the thread."""
        self._unsubscribe()
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=5)
        self.flush()


class EditLock:
    """One editor per keypoint file, under every name of it: an exclusive ``flock`` on ``.NAME.lock`` beside
    the file that is written (symbolic links resolved, so a link and its target share one lock), holding
    the editor's process id, and a ``flock`` on the file itself (its inode), so that a hard link (another
    name of the same file) is refused too. Each save is an atomic rename, a new inode: :meth:`hold_file`
    locks it, and keeps every earlier one locked while another name still links it. All are held for as
    long as the editor runs (the kernel drops them when the process dies, kill -9 too).

    Raises:
        OSError: another process holds the lock; the message names its process id (or, for a hard link,
            that the file is being edited under another name).
    """

    def __init__(self, path: Path | str):
        import fcntl

        self.path = Path(path)
        self._target = self.path.expanduser().resolve()  # what atomic_open writes: symbolic links followed
        self.lock_path = self._target.parent / f".{self._target.name}.lock"
        self.lock_path.parent.mkdir(parents=True, exist_ok=True)
        self._held: list[int] = []  # descriptors of the file's inodes, each flocked
        self._fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(self._fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(self._fd)
            self._fd = None
            raise OSError(f"{self.path} is being edited by another kppaf author (process {holder}); stop that "
                          "one first, or edit another file") from None
        if not self.hold_file():
            self.release()
            raise OSError(f"{self.path} is being edited by another kppaf author under another name (a hard "
                          "link to the same file); stop that one first, or edit a copy")
        os.ftruncate(self._fd, 0)
        os.write(self._fd, f"{os.getpid()}\n".encode())

    def hold_file(self) -> bool:
        """Lock the file's inode as it is now (nothing to lock when it does not exist yet); inodes replaced
        since and linked nowhere else are let go. False when another process holds this inode."""
        import fcntl

        try:
            fd = os.open(self._target, os.O_RDONLY)
        except OSError:
            return True
        if any(os.fstat(h).st_ino == os.fstat(fd).st_ino for h in self._held):
            os.close(fd)
            return True
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        for h in [h for h in self._held if os.fstat(h).st_nlink == 0]:  # replaced, no other name left
            os.close(h)
            self._held.remove(h)
        self._held.append(fd)
        return True

    def release(self) -> None:
        """Let go of the file (idempotent); the lock file is removed."""
        import fcntl

        for h in self._held:
            os.close(h)  # closing the last descriptor drops its flock
        self._held = []
        if self._fd is None:
            return
        self.lock_path.unlink(missing_ok=True)
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None


