"""Scale and depth bias of estimated keypoints and poses: where a decoder or a network puts keypoints too
close to (or too far from) the object's centre, PnP explains the smaller object by a farther one.

``keypoint_scale_ratio``: predicted vs true distance of the keypoints from the object's projected centre (1
when unbiased; 0.92 means the keypoints come out contracted by 8 %). ``depth_ratio``: estimated vs true
distance of the object origin from the camera.
"""

from __future__ import annotations

import numpy as np


def keypoint_scale_ratio(uv_pred_px: np.ndarray, uv_true_px: np.ndarray, centre_px: np.ndarray) -> float:
    """How far the predicted keypoints lie from the object's projected centre, relative to the true ones.

    Args:
        uv_pred_px: ``(K, 2)`` predicted keypoints, NaN where missing.
        uv_true_px: ``(K, 2)`` their true projections.
        centre_px: ``(2,)`` the projected centre of the object (of its keypoints' 3D mean).

    Returns:
        ``sum_k |pred_k - c| / sum_k |true_k - c|`` over the keypoints predicted (NaN when none is).

    >>> c = np.zeros(2); t = np.array([[10.0, 0], [0, -20]]); p = 0.9 * t
    >>> round(keypoint_scale_ratio(p, t, c), 6)
    0.9
    """
    uv_pred_px = np.asarray(uv_pred_px, np.float64)
    uv_true_px = np.asarray(uv_true_px, np.float64)
    if uv_pred_px.shape != uv_true_px.shape or uv_pred_px.ndim != 2 or uv_pred_px.shape[1] != 2:
        raise ValueError(f"uv_pred_px and uv_true_px should both be (K, 2), got {uv_pred_px.shape} and "
                         f"{uv_true_px.shape}")
    ok = np.isfinite(uv_pred_px).all(axis=1) & np.isfinite(uv_true_px).all(axis=1)
    if not ok.any():
        return float("nan")
    c = np.asarray(centre_px, np.float64).reshape(2)
    den = np.linalg.norm(uv_true_px[ok] - c, axis=1).sum()
    return float(np.linalg.norm(uv_pred_px[ok] - c, axis=1).sum() / den) if den > 0 else float("nan")


def depth_ratio(t_est_mm: np.ndarray, t_gt_mm: np.ndarray) -> float:
    """Estimated over true distance of the object origin from the camera centre (1 when right; 1.38 is
    38 % too far)."""
    from kppaf_core.evaluation.metrics import depth_lateral

    t_gt_mm = np.asarray(t_gt_mm, np.float64).reshape(3)
    if not np.linalg.norm(t_gt_mm) > 0:
        raise ValueError(f"t_gt_mm should be away from the camera centre, got {t_gt_mm.tolist()}")
    return depth_lateral(t_est_mm, t_gt_mm)[0]


def nearest(candidates: list, uv_true_px: np.ndarray, *, max_px: float, min_shared: int = 1):
    """The candidate ``(K, 2)`` keypoint array nearest ``uv_true_px`` (``predict.keypoint_distance``: the mean
    over the keypoints both have, at least ``min_shared``), or None when none is within ``max_px``; its index
    too."""
    from kppaf_core.inference.predict import keypoint_distance

    best, best_d = None, np.inf
    for n, uv in enumerate(candidates):
        if (np.isfinite(uv).all(axis=1) & np.isfinite(uv_true_px).all(axis=1)).sum() < min_shared:
            continue
        d = keypoint_distance(uv, uv_true_px)
        if d < best_d:
            best, best_d = n, d
    return best if best_d <= max_px else None


