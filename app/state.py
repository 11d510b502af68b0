"""The authoring app's editing state: keypoints, PAF edges, symmetries, selection, undo and redo.

A plain class with no viser import (house style: the viser layer only draws this state and forwards
events to it). One :class:`AuthoringState` serves every browser tab of a server: its methods take a lock,
every change bumps ``revision`` and is announced to subscribers, so all tabs redraw the same state.

The edited content is an immutable :class:`Document`; undo and redo keep whole documents (cheap: tuples
shared between versions). Keypoints carry a stable ``uid`` that edges refer to, so reordering or deleting
keypoints never leaves an edge pointing at the wrong one; indices exist only in the saved file.

Units: millimetres, object (model) frame, as the keypoint-set file.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import logging
import math
import threading
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Literal, Sequence

import numpy as np

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.objects import symmetry as sym

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
SymmetryKind = Literal["discrete", "continuous", "matrix"]
# Angles a continuous symmetry is checked (and drawn) at; a finite keypoint set is symmetric under all
# rotations about an axis only when every keypoint lies on it, which any of these reveals.
CONTINUOUS_CHECK_STEPS = 12


class EditError(ValueError):
    """An edit that cannot be applied (unknown keypoint, duplicate name or edge ...); the message says why."""


# ----------------------------------------------------------------------------------------------------------
# Immutable content
# ----------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Keypoint:
    """One keypoint: ``xyz`` in mm (object frame), optionally the mesh face and barycentric coordinates."""

    uid: int
    name: str
    xyz: Vec3
    face: int | None = None
    barycentric: Vec3 | None = None


@dataclass(frozen=True)
class Symmetry:
    """One entry of the symmetry list as the user made it.

    ``discrete``: an ``n``-fold axis (the ``n - 1`` rotations by ``2 pi k / n`` about ``axis`` through
    ``offset``); ``continuous``: every rotation about that axis; ``matrix``: one 4x4 transform read from a
    file (``matrix`` holds its 16 numbers, row-major, mm).
    """

    kind: SymmetryKind
    axis: Vec3 = (0.0, 0.0, 1.0)
    offset: Vec3 = (0.0, 0.0, 0.0)
    n: int = 0
    matrix: tuple[float, ...] | None = None

    def transforms(self) -> np.ndarray:
        """The discrete transforms it stands for, ``(M, 4, 4)`` (identity excluded; continuous: ``(0, 4, 4)``)."""
        if self.kind == "discrete":
            return sym.n_fold(self.axis, self.n, self.offset)
        if self.kind == "matrix":
            return np.asarray(self.matrix, dtype=np.float64).reshape(1, 4, 4)
        return np.zeros((0, 4, 4))

    def check_transforms(self) -> np.ndarray:
        """Transforms to check the keypoints under and to draw ghosts with, ``(M, 4, 4)``: the discrete ones,
        or ``CONTINUOUS_CHECK_STEPS - 1`` rotations for a continuous axis."""
        if self.kind == "continuous":
            angles = 2 * math.pi * np.arange(1, CONTINUOUS_CHECK_STEPS) / CONTINUOUS_CHECK_STEPS
            return np.stack([sym.rotation_about(self.axis, float(a), self.offset) for a in angles])
        return self.transforms()

    def label(self) -> str:
        ax = " ".join(f"{v:+.3f}" for v in self.axis)
        off = " ".join(f"{v:.1f}" for v in self.offset)
        if self.kind == "discrete":
            return f"{self.n}-fold about [{ax}] through [{off}] mm"
        if self.kind == "continuous":
            return f"continuous about [{ax}] through [{off}] mm"
        T = np.asarray(self.matrix).reshape(4, 4)
        angle = float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))
        return f"matrix: rotation by {angle:.1f} deg, t [{' '.join(f'{v:.1f}' for v in T[:3, 3])}] mm"


def discrete_symmetry(axis: Sequence[float], n: int, offset: Sequence[float] = (0.0, 0.0, 0.0)) -> Symmetry:
    """An ``n``-fold symmetry (n >= 2) about ``axis`` (normalised) through ``offset`` (mm)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise EditError(f"n-fold symmetry: n should be an integer >= 2, got {n!r}")
    return Symmetry("discrete", _unit(axis, "axis"), _vec(offset, "offset"), int(n))


