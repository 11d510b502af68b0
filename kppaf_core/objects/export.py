"""Export a keypoint set in the formats the field trains with.

- ``bop``: the object's ``models_info.json`` entry (diameter, bounds, symmetries), keyed by ``obj_id``.
- ``coco``: a COCO-keypoints category (keypoint names, 1-based skeleton).
- ``pvnet``: ``fps.txt`` (one keypoint per row, ``x y z`` in the model's units) and ``center.txt`` (the
  bounding-box centre PVNet appends as its extra keypoint).
- ``json``: the canonical keypoint-set file, re-serialised.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np

from kppaf_core.objects import keypoint_set as kps
from kppaf_core.atomic import atomic_write_text
from kppaf_core.objects.mesh import bbox_centre, bounds_info

Format = Literal["bop", "coco", "pvnet", "json"]
FORMATS: tuple[str, ...] = ("bop", "coco", "pvnet", "json")


def bop_models_info(ks: kps.KeypointSet, vertices_mm: np.ndarray, *, obj_id: int | None = None) -> dict[str, Any]:
    """``{"<obj_id>": {diameter, min_x, ..., size_z, [symmetries_discrete], [symmetries_continuous]}}``.

    ``obj_id`` defaults to the set's ``object.obj_id``; one of them must be given.
    """
    obj_id = obj_id if obj_id is not None else ks.object.obj_id
    if obj_id is None:
        raise ValueError("the BOP entry needs an object id: set object.obj_id in the keypoint set (kppaf fps "
                         "--obj-id N, or the authoring app's BOP object id) or give one (kppaf export --obj-id N)")
    entry: dict[str, Any] = bounds_info(vertices_mm)
    if ks.symmetries_discrete:
        entry["symmetries_discrete"] = [list(map(float, s)) for s in ks.symmetries_discrete]
    if ks.symmetries_continuous:
        entry["symmetries_continuous"] = [
            {"axis": list(map(float, s.axis)), "offset": list(map(float, s.offset))} for s in ks.symmetries_continuous
        ]
    return {str(obj_id): entry}


def coco_category(ks: kps.KeypointSet, *, category_id: int | None = None) -> dict[str, Any]:
    """A COCO-keypoints category: ``keypoints`` are the names, ``skeleton`` 1-based index pairs."""
    cid = category_id if category_id is not None else (ks.object.obj_id or 1)
    return {
        "supercategory": "object",
        "id": int(cid),
        "name": ks.object.name,
        "keypoints": ks.names(),
        "skeleton": [[int(a) + 1, int(b) + 1] for a, b in ks.edges],
    }


def edges_from_coco(category: dict[str, Any]) -> list[tuple[int, int]]:
    """0-based edges from a COCO category's 1-based ``skeleton``, checked against its ``keypoints``."""
    k = len(category["keypoints"])
    edges = []
    for i, pair in enumerate(category["skeleton"]):
        a, b = int(pair[0]), int(pair[1])
        if not (1 <= a <= k and 1 <= b <= k):
            raise ValueError(f"skeleton[{i}]: {pair} out of range for {k} keypoints (COCO indices are 1-based)")
        edges.append((a - 1, b - 1))
    return edges


def pvnet_files(ks: kps.KeypointSet, vertices_mm: np.ndarray, *, units: Literal["mm", "m"] = "mm") -> dict[str, str]:
    """PVNet's ``fps.txt`` (K rows) and ``center.txt`` (1 row), in ``units`` (PVNet uses the model's)."""
    scale = 1.0 if units == "mm" else 1e-3
    xyz = ks.xyz() * scale
    centre = bbox_centre(vertices_mm) * scale

    def rows(a: np.ndarray) -> str:
        return "".join(" ".join(f"{v:.9g}" for v in row) + "\n" for row in np.atleast_2d(a))

    return {"fps.txt": rows(xyz), "center.txt": rows(centre)}


def export(
    ks: kps.KeypointSet,
    fmt: Format,
    *,
    vertices_mm: np.ndarray | None = None,
    obj_id: int | None = None,
    units: Literal["mm", "m"] = "mm",
) -> dict[str, str]:
    """Export as ``{file name: text}``. ``bop`` and ``pvnet`` need the mesh's vertices (for bounds and
    centre)."""
    if fmt in ("bop", "pvnet") and vertices_mm is None:
        raise ValueError(f"the {fmt} export needs the mesh (vertices_mm)")
    if fmt == "bop":
        info = bop_models_info(ks, vertices_mm, obj_id=obj_id)
        return {"models_info.json": json.dumps(info, indent=2, allow_nan=False) + "\n"}
    if fmt == "coco":
        category = coco_category(ks, category_id=obj_id)
        return {"coco_category.json": json.dumps(category, indent=2, allow_nan=False) + "\n"}
    if fmt == "pvnet":
        return pvnet_files(ks, vertices_mm, units=units)
    if fmt == "json":
        return {"keypoints.json": kps.dumps(ks)}
    raise ValueError(f"format should be one of {FORMATS}, got {fmt!r}")


def write_export(files: dict[str, str], out: Path) -> list[Path]:
    """Write exported files: a single file to ``out`` itself, several into the folder ``out``."""
    out = Path(out)
    written = []
    if len(files) == 1 and not out.is_dir():
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, next(iter(files.values())))
        return [out]
    out.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        atomic_write_text(out / name, text)
        written.append(out / name)
    return written