def radial_bias(predictor, frames, *, max_error_px: float = 24.0, min_visib: float = 0.5,
                min_samples: int = 5, batch_size: int = 4, per_object: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """How far, on these frames, the decoded keypoints lie inside the true ones along the line from their
    instance's centre, in network-input pixels: the calibration ``DecodeConfig.keypoint_shift_px`` stores.

    Each ground-truth instance at least ``min_visib`` visible is matched to the predicted instance of its
    class whose keypoints are nearest; for each keypoint within ``max_error_px`` (input pixels) of its true
    projection (of the canonical pose for a symmetric set), the error's component along the unit vector from
    the instance's centre (the mean of its keypoints) to the keypoint. The predictor decodes without a
    shift and without the zoom pass.

    Returns:
        ``(sum K,)`` the median of those components, of each object's keypoints together (``per_object``:
        a few hundred samples; a keypoint's own median rests on a few dozen) or of each keypoint alone, 0
        where fewer than ``min_samples``; and ``(sum K,)`` how many each median is over.
    """
    import dataclasses

    from kppaf_core.geometry import apply_affine
    from kppaf_core.inference.predict import decode
    from kppaf_core.learning.dataset import channel_slices, frame_keypoints

    objects = predictor.objects
    cfg = dataclasses.replace(predictor.decode_cfg, keypoint_shift_px=(), zoom_px=0.0)
    slices = channel_slices(objects)
    samples: list[list[float]] = [[] for _ in range(sum(o.num_keypoints for o in objects))]
    frames = list(frames)
    for b in range(0, len(frames), batch_size):
        batch = frames[b : b + batch_size]
        for frame, (hm, pf, A, _) in zip(batch, predictor.networks([f.load_rgb() for f in batch])):
            found, _ = decode(hm, pf, objects, frame.K, A_in_img=A, input_hw=predictor.input_hw, cfg=cfg)
            for spec, (hs, _) in zip(objects, slices):
                uv_true, _, gt_ids = frame_keypoints(frame, spec)
                mine = [apply_affine(A, i.uv_px) for i in found if i.obj_id == spec.obj_id]
                for n, gid in enumerate(gt_ids):
                    inst = frame.instance(gid)
                    if inst.visib_fract is not None and inst.visib_fract < min_visib:
                        continue
                    t = apply_affine(A, uv_true[n])  # (K, 2) input pixels
                    m = nearest(mine, t, max_px=max_error_px, min_shared=2)
                    if m is None:
                        continue
                    best = mine[m]
                    ok = np.isfinite(best).all(axis=1)
                    c = best[ok].mean(axis=0)
                    for k in np.flatnonzero(ok):
                        r = best[k] - c
                        e = t[k] - best[k]
                        if np.linalg.norm(r) > 0 and np.linalg.norm(e) <= max_error_px:
                            samples[hs.start + k].append(float(e @ r / np.linalg.norm(r)))
    if per_object:
        for hs, _ in slices:
            pooled = [x for k in range(hs.start, hs.stop) for x in samples[k]]
            for k in range(hs.start, hs.stop):
                samples[k] = pooled
    counts = np.array([len(s) for s in samples])
    shift = np.array([float(np.median(s)) if len(s) >= min_samples else 0.0 for s in samples])
    return shift, counts


def calibrate_shifts(predictor, frames, *, grid_px: tuple[float, ...] = (-2, -1, 0, 1, 2, 3, 4, 5, 6),
                     min_visib: float = 0.5, batch_size: int = 4) -> tuple[np.ndarray, dict[int, dict]]:
    """Per object, the outward shift of its decoded keypoints (network-input pixels, one for all its keypoints)
    that makes its median depth ratio on these frames 1: the calibration ``DecodeConfig.keypoint_shift_px``
    stores, chosen on synthetic validation frames (never on the frames a result is reported on).

    The network runs once per frame; the decoder and PnP run again for each shift of ``grid_px``. Each
    ground-truth instance at least ``min_visib`` visible is matched to the posed instance of its class whose
    keypoints are nearest (within the object's projected size), and its depth ratio taken; between the two
    grid values whose medians bracket 1 the shift is interpolated linearly (the nearest grid value otherwise).

    Returns:
        ``(sum K,)`` the shifts (each object's repeated over its keypoints; 0 for an object posed on none of
        these frames) and, per obj_id, the grid's median depth ratios, the number of instances posed at each
        grid value, the number shown (at least ``min_visib`` visible) and the shift chosen.
    """
    import dataclasses

    from kppaf_core.geometry import project
    from kppaf_core.inference.predict import decode
    from kppaf_core.learning.dataset import channel_slices, frame_keypoints

    objects = predictor.objects
    n_kp = sum(o.num_keypoints for o in objects)
    base = dataclasses.replace(predictor.decode_cfg, zoom_px=0.0)
    ratios = {o.obj_id: [[] for _ in grid_px] for o in objects}
    shown = {o.obj_id: 0 for o in objects}
    frames = list(frames)
    for b in range(0, len(frames), batch_size):
        batch = frames[b : b + batch_size]
        for frame, (hm, pf, A, _) in zip(batch, predictor.networks([f.load_rgb() for f in batch])):
            truth = {}
            for spec in objects:
                uv_true, _, gt_ids = frame_keypoints(frame, spec)
                for n, gid in enumerate(gt_ids):
                    inst = frame.instance(gid)
                    if inst.visib_fract is None or inst.visib_fract >= min_visib:
                        c, _ = project(spec.xyz_mm.mean(0, keepdims=True), inst.R_cam_obj, inst.t_cam_obj_mm, frame.K)
                        size = float(np.linalg.norm(uv_true[n] - c, axis=1).mean())
                        truth.setdefault(spec.obj_id, []).append((uv_true[n], inst.t_cam_obj_mm, size))
            for oid, gts in truth.items():
                shown[oid] += len(gts)
            if not truth:
                continue
            for g, shift in enumerate(grid_px):
                cfg = dataclasses.replace(base, keypoint_shift_px=(float(shift),) * n_kp)
                found, _ = decode(hm, pf, objects, frame.K, A_in_img=A, input_hw=predictor.input_hw, cfg=cfg)
                for oid, gts in truth.items():
                    posed = [i for i in found if i.obj_id == oid and i.has_pose]
                    for uv_t, t_gt, size in gts:
                        m = nearest([i.uv_px for i in posed], uv_t, max_px=size)
                        if m is not None:
                            ratios[oid][g].append(depth_ratio(posed[m].t_cam_obj_mm, t_gt))
    shifts = np.zeros(n_kp)
    report: dict[int, dict] = {}
    for spec, (hs, _) in zip(objects, channel_slices(objects)):
        med = [float(np.median(r)) if r else float("nan") for r in ratios[spec.obj_id]]
        chosen = 0.0
        pts = [(s, m) for s, m in zip(grid_px, med) if np.isfinite(m)]
        if pts:
            chosen = float(min(pts, key=lambda p: abs(p[1] - 1))[0])
            for (s0, m0), (s1, m1) in zip(pts, pts[1:]):
                if (m0 - 1) * (m1 - 1) <= 0 and m0 != m1:
                    chosen = float(s0 + (1 - m0) * (s1 - s0) / (m1 - m0))
                    break
        shifts[hs] = chosen
        report[spec.obj_id] = {"grid_px": list(grid_px), "median_depth_ratio": med,
                               "instances": [len(r) for r in ratios[spec.obj_id]], "shown": shown[spec.obj_id],
                               "shift_px": chosen}
    return shifts, report
