"""The keypoint-set file: which surface points of an object the network learns, how they are connected by
PAF edges, and which symmetries the object has.

A keypoint set is JSON, validated by the pydantic models below (``schema_version: 1``, frozen, unknown
fields rejected). Coordinates are millimetres in the object (model) frame. Symmetries are stored exactly as
BOP's ``models_info.json`` stores them (``symmetries_discrete``: 4x4 row-major, translation in mm, identity
not listed; ``symmetries_continuous``: ``{"axis", "offset"}``).

Saving is atomic and keeps the previous version: ``save`` writes a temporary file in the same folder,
copies the file it replaces to ``<name>.bak`` and renames the temporary file over the original, so a crash
leaves either the old or the new file, never half of one. Reading names the file and every problem with its
JSON path (``KeypointSetError``).

Drafts: an editor saves a set while it is still being made (fewer than ``MIN_KEYPOINTS`` keypoints, a graph
not yet connected). ``save_draft`` writes such data the same way (atomic, ``.bak`` kept) and returns what
keeps it from being valid; ``load_draft`` reads it back, refusing only files that are not even well-formed
(not JSON, wrong types, out-of-range values). ``load`` and ``kppaf validate`` still refuse a draft, naming
what is missing.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import shutil
from pathlib import Path
from typing import Annotated, Any, Literal, Mapping, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictInt, ValidationError, field_validator, model_validator
from pydantic_core import PydanticCustomError

from kppaf_core import __version__
from kppaf_core.atomic import atomic_open, atomic_write_text  # noqa: F401  (atomic_write_text re-exported)
from kppaf_core.config import MAX_COORD_MM, MAX_EDGES, MAX_KEYPOINTS

SCHEMA_VERSION = 1
MIN_KEYPOINTS = 4
_GRAPH_ERROR = "kppaf_graph"

Vec3 = tuple[float, float, float]
Coord = Annotated[float, Field(ge=-MAX_COORD_MM, le=MAX_COORD_MM, allow_inf_nan=False)]
"""A coordinate in mm, bounded (``config.MAX_COORD_MM``): 1e300 mm is no object's keypoint."""
Vec3mm = tuple[Coord, Coord, Coord]


class KeypointSetError(ValueError):
    """A keypoint-set file that cannot be read or is invalid; ``problems`` holds every problem found."""

    def __init__(self, path: Path | str | None, problems: Sequence[str]):
        self.path = None if path is None else Path(path)
        self.problems = list(problems)
        where = f"{self.path}: " if self.path is not None else ""
        if len(self.problems) == 1:
            super().__init__(f"{where}{self.problems[0]}")
        else:
            lines = "\n".join(f"  {p}" for p in self.problems)
            super().__init__(f"{where}{len(self.problems)} problems:\n{lines}")


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class ObjectInfo(_Frozen):
    """The object the keypoints belong to."""

    name: str = Field(min_length=1, description="Object name, e.g. '004_sugar_box'.")
    obj_id: int | None = Field(default=None, ge=1, description="BOP object id, if the object is in a BOP dataset.")


class MeshRef(_Frozen):
    """The mesh the keypoints were placed on."""

    file: str = Field(min_length=1, description="Mesh file name, relative to the keypoint-set file's folder.")
    sha256: str | None = Field(
        default=None, pattern=r"^[0-9a-f]{64}$", description="SHA-256 of the mesh file's bytes (lower-case hex)."
    )
    units: Literal["mm", "m"] = Field(
        default="mm", description="Units of the mesh file; keypoints are always stored in mm."
    )


class Keypoint(_Frozen):
    """One keypoint: a named point on the object surface."""

    name: str = Field(min_length=1)
    xyz: Vec3mm = Field(description="Position in the object frame, millimetres.")
    face: int | None = Field(default=None, ge=0, description="Index of the mesh face the point lies on.")
    barycentric: Vec3 | None = Field(
        default=None, description="Barycentric coordinates of the point in `face` (non-negative, sum 1)."
    )

    @field_validator("barycentric")
    @classmethod
    def _barycentric_is_convex(cls, value: Vec3 | None) -> Vec3 | None:
        if value is not None:
            if min(value) < -1e-6:
                raise ValueError(f"barycentric coordinates must be non-negative, got {list(value)}")
            if abs(sum(value) - 1.0) > 1e-6:
                raise ValueError(f"barycentric coordinates must sum to 1, got {sum(value):.6g}")
        return value

    @model_validator(mode="after")
    def _face_and_barycentric_together(self) -> "Keypoint":
        if (self.face is None) != (self.barycentric is None):
            raise ValueError("face and barycentric must be given together or not at all")
        return self