def continuous_symmetry(axis: Sequence[float], offset: Sequence[float] = (0.0, 0.0, 0.0)) -> Symmetry:
    """A continuous symmetry about ``axis`` (normalised) through ``offset`` (mm)."""
    return Symmetry("continuous", _unit(axis, "axis"), _vec(offset, "offset"))


def _vec(x: Sequence[float], what: str) -> Vec3:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise EditError(f"{what}: expected 3 finite numbers, got {list(np.asarray(x).reshape(-1))}")
    return (float(a[0]), float(a[1]), float(a[2]))


def _unit(x: Sequence[float], what: str) -> Vec3:
    a = np.asarray(_vec(x, what))
    norm = float(np.linalg.norm(a))
    if norm < 1e-9:
        raise EditError(f"{what}: must not be the zero vector")
    a = a / norm
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class Provenance:
    """Where the keypoints came from (the file's ``provenance`` without the times, which saving sets)."""

    method: Literal["manual", "fps"] = "manual"
    seed: int | None = None
    centre: Literal["bbox", "mean"] | None = None
    num_samples: int | None = None


@dataclass(frozen=True)
class Document:
    """Everything an edit can change; undo and redo swap whole documents."""

    keypoints: tuple[Keypoint, ...] = ()
    edges: tuple[tuple[int, int], ...] = ()  # keypoint uids (a, b); the PAF points from a to b
    symmetries: tuple[Symmetry, ...] = ()
    object_name: str = "object"
    obj_id: int | None = None
    provenance: Provenance = Provenance()

    def xyz(self) -> np.ndarray:
        """``(K, 3) float64`` keypoints, mm."""
        return np.array([k.xyz for k in self.keypoints], dtype=np.float64).reshape(-1, 3)

    def names(self) -> list[str]:
        return [k.name for k in self.keypoints]

    def index_of(self, uid: int) -> int:
        for i, k in enumerate(self.keypoints):
            if k.uid == uid:
                return i
        raise EditError(f"no keypoint with uid {uid}")

    def keypoint(self, uid: int) -> Keypoint:
        return self.keypoints[self.index_of(uid)]

    def edge_indices(self) -> list[tuple[int, int]]:
        """Edges as 0-based keypoint indices, as the file stores them."""
        index = {k.uid: i for i, k in enumerate(self.keypoints)}
        return [(index[a], index[b]) for a, b in self.edges]

    def discrete_transforms(self) -> np.ndarray:
        """All discrete symmetry transforms, ``(N, 4, 4)`` (identity excluded), as BOP lists them."""
        parts = [s.transforms() for s in self.symmetries if s.kind != "continuous"]
        return np.concatenate(parts) if parts else np.zeros((0, 4, 4))

    def continuous(self) -> list[sym.ContinuousSymmetry]:
        return [sym.ContinuousSymmetry(axis=np.array(s.axis), offset=np.array(s.offset))
                for s in self.symmetries if s.kind == "continuous"]


@dataclass(frozen=True)
class Snapshot:
    """A consistent view of the state for drawing: the document and the selection at one revision."""

    revision: int
    doc: Document
    selected: int | None
    edge_anchor: int | None
    can_undo: bool
    can_redo: bool
    problems: tuple[str, ...]


# ----------------------------------------------------------------------------------------------------------
# Checks
# ----------------------------------------------------------------------------------------------------------


