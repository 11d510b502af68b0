"""An evaluation of a model trained on the set being edited, read for the authoring app (no viser).

From an evaluation folder (``kppaf eval --out DIR``):

- ``edges.json`` (``kppaf eval --edges``): per object, each edge's median PAF support along its
  ground-truth segment (``evaluation/edges.EdgeSupport.to_dict``);
- ``results.json``: its ``diagnostics``, per object id (as a string), ``keypoint_median_err_px``: the
  median 2D error of each keypoint, pixels (null where never measured), and ``n_instances``.

Either file may be missing (an evaluation without ``--edges`` has no edges.json; one written before the
per-keypoint errors existed has no ``diagnostics``): what is there is shown, what is not is said. A file
that is there but malformed is an error naming the file and the field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from kppaf_core.evaluation.edges import DEAD_EDGE

__all__ = ["Evaluation", "EvaluationError", "load_evaluation", "DEAD_EDGE"]


class EvaluationError(ValueError):
    """A malformed evaluation file; the message names the file and the field."""


@dataclass(frozen=True)
class Evaluation:
    """One object's figures from an evaluation folder.

    edge_support: {(a, b): median support or None} from edges.json (empty without one).
    keypoint_err_px: one median 2D error (px) or None per keypoint, or None without per-keypoint errors.
    notes: what is missing, in words.
    """

    folder: Path
    obj_id: int | None
    edge_support: dict[tuple[int, int], float | None] = field(default_factory=dict)
    edge_instances: int | None = None
    keypoint_err_px: tuple[float | None, ...] | None = None
    keypoint_instances: int | None = None
    notes: tuple[str, ...] = ()

    def support(self, a: int, b: int) -> float | None:
        """An edge's median support, either direction; None when not evaluated."""
        if (a, b) in self.edge_support:
            return self.edge_support[(a, b)]
        return self.edge_support.get((b, a))

    def evaluated(self, a: int, b: int) -> bool:
        return (a, b) in self.edge_support or (b, a) in self.edge_support


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as err:
        raise EvaluationError(f"{path}: cannot be read ({err.strerror or err})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise EvaluationError(f"{path}: not valid JSON: {err.msg} at line {err.lineno}") from None


def _number(x: Any, where: str) -> float | None:
    if x is None:
        return None
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise EvaluationError(f"{where}: expected a number or null, got {x!r}")
    return float(x)


def _pick_object(ids: list[int], obj_id: int | None, path: Path) -> tuple[int | None, str | None]:
    """Which object of a file to show: the set's obj_id, else the only one."""
    if obj_id is not None:
        return (obj_id, None) if obj_id in ids else (None, f"{path.name} has no object {obj_id} "
                                                          f"(it has {ids or 'none'})")
    if len(ids) == 1:
        return ids[0], f"the set has no BOP object id; {path.name} shows object {ids[0]}"
    return None, f"the set has no BOP object id and {path.name} has objects {ids}: set the id (File tab)"


def _edges_file(path: Path, obj_id: int | None, n_keypoints: int
                ) -> tuple[dict[tuple[int, int], float | None], int | None, int | None, list[str]]:
    doc = _read_json(path)
    objs = doc.get("objects") if isinstance(doc, dict) else None
    if not isinstance(objs, list):
        raise EvaluationError(f"{path}: objects: expected a list (the file kppaf eval --edges writes)")
    by_id: dict[int, dict] = {}
    for i, o in enumerate(objs):
        if not isinstance(o, dict) or isinstance(o.get("obj_id"), bool) or not isinstance(o.get("obj_id"), int):
            raise EvaluationError(f"{path}: objects[{i}].obj_id: expected an integer")
        by_id[o["obj_id"]] = o
    chosen, note = _pick_object(sorted(by_id), obj_id, path)
    notes = [note] if note else []
    if chosen is None:
        return {}, None, None, notes
    o = by_id[chosen]
    edges = o.get("edges")
    if not isinstance(edges, list):
        raise EvaluationError(f"{path}: objects[obj_id {chosen}].edges: expected a list")
    out: dict[tuple[int, int], float | None] = {}
    for j, e in enumerate(edges):
        where = f"{path}: objects[obj_id {chosen}].edges[{j}]"
        pair = e.get("edge") if isinstance(e, dict) else None
        if (not isinstance(pair, list) or len(pair) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in pair)):
            raise EvaluationError(f"{where}.edge: expected two keypoint indices")
        if not all(0 <= v < n_keypoints for v in pair):
            notes.append(f"{path.name}: edge {pair} names a keypoint the set does not have (skipped)")
            continue
        out[(pair[0], pair[1])] = _number(e.get("median_support"), f"{where}.median_support")
    instances = o.get("instances")
    return out, chosen, instances if isinstance(instances, int) else None, notes


