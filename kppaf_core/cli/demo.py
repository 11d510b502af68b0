"""The demo run (``kppaf demo``): a held-out synthetic test set, the shipped models, the table and overlays.

Also ``python -m kppaf_core.cli.demo OUT_DIR``, which writes the procedural demo meshes
(``kppaf_core.data.demo_objects``) and, with ``--keypoint-sets``, their keypoint sets.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from kppaf_core.config import SynthConfig
from kppaf_core.data.demo_objects import build_demo_meshes, default_root, demo_names, write_demo_keypoint_sets


DEMO_TEST_SEED = 1000  # the shipped models were trained on seed 0: these frames were never seen
DEMO_TEST_FRAMES = 36
"""``kppaf demo``'s default: a few minutes on 2 cores."""
README_TABLE_FRAMES = 150
"""The frames of the README's table of the demo models (``kppaf demo --no-serve --frames 150``). Frame i of the
test set depends only on (seed, i), so the default demo's frames are the first of these."""
DEMO_MIN_VISIB = 0.1
"""The demo scores the instances at least this visible: BOP 2019's rule for test targets (the synthetic sets'
test_targets_bop19.json follow it); less visible ones are neither scored nor matched."""


def demo_model_path(name: str, root: Path | None = None) -> Path:
    """The shipped demo model (a kppaf checkpoint) of a demo object."""
    if name not in demo_names():
        raise ValueError(f"unknown demo object {name!r}; expected one of {', '.join(demo_names())}")
    return (Path(root) if root is not None else default_root()) / "demo_models" / f"{name}.pt"


def demo_synth_config() -> SynthConfig:
    """The synthetic-data settings of the demo's test set (the defaults; its seed keeps it held out)."""
    return SynthConfig()


def readme_comparison(frames: int) -> str:
    """Which README table the demo's numbers compare with, for a run on ``frames`` test frames."""
    table = "the README's table of the demo models (section 'Synthetic data and the demo models')"
    if frames == README_TABLE_FRAMES:
        return f"Made as {table} was (kppaf demo --no-serve --frames {frames}): compare with that table."
    return (f"These are {frames} test frames; {table} is of {README_TABLE_FRAMES}, so the numbers differ. To compare "
            f"with it: kppaf demo --no-serve --frames {README_TABLE_FRAMES} (the frames rendered here are reused).")


def build_demo_test_set(out_dir: Path, *, frames: int = DEMO_TEST_FRAMES, progress: bool = False):
    """Render (or complete) the demo's held-out test set: all three demo objects, seed ``DEMO_TEST_SEED``
    (the demo models were trained on seed 0), ``frames`` frames over its train and test splits."""
    from kppaf_core.data.synth import synthesize

    root = default_root()
    sets = [root / f"{name}.json" for name in demo_names()]
    return synthesize(sets, out_dir, frames=frames, seed=DEMO_TEST_SEED, cfg=demo_synth_config(), progress=progress)


def run_demo(out_dir: Path, *, frames: int = DEMO_TEST_FRAMES, overlays: int = 8, device: str = "cpu",
             progress: bool = False, min_visib: float = DEMO_MIN_VISIB) -> dict:
    """Build the test set if absent, evaluate every shipped demo model on it and write overlay images.

    Scores the instances at least ``min_visib`` visible (``evaluate.score_frame``). ``progress``: progress
    bars on standard error, for the rendering and for each model's evaluation (frames/s, time left).

    Returns ``{"table": {obj_id: {ADD, ADD-S, 2D, n}}, "names": {obj_id: name}, "overlays": [paths],
    "dataset": path, "left_out": {obj_id: annotated instances less visible than min_visib}, "frames": the
    number scored}``: the test set's first ``frames`` frames (``synth.frame_location`` 0 .. frames - 1).
    """
    import cv2

    from kppaf_core.learning import checkpoint as ckpt
    from kppaf_core.data.bop import BopDataset
    from kppaf_core.evaluation.evaluate import evaluate_frames
    from kppaf_core.objects.mesh import load_mesh
    from kppaf_core.evaluation.overlay import prediction_overlay
    from kppaf_core.inference.predict import Predictor
    from kppaf_core.data.synth import frame_location

    out_dir = Path(out_dir)
    dataset_dir = out_dir / "dataset"
    build_demo_test_set(dataset_dir, frames=frames, progress=progress)
    ds = BopDataset(dataset_dir)
    # Every frame of this dataset is held out (a seed the demo models never saw): both of its splits count.
    # Only the first ``frames`` are scored, also when an earlier run left more in the folder.
    wanted = {frame_location(i, demo_synth_config()) for i in range(frames)}
    all_frames = [f for split in ds.splits() for f in ds.frames(split) if (f.split, f.scene_id, f.im_id) in wanted]
    table, names, written, left_out = {}, {}, [], {}
    overlay_dir = out_dir / "overlays"
    overlay_dir.mkdir(parents=True, exist_ok=True)
    for n, name in enumerate(demo_names(), 1):
        path = demo_model_path(name)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: the shipped demo model is missing (see the README for how it is made)")
        predictor = Predictor.from_checkpoint(path, device=device)
        obj = predictor.objects[0]
        names[obj.obj_id] = ckpt.load(path).keypoint_sets[0].object.name
        frames_obj = [f for f in all_frames if any(i.obj_id == obj.obj_id for i in f.instances)]
        result = evaluate_frames(predictor, frames_obj, ds, min_visib=min_visib,
                                 progress=progress and f"{names[obj.obj_id]} (model {n}/{len(demo_names())})")
        table[obj.obj_id] = result.table()[str(obj.obj_id)]
        annotated = sum(i.obj_id == obj.obj_id for f in frames_obj for i in f.instances)
        left_out[obj.obj_id] = annotated - len(result.scores)
        vertices = {obj.obj_id: load_mesh(ds.model_path(obj.obj_id), "mm").vertices_mm}
        for frame in frames_obj[:overlays]:
            rgb = frame.load_rgb()
            hm, pf, A, _ = predictor.network(rgb)
            pred = predictor(rgb, frame.K)
            img = prediction_overlay(rgb, frame.K, pred.instances, predictor.objects, heatmaps=hm, A_in_img=A,
                                     stride=predictor.decode_cfg.peaks.stride,
                                     ground_truth=[g for g in frame.instances if g.obj_id == obj.obj_id],
                                     vertices_mm=vertices)
            # The split is in the name: train and test frames share scene and image ids.
            p = overlay_dir / f"{name}_{frame.split}_{frame.scene_id:06d}_{frame.im_id:06d}.png"
            cv2.imwrite(str(p), img[:, :, ::-1])
            written.append(p)
    return {"table": table, "names": names, "overlays": written, "dataset": dataset_dir, "left_out": left_out,
            "frames": len(all_frames)}


def _main(argv: Sequence[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m kppaf_core.cli.demo", description="Write kppaf's demo meshes (box, can, bowl)."
    )
    parser.add_argument(
        "out_dir", type=Path, nargs="?", default=default_root() / "meshes",
        help="output folder (default: the repository's keypoint_sets/meshes)",
    )
    parser.add_argument("--keypoint-sets", action="store_true",
                        help="also write the demo keypoint sets into the folder above OUT_DIR")
    args = parser.parse_args(argv)
    for name, path in build_demo_meshes(args.out_dir).items():
        print(f"{name}: {path}")
    if args.keypoint_sets:
        for name, path in write_demo_keypoint_sets(args.out_dir.parent).items():
            print(f"{name} keypoint set: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