class ContinuousSymmetry(_Frozen):
    """A continuous rotational symmetry, as in BOP's ``symmetries_continuous``."""

    axis: Vec3 = Field(description="Rotation axis in the object frame (need not be unit length, must not be 0).")
    offset: Vec3mm = Field(default=(0.0, 0.0, 0.0), description="A point on the axis, millimetres.")

    @field_validator("axis")
    @classmethod
    def _axis_nonzero(cls, value: Vec3) -> Vec3:
        if float(np.linalg.norm(value)) < 1e-9:
            raise ValueError("axis must not be the zero vector")
        return value


class Provenance(_Frozen):
    """Where the keypoints came from."""

    method: Literal["manual", "fps"] = "manual"
    seed: int | None = Field(default=None, description="Surface-sampling seed (fps).")
    centre: Literal["bbox", "mean"] | None = Field(
        default=None, description="Centre FPS started from: bounding-box centre or vertex mean (fps)."
    )
    num_samples: int | None = Field(default=None, ge=1, description="Surface samples FPS chose from (fps).")
    created: _dt.datetime
    modified: _dt.datetime
    kppaf_version: str = __version__


class KeypointSet(_Frozen):
    """A keypoint set: keypoints, PAF edges and symmetries of one object (schema version 1)."""

    schema_version: Literal[1] = SCHEMA_VERSION
    object: ObjectInfo
    mesh: MeshRef
    keypoints: list[Keypoint] = Field(min_length=MIN_KEYPOINTS, max_length=MAX_KEYPOINTS)
    edges: list[tuple[StrictInt, StrictInt]] = Field(max_length=MAX_EDGES,
                                                     description="PAF edges as pairs of 0-based keypoint indices.")
    symmetries_discrete: list[list[float]] = Field(
        default_factory=list, description="Discrete symmetries: 4x4 matrices, row-major, 16 numbers, mm."
    )
    symmetries_continuous: list[ContinuousSymmetry] = Field(default_factory=list)
    provenance: Provenance

    @field_validator("symmetries_discrete")
    @classmethod
    def _discrete_are_rigid(cls, value: list[list[float]]) -> list[list[float]]:
        for i, flat in enumerate(value):
            if len(flat) != 16:
                raise ValueError(f"symmetries_discrete[{i}]: expected 16 numbers, got {len(flat)}")
            T = np.asarray(flat, dtype=np.float64).reshape(4, 4)
            R = T[:3, :3]
            if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
                raise ValueError(f"symmetries_discrete[{i}]: the 3x3 block is not a rotation")
            if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
                raise ValueError(f"symmetries_discrete[{i}]: last row must be 0 0 0 1")
        return value

    @model_validator(mode="after")
    def _graph_is_valid(self) -> "KeypointSet":
        problems = graph_problems([k.name for k in self.keypoints], self.edges)
        if problems:
            raise PydanticCustomError(_GRAPH_ERROR, "; ".join(p for p in problems))
        return self

    # Arrays for the core.
    def xyz(self) -> np.ndarray:
        """Keypoint positions, ``(K, 3) float64`` in mm, object frame."""
        return np.array([k.xyz for k in self.keypoints], dtype=np.float64).reshape(-1, 3)

    def edge_array(self) -> np.ndarray:
        """PAF edges, ``(E, 2) int64``."""
        return np.array(self.edges, dtype=np.int64).reshape(-1, 2)

    def names(self) -> list[str]:
        return [k.name for k in self.keypoints]

    def discrete_symmetries(self) -> np.ndarray:
        """Discrete symmetries, ``(N, 4, 4) float64`` (identity not included)."""
        return np.array(self.symmetries_discrete, dtype=np.float64).reshape(-1, 4, 4)

    def replace(self, **changes: Any) -> "KeypointSet":
        """A validated copy with some top-level fields changed (models are frozen)."""
        data = self.model_dump(mode="json")
        for key, value in changes.items():
            data[key] = value.model_dump(mode="json") if isinstance(value, BaseModel) else value
        return KeypointSet.model_validate(data)