def _results_file(path: Path, obj_id: int | None, n_keypoints: int
                  ) -> tuple[tuple[float | None, ...] | None, int | None, int | None, list[str]]:
    doc = _read_json(path)
    if not isinstance(doc, dict):
        raise EvaluationError(f"{path}: expected a JSON object (the results.json kppaf eval writes)")
    diag = doc.get("diagnostics")
    if diag is None:
        return None, None, None, [f"{path.name} has no per-keypoint errors (no 'diagnostics': an evaluation "
                                  "made before kppaf eval wrote them); the edges are still shown"]
    if not isinstance(diag, dict):
        raise EvaluationError(f"{path}: diagnostics: expected an object keyed by object id")
    try:
        ids = sorted(int(k) for k in diag)
    except ValueError:
        raise EvaluationError(f"{path}: diagnostics: keys must be object ids, got {sorted(diag)}") from None
    chosen, note = _pick_object(ids, obj_id, path)
    notes = [note] if note else []
    if chosen is None:
        return None, None, None, notes
    entry = diag[str(chosen)]
    where = f"{path}: diagnostics.{chosen}"
    if not isinstance(entry, dict):
        raise EvaluationError(f"{where}: expected an object")
    errs = entry.get("keypoint_median_err_px")
    if not isinstance(errs, list):
        raise EvaluationError(f"{where}.keypoint_median_err_px: expected a list, one number or null per keypoint")
    values = tuple(_number(v, f"{where}.keypoint_median_err_px[{i}]") for i, v in enumerate(errs))
    if len(values) != n_keypoints:
        notes.append(f"{path.name}: {len(values)} keypoint errors for a set of {n_keypoints} keypoints: the set "
                     "has changed since the evaluation; errors are shown by index")
        values = (values + (None,) * n_keypoints)[:n_keypoints]
    n = entry.get("n_instances")
    return values, chosen, n if isinstance(n, int) and not isinstance(n, bool) else None, notes


def load_evaluation(folder: Path | str, *, obj_id: int | None, n_keypoints: int) -> Evaluation:
    """Read ``edges.json`` and ``results.json`` of an evaluation folder (a path to either file also works)
    for the object ``obj_id`` (None: the only object there). Raises EvaluationError naming the file and
    field of a malformed file, or when neither file is there."""
    folder = Path(folder).expanduser()
    if folder.is_file():
        folder = folder.parent
    if not folder.is_dir():
        raise EvaluationError(f"{folder}: no such evaluation folder")
    edges_path, results_path = folder / "edges.json", folder / "results.json"
    if not edges_path.is_file() and not results_path.is_file():
        raise EvaluationError(f"{folder}: has neither edges.json (kppaf eval --edges) nor results.json (kppaf eval)")
    notes: list[str] = []
    support, e_id, e_n = {}, None, None
    if edges_path.is_file():
        support, e_id, e_n, more = _edges_file(edges_path, obj_id, n_keypoints)
        notes += more
    else:
        notes.append(f"{folder.name} has no edges.json (run kppaf eval with --edges): edges are not coloured")
    errs, r_id, r_n = None, None, None
    if results_path.is_file():
        errs, r_id, r_n, more = _results_file(results_path, obj_id, n_keypoints)
        notes += more
    else:
        notes.append(f"{folder.name} has no results.json: no per-keypoint errors")
    return Evaluation(folder=folder, obj_id=e_id if e_id is not None else r_id, edge_support=support,
                      edge_instances=e_n, keypoint_err_px=errs, keypoint_instances=r_n, notes=tuple(notes))
