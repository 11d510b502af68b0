"""Atomic writes: complete files only, permissions kept, symbolic links written through, read-only files
refused, and temporary files of killed writers cleaned up."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from kppaf_core.atomic import STALE_TMP_S, atomic_open, atomic_write_text


def test_a_symbolic_link_is_written_through_to_its_target(tmp_path: Path):
    target = tmp_path / "real" / "set.json"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "set.json"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert target.read_text() == "new"


def test_a_read_only_file_is_refused_not_replaced(tmp_path: Path):
    path = tmp_path / "set.json"
    path.write_text("keep")
    path.chmod(0o444)  # read-only for everyone, root included
    with pytest.raises(PermissionError, match=f"{path.name}: the file is read-only"):
        atomic_write_text(path, "new")
    assert path.read_text() == "keep"
    assert not list(tmp_path.glob(".set.json.*.tmp"))
    path.chmod(0o644)
    atomic_write_text(path, "new")
    assert path.read_text() == "new"


def test_temporary_files_of_killed_writers_are_removed_by_the_next_write(tmp_path: Path):
    path = tmp_path / "set.json"
    stale = tmp_path / ".set.json.abc123.tmp"
    fresh = tmp_path / ".set.json.def456.tmp"  # perhaps a writer still at work: kept
    other = tmp_path / ".other.json.abc123.tmp"
    for p in (stale, fresh, other):
        p.write_text("half")
    old = time.time() - STALE_TMP_S - 5
    os.utime(stale, (old, old))
    os.utime(other, (old, old))
    atomic_write_text(path, "done")
    assert path.read_text() == "done"
    assert not stale.exists() and fresh.exists() and other.exists()


def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path: Path):
    path = tmp_path / "set.json"
    path.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_open(path, "w") as f:
            f.write("half")
            raise RuntimeError("killed")
    assert path.read_text() == "old" and not list(tmp_path.glob(".set.json.*.tmp"))


def test_json_is_written_without_nan_or_infinity(tmp_path):
    """Python's json writes NaN and Infinity, which are not JSON: every JSON file kppaf writes has null there."""
    import json
    import math

    from kppaf_core.atomic import atomic_write_json

    out = tmp_path / "doc.json"
    atomic_write_json(out, {"a": math.nan, "b": [1.0, math.inf, (-math.inf, 2)], "c": {"d": 3}}, indent=1)
    text = out.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None, [None, 2]], "c": {"d": 3}}
