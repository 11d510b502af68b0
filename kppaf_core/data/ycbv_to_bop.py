"""A BOP copy of an original-layout YCB-Video root, for bop_toolkit and the other BOP tools.

Written (``BopDataset`` reads it back)::

    out/README.md                                   what this is, and the model frame (see below)
    out/camera.json                                 the first frame's K and size, depth_scale
    out/models/obj_{class:06d}.ply                  the class's mesh in mm (classes with a mesh file)
    out/models/models_info.json                     diameter, min_x/y/z, size_x/y/z (mm); no symmetries
    out/<split>/<video:06d>/rgb/<frame:06d>.png     the -color.png, byte for byte
    out/<split>/<video:06d>/depth/<frame:06d>.png   the -depth.png, byte for byte (depth_scale 1000 / factor_depth)
    out/<split>/<video:06d>/mask_visib/<frame>_<gt>.png   (label == class) x 255
    out/<split>/<video:06d>/mask/<frame>_<gt>.png   the full silhouette rendered from the mesh (with a mesh)
    out/<split>/<video:06d>/scene_gt.json, scene_camera.json, scene_gt_info.json

``<split>`` is the image set's name, or ``data`` for every frame under ``data/``; scene id = video, image id =
frame number, obj_id = the 1-based class index. The model frame is KEPT: the models and poses are those of the
original YCB-Video release (converted to mm), NOT those of BOP's own ``ycbv`` (whose models are centred on their
bounding box). ``models_info.json`` says so in a ``model_frame`` entry of each object, and README.md in words.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from kppaf_core.atomic import atomic_write_text
from kppaf_core.data.bop import DatasetError, image_size, mask_bbox, read_image
from kppaf_core.data.ycbv import ALL_FRAMES, MODEL_FRAME_WARNING, YcbVideoDataset

__all__ = ["MODEL_FRAME_NOTE", "write_bop_copy"]

_LOG = logging.getLogger(__name__)

MODEL_FRAME_NOTE = ("original YCB-Video model frame (as the release's models/<class>/ and -meta.mat poses), "
                    "converted to mm; NOT BOP ycbv's frame (centred on the bounding box)")


def _json(path: Path, data: Any) -> None:
    atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def write_bop_copy(dataset: YcbVideoDataset, out: str | os.PathLike[str], *, split: str | None = None,
                   full_masks: bool = True) -> dict[str, Any]:
    """Write a BOP copy of ``dataset`` (its image set ``split``, or every frame) into the new folder ``out``.

    Args:
        dataset: the YCB-Video root.
        out: a folder that does not exist yet, or an empty one.
        split: an image set name (``image_sets/NAME.txt``); None or ``data``: every frame under ``data/``.
        full_masks: also render each instance's full silhouette (``mask/``, ``px_count_all``, ``bbox_obj``,
            ``visib_fract``) from its mesh; classes without a mesh (``points.xyz`` only) get none.

    Returns:
        ``{"split": name, "frames": n, "instances": n, "obj_ids": [...]}``.

    Raises:
        DatasetError: ``out`` holds files; a frame without colour or depth image or label; the errors of the
            YCB-Video reader (naming file and field).
    """
    import cv2

    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise DatasetError(f"{out}: not empty: give a new folder for the BOP copy")
    name = ALL_FRAMES if split is None else split.removesuffix(".txt")
    frames = list(dataset.frames(name))
    if not frames:
        raise DatasetError(f"{dataset.root}: no frame in {name!r}")
    obj_ids = sorted({i.obj_id for f in frames for i in f.instances})

    # Models: in mm, in the release's frame. Points-only classes get no PLY (BOP needs a mesh).
    from kppaf_core.objects.mesh import bounds_info

    models_dir = out / "models"
    models_dir.mkdir(parents=True, exist_ok=True)
    meshes, infos = {}, {}
    for oid in obj_ids:
        try:
            mesh = dataset.load_model_mm(oid)
        except DatasetError as e:
            _LOG.warning("class %d: no model written (%s)", oid, e)
            continue
        info = bounds_info(np.asarray(mesh.vertices))
        info["model_frame"] = MODEL_FRAME_NOTE
        infos[str(oid)] = info
        if len(mesh.faces):
            meshes[oid] = mesh
            mesh.export(models_dir / f"obj_{oid:06d}.ply")
        else:
            _LOG.warning("class %d: points only (%s): no obj_%06d.ply", oid, dataset.model_path(oid), oid)
    _json(models_dir / "models_info.json", infos)

    render_models = {}
    if full_masks:
        from kppaf_core.data.render import RenderModel

        render_models = {oid: RenderModel.from_mesh(m) for oid, m in meshes.items()}

    tables: dict[int, dict[str, dict]] = {}
    hw0 = None
    n_inst = 0
    for frame in frames:
        where = f"video {frame.scene_id} frame {frame.im_id}"
        if frame.rgb_path is None or frame.depth_path is None:
            raise DatasetError(f"{dataset.root}: {where}: no -color.png or -depth.png")
        scene = out / name / f"{frame.scene_id:06d}"
        for sub in ("rgb", "depth", "mask_visib", "mask"):
            (scene / sub).mkdir(parents=True, exist_ok=True)
        stem = f"{frame.im_id:06d}"
        shutil.copyfile(frame.rgb_path, scene / "rgb" / f"{stem}.png")
        shutil.copyfile(frame.depth_path, scene / "depth" / f"{stem}.png")
        frame.load_depth_mm()  # checks the depth image's size against the colour image's
        label_path = frame.instances[0].mask_visib_path if frame.instances else None
        label = None
        if frame.instances:
            if label_path is None:
                raise DatasetError(f"{dataset.root}: {where}: no -label.png")
            label = read_image(label_path)
        w, h = image_size(frame.rgb_path)
        hw = (h, w)
        hw0 = hw0 or (hw, frame.K, frame.depth_scale)
        t = tables.setdefault(frame.scene_id, {"scene_gt": {}, "scene_camera": {}, "scene_gt_info": {}})
        key = str(frame.im_id)
        t["scene_camera"][key] = {"cam_K": frame.K.ravel().tolist(), "depth_scale": frame.depth_scale}
        gts, gt_infos = [], []
        for inst in frame.instances:
            gts.append({"cam_R_m2c": inst.R_cam_obj.ravel().tolist(), "cam_t_m2c": inst.t_cam_obj_mm.tolist(),
                        "obj_id": inst.obj_id})
            visib = label == inst.mask_label
            cv2.imwrite(str(scene / "mask_visib" / f"{stem}_{inst.gt_id:06d}.png"), visib.astype(np.uint8) * 255)
            info: dict[str, Any] = {"bbox_visib": mask_bbox(visib), "px_count_visib": int(visib.sum())}
            if inst.obj_id in render_models:
                from kppaf_core.data.render import render

                full = render([(render_models[inst.obj_id], inst.R_cam_obj, inst.t_cam_obj_mm)], frame.K, hw).masks[0]
                cv2.imwrite(str(scene / "mask" / f"{stem}_{inst.gt_id:06d}.png"), full.astype(np.uint8) * 255)
                n_all = int(full.sum())
                info.update(bbox_obj=mask_bbox(full), px_count_all=n_all,
                            px_count_valid=n_all,
                            # label.png and the rendered silhouette differ on a few edge pixels: at most 1
                            visib_fract=min(1.0, float(visib.sum() / n_all)) if n_all else 0.0)
            gt_infos.append(info)
            n_inst += 1
        t["scene_gt"][key] = gts
        t["scene_gt_info"][key] = gt_infos
    for scene_id, t in tables.items():
        for table, data in t.items():
            _json(out / name / f"{scene_id:06d}" / f"{table}.json", data)
    (hh, ww), K, scale = hw0
    _json(out / "camera.json", {"cx": K[0, 2], "cy": K[1, 2], "fx": K[0, 0], "fy": K[1, 1], "width": ww,
                                "height": hh, "depth_scale": scale})
    atomic_write_text(out / "README.md", (
        f"# BOP copy of {dataset.root}\n\n"
        f"Written by `kppaf dataset {dataset.root} --to-bop {out}`: split `{name}` ({len(frames)} frames, "
        f"{n_inst} instances), objects {obj_ids} (obj_id = the 1-based YCB-Video class index).\n\n"
        "Model frame: the ORIGINAL YCB-Video model frame, kept: models/obj_NNNNNN.ply are the release's "
        "models/<class>/ meshes converted from metres to mm, and scene_gt.json holds the release's poses "
        "(translations in mm). These are NOT the models of BOP's own ycbv dataset, which are centred on their "
        f"bounding box: {MODEL_FRAME_WARNING}.\n\n"
        "Depth images are the release's, byte for byte: depth in mm = png value x depth_scale "
        "(scene_camera.json). mask_visib/ comes from -label.png; mask/ (full silhouettes), bbox_obj, "
        "px_count_all and visib_fract are rendered from the meshes, where a class has one.\n"))
    return {"split": name, "frames": len(frames), "instances": n_inst, "obj_ids": obj_ids}
