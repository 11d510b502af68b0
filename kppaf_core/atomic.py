"""Atomic file writes: a temporary file beside the target, flushed to disk, then renamed over it, so a
crash leaves the old file or the new one, never half of one."""

from __future__ import annotations

import glob
import json
import math
import os
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Iterator

# Reading the umask means setting it: done once, at import, before any server thread could create files.
_UMASK = os.umask(0)
os.umask(_UMASK)


STALE_TMP_S = 60.0
"""A temporary file of an earlier write older than this (its writer was killed) is removed by the next write."""


def _remove_stale_tmps(path: Path) -> None:
    now = time.time()
    for tmp in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
        try:
            if now - tmp.stat().st_mtime > STALE_TMP_S:
                tmp.unlink()
        except OSError:  # gone already, or not ours to remove: leave it
            pass


def file_mode(path: Path | str) -> int:
    """The permission bits a replacement of ``path`` should get: those of the file it replaces, else what a
    plain ``open`` would give (0o666 with the umask applied), never a temporary file's owner-only 0o600."""
    try:
        return Path(path).stat().st_mode & 0o7777
    except FileNotFoundError:
        return 0o666 & ~_UMASK


@contextmanager
def atomic_open(path: Path | str, mode: str = "w", **kwargs) -> Iterator[IO]:
    """``with atomic_open(path, "wb") as f: ...``: ``path`` appears, complete, only when the block ends.

    The file gets the permissions of the one it replaces, or those a plain ``open`` would give (the umask
    applied), not the owner-only mode of a temporary file. A symbolic link is written through: its target
    gets the new content and the link stays. A read-only file is not replaced (``PermissionError``), though
    its folder would allow it. Temporary files left by killed writers (older than ``STALE_TMP_S``) are
    removed.
    """
    path = Path(path)
    if path.is_symlink():
        path = path.resolve()
    if path.exists() and (not path.stat().st_mode & 0o222 or not os.access(path, os.W_OK)):
        # No write bit at all is read-only for everyone, root included (whom os.access lets write anything).
        raise PermissionError(f"{path}: the file is read-only; make it writable or write elsewhere")
    _remove_stale_tmps(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, file_mode(path))
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically."""
    with atomic_open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)



def json_ready(value: Any) -> Any:
    """``value`` with every NaN or infinite float (in dicts, lists and tuples) made None: JSON has no NaN."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def atomic_write_json(path: Path | str, doc: Any, **kwargs) -> None:
    """``doc`` as valid JSON (NaN and infinity as null, ``json_ready``), written atomically; ``kwargs`` go
    to ``json.dumps`` (``indent``...)."""
    atomic_write_text(path, json.dumps(json_ready(doc), allow_nan=False, **kwargs) + "\n")