def symmetry_keypoint_problems(
    xyz_mm: np.ndarray, names: Sequence[str], symmetries: Sequence[Symmetry], *, tol_mm: float
) -> list[str]:
    """Warnings for symmetries that do not map the keypoint set onto itself keypoint by keypoint.

    For each symmetry (a continuous one is checked at ``CONTINUOUS_CHECK_STEPS - 1`` angles) the keypoints
    ``(K, 3)`` are transformed and matched to their nearest keypoint. A transform under which every keypoint
    lands within ``tol_mm`` of itself is fine; one under which the set lands on itself but keypoints trade
    places is "only up to a permutation" (the network is asked to tell apart views that look the same);
    otherwise the set is "not" mapped onto itself. One message per symmetry, for its worst transform.
    """
    xyz = np.asarray(xyz_mm, dtype=np.float64).reshape(-1, 3)
    problems: list[str] = []
    if len(xyz) == 0:
        return problems
    for s_idx, s in enumerate(symmetries):
        worst: tuple[int, str] | None = None  # (severity, message): 2 = not at all, 1 = permutation
        for T in s.check_transforms():
            mapped = xyz @ T[:3, :3].T + T[:3, 3]  # (K, 3)
            d = np.linalg.norm(mapped[:, None, :] - xyz[None, :, :], axis=-1)  # (K, K)
            nearest = d.argmin(axis=1)
            off = d[np.arange(len(xyz)), nearest]
            angle = float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1) / 2, -1, 1))))
            if (off > tol_mm).any() or len(set(nearest.tolist())) < len(xyz):
                i = int(off.argmax())
                msg = (f"symmetries[{s_idx}] ({s.label()}): does not map the keypoint set onto itself; under "
                       f"the rotation by {angle:.0f} deg {names[i]} lands {off[i]:.1f} mm from the nearest "
                       f"keypoint (tolerance {tol_mm:.2g} mm)")
                cand = (2, msg)
            elif (nearest != np.arange(len(xyz))).any():
                moved = [f"{names[i]}->{names[j]}" for i, j in enumerate(nearest.tolist()) if i != j]
                msg = (f"symmetries[{s_idx}] ({s.label()}): maps the keypoint set onto itself only up to a "
                       f"permutation ({', '.join(moved)} under the rotation by {angle:.0f} deg): "
                       f"symmetric views cannot tell those keypoints apart")
                cand = (1, msg)
            else:
                continue
            if worst is None or cand[0] > worst[0]:
                worst = cand
        if worst is not None:
            problems.append(worst[1])
    return problems


# ----------------------------------------------------------------------------------------------------------
# The state
# ----------------------------------------------------------------------------------------------------------


Listener = Callable[[int], None]