def graph_problems(names: Sequence[Any], edges: Sequence[Any]) -> list[str]:
    """Problems of a keypoint graph, each prefixed with its JSON path.

    Checks unique names, at least ``MIN_KEYPOINTS`` keypoints, edge indices in range, no self-loops, no
    duplicate edges (``(a, b)`` and ``(b, a)`` are the same edge) and a connected graph. Works on raw,
    possibly malformed data so that ``validate_data`` can report graph problems next to format problems.
    """
    problems: list[str] = []
    k = len(names)
    seen_names: dict[str, int] = {}
    for i, name in enumerate(names):
        if isinstance(name, str):
            if name in seen_names:
                problems.append(f"keypoints[{i}].name: duplicate name {name!r} (also keypoints[{seen_names[name]}])")
            else:
                seen_names[name] = i
    if k < MIN_KEYPOINTS:
        problems.append(f"keypoints: at least {MIN_KEYPOINTS} keypoints are needed for PnP, got {k}")
    seen_edges: dict[tuple[int, int], int] = {}
    good_edges: list[tuple[int, int]] = []
    for e, edge in enumerate(edges):
        if not isinstance(edge, (list, tuple)) or len(edge) != 2:
            continue  # reported as a format problem
        ok = True
        for side, idx in enumerate(edge):
            if isinstance(idx, bool) or not isinstance(idx, int):
                ok = False  # reported as a format problem
            elif not 0 <= idx < k:
                problems.append(f"edges[{e}][{side}]: keypoint index {idx} out of range ({k} keypoints)")
                ok = False
        if not ok:
            continue
        a, b = int(edge[0]), int(edge[1])
        if a == b:
            problems.append(f"edges[{e}]: self-loop on keypoint {a}")
            continue
        key = (min(a, b), max(a, b))
        if key in seen_edges:
            problems.append(f"edges[{e}]: duplicate of edges[{seen_edges[key]}] ({a}-{b})")
            continue
        seen_edges[key] = e
        good_edges.append(key)
    if k >= 2:
        components = _components(k, good_edges)
        if len(components) > 1:
            parts = ", ".join("{" + ", ".join(map(str, c)) + "}" for c in components)
            problems.append(f"edges: the edge graph is not connected; {len(components)} components: {parts}")
    return problems


def _components(k: int, edges: Sequence[tuple[int, int]]) -> list[list[int]]:
    parent = list(range(k))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in edges:
        parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for i in range(k):
        groups.setdefault(find(i), []).append(i)
    return sorted(groups.values())


