"""A small evaluation folder as `kppaf eval --edges` writes it (edges.json, results.json with the
per-keypoint ``diagnostics``), for the shipped sugar-box set: the authoring app's evaluation view reads it."""

from __future__ import annotations

import json
from pathlib import Path

from kppaf_core.objects import keypoint_set as kps

SUGAR = Path(__file__).resolve().parent.parent / "keypoint_sets" / "ycbv" / "004_sugar_box.json"
# The sugar box's edges as the 3,200-step model had them (README): 1, 3, 5, 7 dead; edge 11 never scored.
SUPPORT = (0.3, -0.01, 0.28, 0.0, 0.31, 0.01, 0.26, 0.0, 0.33, 0.25, 0.29, None)
KEYPOINT_ERR_PX = (2.0, 3.5, None, 30.0, 4.0, 9.0, 2.5, 18.0)


def write_evaluation(folder: Path, *, diagnostics: bool = True, obj_id: int = 3) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    ks = kps.load(SUGAR)
    edges = {"dataset": "d", "split": "test", "min_visib": 0.5, "objects": [
        {"obj_id": obj_id, "instances": 40,
         "edges": [{"edge": list(e), "names": [ks.keypoints[e[0]].name, ks.keypoints[e[1]].name],
                    "median_support": s} for e, s in zip(ks.edges, SUPPORT)],
         "dead": [1, 3, 5, 7]}]}
    (folder / "edges.json").write_text(json.dumps(edges))
    results = {"dataset": "d", "split": "test", "tables": {}, "instances": []}
    if diagnostics:
        results["diagnostics"] = {str(obj_id): {
            "median_depth_ratio": 1.02, "median_lateral_mm": 4.0, "median_rotation_deg": 3.5,
            "keypoint_median_err_px": list(KEYPOINT_ERR_PX), "n_instances": 40}}
    (folder / "results.json").write_text(json.dumps(results))
    return folder