class AuthoringState:
    """Thread-safe editing state shared by every client of one authoring server.

    Args:
        object_name: the object's name in the saved file.
        obj_id: its BOP object id, if any.
        symmetry_tol_mm: tolerance of the keypoint symmetry check (see :func:`symmetry_keypoint_problems`).
        history: how many undo steps are kept.

    Every public method that changes the document records one undo step, except when ``coalesce`` names
    the same gesture as the previous step (a drag: many moves, one undo step).
    """

    def __init__(self, *, object_name: str = "object", obj_id: int | None = None,
                 symmetry_tol_mm: float = 1.0, history: int = 1000):
        if not object_name:
            raise EditError("object name must not be empty")
        self._lock = threading.RLock()
        self._doc = Document(object_name=object_name, obj_id=obj_id)
        self._undo: list[Document] = []
        self._redo: list[Document] = []
        self._history = int(history)
        self._coalesce: str | None = None
        self._next_uid = 0
        self._revision = 0
        self._selected: int | None = None
        self._edge_anchor: int | None = None
        self._listeners: list[Listener] = []
        self.symmetry_tol_mm = float(symmetry_tol_mm)
        self.created: _dt.datetime = kps.now()

    # -- reading ---------------------------------------------------------------------------------------

    @property
    def revision(self) -> int:
        """Bumped by every change (document or selection)."""
        return self._revision

    @property
    def doc(self) -> Document:
        return self._doc

    @property
    def selected(self) -> int | None:
        return self._selected

    def snapshot(self) -> Snapshot:
        with self._lock:
            return Snapshot(self._revision, self._doc, self._selected, self._edge_anchor, bool(self._undo),
                            bool(self._redo), tuple(self.problems()))

    def problems(self) -> list[str]:
        """Everything that keeps the set from being valid or that deserves a look, with JSON paths:
        duplicate names, fewer than 4 keypoints, a disconnected graph, duplicate edges, symmetry warnings."""
        with self._lock:
            doc = self._doc
            out = kps.graph_problems(doc.names(), doc.edge_indices())
            out += symmetry_keypoint_problems(doc.xyz(), doc.names(), doc.symmetries, tol_mm=self.symmetry_tol_mm)
            return out

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        """Call ``listener(revision)`` after every change (outside the lock); returns an unsubscribe function."""
        with self._lock:
            self._listeners.append(listener)

        def unsubscribe() -> None:
            with self._lock:
                if listener in self._listeners:
                    self._listeners.remove(listener)

        return unsubscribe

    # -- plumbing --------------------------------------------------------------------------------------

    def _notify(self, revision: int) -> None:
        for listener in list(self._listeners):
            try:
                listener(revision)
            except Exception:  # a broken view must not break editing
                log.exception("state listener failed")

    def _commit(self, doc: Document, *, coalesce: str | None = None) -> int:
        """Make ``doc`` current with one undo step (lock held by the caller). Returns the new revision."""
        if coalesce is None or coalesce != self._coalesce:
            self._undo.append(self._doc)
            if len(self._undo) > self._history:
                del self._undo[0]
        self._coalesce = coalesce
        self._redo.clear()
        self._doc = doc
        return self._new_revision()

    def _new_revision(self) -> int:
        """After ``_doc`` changed (lock held): drop a selection or edge anchor whose keypoint is gone, and
        return the next revision."""
        uids = {k.uid for k in self._doc.keypoints}
        if self._selected not in uids:
            self._selected = None
        if self._edge_anchor not in uids:
            self._edge_anchor = None
        self._revision += 1
        return self._revision

    def _apply(self, fn: Callable[[Document], Document], *, coalesce: str | None = None) -> int | None:
        """Apply an edit (lock held by the caller); the new revision, or None when nothing changed."""
        new = fn(self._doc)
        if new == self._doc:
            return None
        return self._commit(new, coalesce=coalesce)

    def _edit(self, fn: Callable[[Document], Document], *, coalesce: str | None = None) -> None:
        # Listeners run after the lock is released: a view that takes its own lock and then reads a
        # snapshot must never wait on a thread that holds this lock and waits on the view.
        with self._lock:
            rev = self._apply(fn, coalesce=coalesce)
        if rev is not None:
            self._notify(rev)

    def _fresh_name(self, doc: Document) -> str:
        used = set(doc.names())
        i = 0
        while f"kp{i}" in used:
            i += 1
        return f"kp{i}"

    def _new_uid(self) -> int:
        self._next_uid += 1
        return self._next_uid

    # -- keypoints -------------------------------------------------------------------------------------

    def add_keypoint(self, xyz: Sequence[float], *, face: int | None = None, barycentric: Sequence[float] | None = None,
                     name: str | None = None, select: bool = True) -> int:
        """Append a keypoint; returns its uid. It becomes the selection (``select``)."""
        xyz = _vec(xyz, "xyz")
        bary = None if barycentric is None else _vec(barycentric, "barycentric")
        if (face is None) != (bary is None):
            raise EditError("face and barycentric must be given together or not at all")
        with self._lock:
            doc = self._doc
            name = self._fresh_name(doc) if name is None else name.strip()
            self._check_name(doc, name)
            uid = self._new_uid()
            kp = Keypoint(uid, name, xyz, None if face is None else int(face), bary)
            new = dataclasses.replace(doc, keypoints=doc.keypoints + (kp,),
                                      provenance=dataclasses.replace(doc.provenance, method="manual"))
            rev = self._commit(new)
            if select:
                self._selected = uid
        self._notify(rev)
        return uid

    def move_keypoint(self, uid: int, xyz: Sequence[float], *, face: int | None = None,
                      barycentric: Sequence[float] | None = None, coalesce: str | None = None) -> None:
        """Move a keypoint (to a new surface point); ``coalesce`` merges the moves of one drag into one undo step."""
        xyz = _vec(xyz, "xyz")
        bary = None if barycentric is None else _vec(barycentric, "barycentric")

        def fn(doc: Document) -> Document:
            i = doc.index_of(uid)
            kp = dataclasses.replace(doc.keypoints[i], xyz=xyz, face=None if face is None else int(face),
                                     barycentric=bary)
            return dataclasses.replace(doc, keypoints=doc.keypoints[:i] + (kp,) + doc.keypoints[i + 1:],
                                       provenance=dataclasses.replace(doc.provenance, method="manual"))

        self._edit(fn, coalesce=coalesce)

    def end_gesture(self) -> None:
        """The drag (or other coalesced gesture) is over: the next edit starts a new undo step."""
        with self._lock:
            self._coalesce = None

    def rename_keypoint(self, uid: int, name: str) -> None:
        name = name.strip()

        def fn(doc: Document) -> Document:
            i = doc.index_of(uid)
            if doc.keypoints[i].name == name:
                return doc
            self._check_name(doc, name)
            kp = dataclasses.replace(doc.keypoints[i], name=name)
            return dataclasses.replace(doc, keypoints=doc.keypoints[:i] + (kp,) + doc.keypoints[i + 1:])

        self._edit(fn)

    @staticmethod
    def _check_name(doc: Document, name: str) -> None:
        if not name:
            raise EditError("a keypoint name must not be empty")
        if name in doc.names():
            raise EditError(f"a keypoint named {name!r} already exists")

    def delete_keypoint(self, uid: int) -> None:
        """Delete a keypoint and its edges."""

        def fn(doc: Document) -> Document:
            doc.index_of(uid)
            return dataclasses.replace(
                doc, keypoints=tuple(k for k in doc.keypoints if k.uid != uid),
                edges=tuple(e for e in doc.edges if uid not in e),
                provenance=dataclasses.replace(doc.provenance, method="manual"))

        self._edit(fn)

    def reorder_keypoint(self, uid: int, new_index: int) -> None:
        """Move a keypoint to position ``new_index`` of the list (clipped); its edges follow it."""

        def fn(doc: Document) -> Document:
            i = doc.index_of(uid)
            kps_ = list(doc.keypoints)
            kp = kps_.pop(i)
            j = max(0, min(int(new_index), len(kps_)))
            kps_.insert(j, kp)
            return dataclasses.replace(doc, keypoints=tuple(kps_))

        self._edit(fn)

    def replace_keypoints(self, xyz: np.ndarray, faces: np.ndarray | None, bary: np.ndarray | None, *,
                          provenance: Provenance | None = None, keep_existing: bool = False,
                          names: Sequence[str] | None = None) -> list[int]:
        """Put in many keypoints at once (farthest-point sampling): replace the set, or with
        ``keep_existing`` append to it. One undo step. Returns the new uids."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        with self._lock:
            doc = self._doc
            base = doc if keep_existing else dataclasses.replace(doc, keypoints=(), edges=())
            new_kps = list(base.keypoints)
            uids = []
            for i in range(len(xyz)):
                tmp = dataclasses.replace(base, keypoints=tuple(new_kps))
                name = names[i] if names is not None else self._fresh_name(tmp)
                self._check_name(tmp, name)
                uid = self._new_uid()
                f = None if faces is None else int(faces[i])
                b = None if bary is None else _vec(bary[i], "barycentric")
                new_kps.append(Keypoint(uid, name, _vec(xyz[i], "xyz"), f, b))
                uids.append(uid)
            new = dataclasses.replace(base, keypoints=tuple(new_kps),
                                      provenance=provenance or dataclasses.replace(doc.provenance, method="manual"))
            rev = self._commit(new)
        self._notify(rev)
        return uids

    # -- selection (not part of the undo history) -------------------------------------------------------

    def select(self, uid: int | None) -> None:
        with self._lock:
            if uid is not None:
                self._doc.index_of(uid)
            if uid == self._selected:
                return
            self._selected = uid
            self._revision += 1
            rev = self._revision
        self._notify(rev)

    # -- edges -----------------------------------------------------------------------------------------

    @staticmethod
    def _find_edge(doc: Document, a: int, b: int) -> int | None:
        for i, (x, y) in enumerate(doc.edges):
            if {x, y} == {a, b}:
                return i
        return None

    def _adding_edge(self, a: int, b: int) -> Callable[[Document], Document]:
        def fn(doc: Document) -> Document:
            na, nb = doc.keypoint(a).name, doc.keypoint(b).name
            if a == b:
                raise EditError(f"an edge needs two different keypoints, got {na} twice")
            if self._find_edge(doc, a, b) is not None:
                raise EditError(f"duplicate edge: {na}-{nb} already exists")
            return dataclasses.replace(doc, edges=doc.edges + ((a, b),))

        return fn

    def _removing_edge(self, a: int, b: int) -> Callable[[Document], Document]:
        def fn(doc: Document) -> Document:
            i = self._find_edge(doc, a, b)
            if i is None:
                raise EditError(f"there is no edge {doc.keypoint(a).name}-{doc.keypoint(b).name}")
            return dataclasses.replace(doc, edges=doc.edges[:i] + doc.edges[i + 1:])

        return fn

    def add_edge(self, a: int, b: int) -> None:
        """Add the edge a -> b (uids); a duplicate (either direction) or a self-loop is an ``EditError``."""
        self._edit(self._adding_edge(a, b))

    def remove_edge(self, a: int, b: int) -> None:
        """Remove the edge between a and b (either direction); a missing edge is an ``EditError``."""
        self._edit(self._removing_edge(a, b))

    def toggle_edge(self, a: int, b: int) -> bool:
        """Add the edge if absent, remove it if present; returns True when it was added."""
        with self._lock:
            added = self._find_edge(self._doc, a, b) is None
            rev = self._apply(self._adding_edge(a, b) if added else self._removing_edge(a, b))
        if rev is not None:
            self._notify(rev)
        return added

    def pick_for_edge(self, uid: int) -> str:
        """Edge picking: the first keypoint picked becomes the anchor, the second toggles the edge between
        them. Returns what happened, for the status line."""
        with self._lock:
            doc = self._doc
            name = doc.keypoint(uid).name
            anchor = self._edge_anchor
            if anchor is None or anchor == uid:
                self._edge_anchor = None if anchor == uid else uid
                self._revision += 1
                rev = self._revision
                msg = f"{name} picked: pick a second keypoint" if anchor is None else "edge pick cancelled"
            else:
                self._edge_anchor = None
                added = self._find_edge(doc, anchor, uid) is None
                self._apply(self._adding_edge(anchor, uid) if added else self._removing_edge(anchor, uid))
                msg = f"edge {doc.keypoint(anchor).name}-{name} {'added' if added else 'removed'}"
                rev = self._revision
        self._notify(rev)
        return msg

    def set_edges(self, edges: Iterable[tuple[int, int]]) -> None:
        """Replace all edges (uid pairs), e.g. with the default graph; duplicates are an ``EditError``."""
        self._edit(self._setting_edges(edges))

    def _setting_edges(self, edges: Iterable[tuple[int, int]]) -> Callable[[Document], Document]:
        edges = tuple((int(a), int(b)) for a, b in edges)

        def fn(doc: Document) -> Document:
            seen = set()
            for a, b in edges:
                doc.index_of(a)
                doc.index_of(b)
                key = frozenset((a, b))
                if a == b or key in seen:
                    raise EditError(f"duplicate or self edge {doc.keypoint(a).name}-{doc.keypoint(b).name}")
                seen.add(key)
            return dataclasses.replace(doc, edges=edges)

        return fn

    def apply_default_edges(self, axis: Sequence[float]) -> int:
        """The default graph (upper polygon, lower polygon, verticals, split along ``axis``): 12 edges for 8
        keypoints. Returns the number of edges."""
        with self._lock:
            doc = self._doc
            if len(doc.keypoints) < 2:
                raise EditError(f"the default graph needs at least 2 keypoints, there are {len(doc.keypoints)}")
            ring = kps.ring_edges(doc.xyz(), np.asarray(axis, dtype=np.float64))
            uids = [k.uid for k in doc.keypoints]
            rev = self._apply(self._setting_edges((uids[a], uids[b]) for a, b in ring))
        if rev is not None:
            self._notify(rev)
        return len(ring)

    # -- symmetries ------------------------------------------------------------------------------------

    def add_symmetry(self, s: Symmetry) -> None:
        if not isinstance(s, Symmetry):
            raise EditError(f"expected a Symmetry, got {type(s).__name__}")

        def fn(doc: Document) -> Document:
            if s in doc.symmetries:
                raise EditError(f"that symmetry is already listed: {s.label()}")
            return dataclasses.replace(doc, symmetries=doc.symmetries + (s,))

        self._edit(fn)

    def remove_symmetry(self, index: int) -> None:
        def fn(doc: Document) -> Document:
            if not 0 <= index < len(doc.symmetries):
                raise EditError(f"no symmetry {index} (there are {len(doc.symmetries)})")
            return dataclasses.replace(doc, symmetries=doc.symmetries[:index] + doc.symmetries[index + 1:])

        self._edit(fn)

    def set_symmetries(self, symmetries: Sequence[Symmetry]) -> None:
        self._edit(lambda doc: dataclasses.replace(doc, symmetries=tuple(symmetries)))

    # -- object ----------------------------------------------------------------------------------------

    def set_object(self, *, name: str | None = None, obj_id: int | None | Literal["keep"] = "keep") -> None:
        def fn(doc: Document) -> Document:
            new = doc
            if name is not None:
                if not name.strip():
                    raise EditError("the object name must not be empty")
                new = dataclasses.replace(new, object_name=name.strip())
            if obj_id != "keep":
                if obj_id is not None and (isinstance(obj_id, bool) or int(obj_id) < 1):
                    raise EditError(f"a BOP object id must be an integer >= 1, got {obj_id!r}")
                new = dataclasses.replace(new, obj_id=None if obj_id is None else int(obj_id))
            return new

        self._edit(fn)

    # -- history ---------------------------------------------------------------------------------------

    def undo(self) -> bool:
        return self._history_step(self._undo, self._redo)

    def redo(self) -> bool:
        return self._history_step(self._redo, self._undo)

    def _history_step(self, source: list, target: list) -> bool:
        """Go back (undo) or forth (redo): the current document moves onto ``target``; False if ``source``
        is empty."""
        with self._lock:
            if not source:
                return False
            target.append(self._doc)
            self._doc = source.pop()
            self._coalesce = None
            rev = self._new_revision()
        self._notify(rev)
        return True

    def clear_history(self) -> None:
        """Forget undo and redo (after loading the file the session starts from)."""
        with self._lock:
            self._undo.clear()
            self._redo.clear()
            self._coalesce = None
            self._revision += 1
            rev = self._revision
        self._notify(rev)

    # -- files -----------------------------------------------------------------------------------------

    def to_data(self, mesh: kps.MeshRef, *, modified: _dt.datetime | None = None) -> dict[str, Any]:
        """The keypoint-set JSON of the current document (a dict), whether or not it is valid yet."""
        with self._lock:
            doc = self._doc
        D = doc.discrete_transforms()
        bop = sym.to_bop(D, doc.continuous())
        stamp = modified or kps.now()
        prov = doc.provenance
        return {
            "schema_version": kps.SCHEMA_VERSION,
            "object": {"name": doc.object_name, "obj_id": doc.obj_id},
            "mesh": mesh.model_dump(mode="json"),
            "keypoints": [
                {"name": k.name, "xyz": list(k.xyz), "face": k.face,
                 "barycentric": None if k.barycentric is None else list(k.barycentric)}
                for k in doc.keypoints
            ],
            "edges": [list(e) for e in doc.edge_indices()],
            "symmetries_discrete": bop.get("symmetries_discrete", []),
            "symmetries_continuous": bop.get("symmetries_continuous", []),
            "provenance": {"method": prov.method, "seed": prov.seed, "centre": prov.centre,
                           "num_samples": prov.num_samples, "created": self.created.isoformat(),
                           "modified": stamp.isoformat(), "kppaf_version": kps.__version__},
        }

    def to_keypoint_set(self, mesh: kps.MeshRef) -> kps.KeypointSet:
        """The validated keypoint set; raises ``KeypointSetError`` listing every problem."""
        ks, problems = kps.validate_data(self.to_data(mesh))
        if ks is None:
            raise kps.KeypointSetError(None, problems)
        return ks

    def load(self, ks: kps.KeypointSet | dict[str, Any]) -> None:
        """Replace the document with a keypoint set (a validated ``KeypointSet``, or the data of a draft
        that is well-formed but not yet valid, see :func:`kppaf_app.persist.load_draft`). One undo step."""
        data = ks.model_dump(mode="json") if isinstance(ks, kps.KeypointSet) else ks
        with self._lock:
            uids = [self._new_uid() for _ in data["keypoints"]]
            keypoints = tuple(
                Keypoint(uid, k["name"], _vec(k["xyz"], f"keypoints[{i}].xyz"), k.get("face"),
                         None if k.get("barycentric") is None else _vec(k["barycentric"], "barycentric"))
                for i, (uid, k) in enumerate(zip(uids, data["keypoints"]))
            )
            edges = tuple((uids[a], uids[b]) for a, b in data["edges"]
                          if 0 <= a < len(uids) and 0 <= b < len(uids))
            symmetries = tuple(Symmetry("matrix", matrix=tuple(float(v) for v in m))
                               for m in data.get("symmetries_discrete", []))
            symmetries += tuple(continuous_symmetry(c["axis"], c.get("offset", (0.0, 0.0, 0.0)))
                                for c in data.get("symmetries_continuous", []))
            symmetries = _regroup(symmetries)
            prov = data.get("provenance", {})
            created = prov.get("created")
            if created:
                self.created = _dt.datetime.fromisoformat(str(created).replace("Z", "+00:00"))
            doc = Document(keypoints=keypoints, edges=edges, symmetries=symmetries,
                           object_name=data["object"]["name"], obj_id=data["object"].get("obj_id"),
                           provenance=Provenance(prov.get("method", "manual"), prov.get("seed"), prov.get("centre"),
                                                 prov.get("num_samples")))
            rev = self._commit(doc)
            self._selected = None
        self._notify(rev)


def _regroup(symmetries: tuple[Symmetry, ...]) -> tuple[Symmetry, ...]:
    """Matrices read from a file that are exactly one n-fold axis (rotations by 2 pi k / n about one line,
    k = 1..n-1) are shown as that axis again, so a saved n-fold symmetry loads as it was made."""
    matrices = [s for s in symmetries if s.kind == "matrix"]
    others = [s for s in symmetries if s.kind != "matrix"]
    if not matrices:
        return symmetries
    remaining = list(matrices)
    grouped: list[Symmetry] = []
    while remaining:
        first = np.asarray(remaining[0].matrix).reshape(4, 4)
        R, t = first[:3, :3], first[:3, 3]
        angle = math.acos(max(-1.0, min(1.0, (np.trace(R) - 1) / 2)))
        w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        if angle < 1e-6:
            grouped.append(remaining.pop(0))
            continue
        if np.linalg.norm(w) < 1e-9:  # 180 deg: axis from R + I
            M = R + np.eye(3)
            w = M[:, int(np.argmax(np.linalg.norm(M, axis=0)))]
        axis = w / np.linalg.norm(w)
        # A point on the axis: solve (I - R) p = t in the least-squares sense (rank 2).
        p = np.linalg.lstsq(np.eye(3) - R, t, rcond=None)[0]
        n = round(2 * math.pi / angle)
        found = None
        if n >= 2 and abs(2 * math.pi / n - angle) < 1e-3:
            members = sym.n_fold(axis, n, p)
            idx = []
            for T in members:
                for j, s in enumerate(remaining):
                    if j not in idx and np.allclose(np.asarray(s.matrix).reshape(4, 4), T, atol=1e-4):
                        idx.append(j)
                        break
                else:
                    break
            if len(idx) == n - 1:
                found = idx
        if found is None:
            grouped.append(remaining.pop(0))
            continue
        grouped.append(Symmetry("discrete", tuple(float(v) for v in axis), tuple(float(v) for v in p), n))
        remaining = [s for j, s in enumerate(remaining) if j not in found]
    return tuple(grouped) + tuple(others)