def json_path(loc: Sequence[int | str]) -> str:
    """``('edges', 3, 1)`` -> ``'edges[3][1]'``; ``('keypoints', 2, 'xyz')`` -> ``'keypoints[2].xyz'``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "(root)"


def validate_data(data: Any) -> tuple[KeypointSet | None, list[str]]:
    """Validate parsed JSON; return the keypoint set (or None) and every problem with its JSON path."""
    try:
        return KeypointSet.model_validate(data), []
    except ValidationError as err:
        problems = []
        for e in err.errors():
            if e["type"] == _GRAPH_ERROR:
                continue  # reported one by one below
            msg = e["msg"].removeprefix("Value error, ")
            path = json_path(e["loc"])
            # Field validators that already name their path (symmetries_discrete[2]: ...) keep it.
            problems.append(msg if msg.startswith(path + "[") else f"{path}: {msg}")
    if isinstance(data, dict):
        raw_kps = data.get("keypoints")
        raw_edges = data.get("edges")
        if isinstance(raw_kps, list) and isinstance(raw_edges, list):
            names = [kp.get("name") if isinstance(kp, dict) else None for kp in raw_kps]
            problems.extend(p for p in graph_problems(names, raw_edges) if not p.startswith("keypoints: at least"))
    return None, problems


def _parse(text: str, path: Path | str | None) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise KeypointSetError(path, [f"not valid JSON: {err.msg} at line {err.lineno} column {err.colno}"]) from None
    except RecursionError:
        raise KeypointSetError(path, ["JSON nested too deeply to be a keypoint set"]) from None


def _read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise KeypointSetError(path, ["file not found"]) from None
    except (OSError, UnicodeDecodeError) as err:
        raise KeypointSetError(path, [f"cannot read: {err}"]) from None


def loads(text: str, path: Path | str | None = None) -> KeypointSet:
    """Parse a keypoint set from JSON text; raise ``KeypointSetError`` listing every problem."""
    ks, problems = validate_data(_parse(text, path))
    if ks is None:
        raise KeypointSetError(path, problems)
    return ks


def load(path: Path | str) -> KeypointSet:
    """Read and validate a keypoint-set JSON file."""
    path = Path(path)
    return loads(_read(path), path)


class _Draft(KeypointSet):
    """The keypoint-set format without the checks an incomplete set cannot pass yet (at least 4 keypoints,
    a connected graph without duplicates); everything else (types, ranges, symmetries) is checked."""

    keypoints: list[Keypoint] = Field(min_length=0)

    @model_validator(mode="after")
    def _graph_is_valid(self) -> "_Draft":  # overrides the parent's check of the same name
        k = len(self.keypoints)
        for e, (a, b) in enumerate(self.edges):
            for side, idx in enumerate((a, b)):
                if not 0 <= idx < k:
                    raise ValueError(f"edges[{e}][{side}]: keypoint index {idx} out of range ({k} keypoints)")
        return self


def load_draft(path: Path | str) -> tuple[dict[str, Any], list[str]]:
    """A keypoint-set file that may still be incomplete (see ``save_draft``): its data (a dict) and the
    problems that keep it from being valid (empty when it is valid). Raises ``KeypointSetError`` naming the
    file when it is not even a well-formed draft (not JSON, wrong types, ...)."""
    path = Path(path)
    data = _parse(_read(path), path)
    ks, problems = validate_data(data)
    if ks is not None:
        return ks.model_dump(mode="json"), []
    try:
        draft = _Draft.model_validate(data)
    except ValidationError as err:
        # Report the full list (with JSON paths) as validation found it.
        raise KeypointSetError(path, problems or [str(err)]) from None
    return draft.model_dump(mode="json"), problems


def _dumps_data(data: Mapping[str, Any]) -> str:
    return json.dumps(data, indent=2, allow_nan=False) + "\n"


def dumps(ks: KeypointSet) -> str:
    return _dumps_data(ks.model_dump(mode="json"))


def backup_path(path: Path | str) -> Path:
    """Where ``save`` keeps the previous version of ``path``: ``<name>.bak`` beside it."""
    path = Path(path)
    return path.with_name(path.name + ".bak")


def save(ks: KeypointSet, path: Path | str, *, touch: bool = True, backup: bool = True) -> Path:
    """Save atomically; an existing file at ``path`` is kept as ``<name>.bak`` first (unless ``backup`` is
    False: an editor keeps the file as it was before its first write, not the previous autosave).

    With ``touch`` the provenance's modified time is set to now. Returns the path written.
    """
    path = Path(path)
    if touch:
        ks = ks.replace(provenance=ks.provenance.model_copy(update={"modified": now()}))
    _replace_keeping_backup(path, dumps(ks), backup=backup)
    return path


def save_draft(data: Mapping[str, Any], path: Path | str, *, backup: bool = True) -> tuple[Path, list[str]]:
    """Save keypoint-set data that may not be valid yet (an editor's autosave), as ``save`` saves: atomic,
    the previous file kept as ``<name>.bak``.

    A valid set is written by ``save`` (its ``modified`` time as given); anything else is written as it is,
    to be completed later (``load_draft`` reads it back). Returns the path and the problems that keep the
    data from being a valid set (empty when it is valid).
    """
    path = Path(path)
    ks, problems = validate_data(data)
    if ks is not None:
        return save(ks, path, touch=False, backup=backup), []
    _replace_keeping_backup(path, _dumps_data(data), backup=backup)
    return path, problems


def _replace_keeping_backup(path: Path, text: str, *, backup: bool = True) -> None:
    """Write ``text`` to ``path`` atomically, the file it replaces kept as ``<name>.bak`` first."""
    if backup and path.exists():
        # The backup too is written atomically: never half a backup.
        with atomic_open(backup_path(path), "wb") as f, open(path, "rb") as old:
            shutil.copyfileobj(old, f)
    atomic_write_text(path, text)


def now() -> _dt.datetime:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0)


def sha256_file(path: Path | str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def json_schema() -> dict[str, Any]:
    """The JSON Schema of the keypoint-set file (written to ``keypoint_sets/schema.json``)."""
    schema = KeypointSet.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "https://kppaf.dev/schema/keypoint_set/v1.json"
    return schema


def schema_text() -> str:
    return json.dumps(json_schema(), indent=2, sort_keys=True, allow_nan=False) + "\n"


def ring_edges(xyz_mm: np.ndarray, axis: np.ndarray) -> list[tuple[int, int]]:
    """The paper's default PAF graph fitted to keypoints: an upper and a lower polygon joined by verticals.

    Points are split in two halves along ``axis`` (the lower half gets ``K // 2``), each half is ordered by
    its angle about the axis and closed into a polygon, and each lower point is joined to the upper point at
    the matching angle. For 8 keypoints that is 4 + 4 + 4 = 12 edges; the graph is always connected.

    Args:
        xyz_mm: ``(K, 3)`` keypoints, K >= 2.
        axis: ``(3,)`` split direction, e.g. the mesh's principal axis.

    >>> xyz = [[x, y, z] for z in (-1, 1) for x, y in ((1, 0), (0, 1), (-1, 0), (0, -1))]
    >>> len(ring_edges(np.array(xyz, float), np.array([0.0, 0.0, 1.0])))
    12
    """
    xyz_mm = np.asarray(xyz_mm, dtype=np.float64)
    axis = np.asarray(axis, dtype=np.float64).reshape(3)
    if xyz_mm.ndim != 2 or xyz_mm.shape[1] != 3 or len(xyz_mm) < 2:
        raise ValueError(f"xyz_mm should be (K, 3) with K >= 2, got {xyz_mm.shape}")
    norm = np.linalg.norm(axis)
    if norm < 1e-12:
        raise ValueError("axis must not be the zero vector")
    axis = axis / norm
    k = len(xyz_mm)
    height = xyz_mm @ axis
    order = np.argsort(height, kind="stable")
    lower, upper = order[: k // 2], order[k // 2 :]
    # An orthonormal basis of the plane perpendicular to the axis, to measure angles in.
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)

    def by_angle(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = xyz_mm[idx] - xyz_mm[idx].mean(axis=0)
        ang = np.arctan2(p @ v, p @ u)
        o = np.argsort(ang, kind="stable")
        return idx[o], ang[o]

    lower, ang_lo = by_angle(lower)
    upper, ang_up = by_angle(upper)
    edges: list[tuple[int, int]] = []
    for ring in (upper, lower):
        n = len(ring)
        if n == 2:
            edges.append((int(ring[0]), int(ring[1])))
        elif n > 2:
            edges.extend((int(ring[i]), int(ring[(i + 1) % n])) for i in range(n))
    # Verticals: each lower point to the upper point nearest in angle, each upper point used at most once.
    diff = np.abs(np.angle(np.exp(1j * (ang_lo[:, None] - ang_up[None, :]))))  # (n_lo, n_up)
    used: set[int] = set()
    for i in np.argsort(diff.min(axis=1), kind="stable"):
        for j in np.argsort(diff[i], kind="stable"):
            if int(j) not in used:
                used.add(int(j))
                edges.append((int(lower[i]), int(upper[j])))
                break
    return edges


def principal_axis(pts: np.ndarray) -> np.ndarray:
    """Direction of largest variance of ``(N, 3)`` points, ``(3,)`` unit vector with a non-negative largest
    component (so the result does not flip between runs)."""
    pts = np.asarray(pts, dtype=np.float64)
    centred = pts - pts.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)  # ascending eigenvalues
    axis = vecs[:, -1]
    return axis if axis[np.argmax(np.abs(axis))] >= 0 else -axis
