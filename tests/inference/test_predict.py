"""Multi-scale inference: maps of another input scale land on the base grid where the image content is,
and a predictor with several scales averages what its single-scale parts give."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kppaf_core.config import DecodeConfig
from kppaf_core.geometry import apply_affine
from kppaf_core.learning.dataset import letterbox
from kppaf_core.inference.predict import Predictor, resample_maps, scaled_hw

STRIDE = 8
C0 = STRIDE / 2 - 0.5  # input pixel of cell 0's centre


def blob_maps(A: np.ndarray, input_hw: tuple[int, int], uv_img: np.ndarray, sigma_cells: float = 1.5):
    """One channel per image point (x, y): a Gaussian of ``sigma_cells`` on the grid of the input that A maps the image into."""
    h, w = input_hw[0] // STRIDE, input_hw[1] // STRIDE
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    cells = (apply_affine(A, uv_img) - C0) / STRIDE
    return np.stack([np.exp(-((jj - x) ** 2 + (ii - y) ** 2) / (2 * sigma_cells**2)) for x, y in cells]
                    ).astype(np.float32)


def test_scaled_hw_rounds_to_the_stride():
    assert scaled_hw((240, 320), 1.0, 8) == (240, 320)
    assert scaled_hw((240, 320), 1.5, 8) == (360, 480)
    assert scaled_hw((240, 320), 1.25, 8) == (304, 400)
    assert scaled_hw((16, 16), 0.25, 8) == (8, 8)


@pytest.mark.parametrize("image_hw", [(480, 640), (300, 640), (480, 500)])  # exact fit, letterboxed, pillarboxed
@pytest.mark.parametrize("scale", [0.75, 1.5, 2.0])
def test_resampled_blobs_stay_on_their_image_points(image_hw, scale):
    base_hw = (240, 320)
    src_hw = scaled_hw(base_hw, scale, STRIDE)
    A_base, A_src = letterbox(image_hw, base_hw), letterbox(image_hw, src_hw)
    uv = np.array([[0.3 * image_hw[1], 0.4 * image_hw[0]], [0.71 * image_hw[1], 0.62 * image_hw[0]]])
    out = resample_maps(blob_maps(A_src, src_hw, uv), A_src, A_base, base_hw, STRIDE)
    assert out.shape == (2, base_hw[0] // STRIDE, base_hw[1] // STRIDE)
    # The same blobs (same size in the image) drawn directly on the base grid: what resampling must give.
    direct = blob_maps(A_base, base_hw, uv, sigma_cells=1.5 * A_base[0, 0] / A_src[0, 0])
    np.testing.assert_allclose(out, direct, atol=0.12)  # bilinear sampling of a 1.5-cell Gaussian: error < 0.11
    src_far = blob_maps(A_src, src_hw, uv[::-1])  # the blobs swapped: far from where they should be
    assert np.abs(resample_maps(src_far, A_src, A_base, base_hw, STRIDE) - direct).max() > 0.5


def test_resampling_onto_the_same_grid_is_the_identity():
    A = letterbox((480, 640), (240, 320))
    maps = np.random.default_rng(0).random((3, 30, 40)).astype(np.float32)
    np.testing.assert_allclose(resample_maps(maps, A, A, (240, 320), STRIDE), maps, atol=1e-5)


@pytest.mark.parametrize("bad", [(), (0.0,), (1.0, 8.0), (-1.0,)])
def test_decode_scales_are_checked(bad):
    with pytest.raises(ValueError, match="decode.scales"):
        DecodeConfig(scales=bad)


def test_multi_scale_predictor_averages_its_scales():
    """Built from the public API only: the (1, 1.5) maps are the mean of the 1.0 maps and the 1.5 maps, and
    the 1.5 maps are a 360x480 network's maps resampled onto the 240x320 grid."""
    from web_support import BOX_CHECKPOINT

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)
    shipped = Predictor.from_checkpoint(BOX_CHECKPOINT)
    base = Predictor(shipped.model, shipped.objects, input_hw=shipped.input_hw,
                     decode_cfg=dataclasses.replace(shipped.decode_cfg, scales=(1.0,)))
    assert base.input_hw == (240, 320)
    image = (np.random.default_rng(1).random((480, 640, 3)) * 255).astype(np.uint8)

    def with_scales(*scales):
        return Predictor(base.model, base.objects, input_hw=base.input_hw,
                         decode_cfg=dataclasses.replace(base.decode_cfg, scales=scales))

    hm1, pf1, A1, _ = base.network(image)
    hm15, pf15, A15, _ = with_scales(1.5).network(image)
    hm, pf, A, timings = with_scales(1.0, 1.5).network(image)
    assert hm.shape == hm1.shape == hm15.shape and pf.shape == pf1.shape
    np.testing.assert_array_equal(A, A1)
    np.testing.assert_array_equal(A15, A1)
    np.testing.assert_allclose(hm, (hm1 + hm15) / 2, atol=1e-5)
    np.testing.assert_allclose(pf, (pf1 + pf15) / 2, atol=1e-5)

    big = Predictor(base.model, base.objects, input_hw=(360, 480), decode_cfg=base.decode_cfg)
    hm_big, pf_big, A_big, _ = big.network(image)
    np.testing.assert_allclose(hm15, resample_maps(hm_big, A_big, A1, (240, 320), STRIDE), atol=1e-5)
    assert set(timings) == {"preprocess", "network"}
    assert not np.allclose(hm15, hm1, atol=1e-3)  # the scales see different things: the mean is not trivial


def test_paf_plus_heatmaps_falls_back_only_where_the_grouping_finds_nothing():
    """A network that has not learnt an object's PAFs (near-symmetric objects: the PAFs collapse to zero)
    gives peaks but no PAF instance; "paf+heatmaps" then takes the heatmaps' instance for that object, and
    leaves an object with good PAFs to the grouping."""
    import dataclasses

    from kppaf_core.cli.bench_decode import PAPER_EDGES, box_keypoints_mm, synthetic_maps
    from kppaf_core.config import DecodeConfig
    from kppaf_core.geometry import project
    from kppaf_core.inference.predict import decode
    from kppaf_core.learning.dataset import ObjectSpec

    K = np.array([[500.0, 0, 160], [0, 500, 120], [0, 0, 1]])
    xyz = box_keypoints_mm()
    objects = [ObjectSpec(obj_id=o, xyz_mm=xyz, edges=np.asarray(PAPER_EDGES)) for o in (1, 2)]
    uv1, _ = project(xyz, np.eye(3), np.array([-60.0, 0, 700]), K)
    uv2, _ = project(xyz, np.eye(3), np.array([70.0, 10, 750]), K)
    hm1, pf1 = synthetic_maps([uv1], np.asarray(PAPER_EDGES), (30, 40))
    hm2, pf2 = synthetic_maps([uv2], np.asarray(PAPER_EDGES), (30, 40))
    pf2[:] = 0  # object 2's PAFs not learnt
    heatmaps = np.concatenate([hm1, hm2, np.zeros((1, 30, 40), np.float32)])
    pafs = np.concatenate([pf1, pf2])
    A = np.array([[1.0, 0, 0], [0, 1, 0]])

    def found(mode):
        out, _ = decode(heatmaps, pafs, objects, K, A_in_img=A, input_hw=(240, 320),
                        cfg=dataclasses.replace(DecodeConfig(), mode=mode))
        return {i.obj_id: i for i in out if i.has_pose}

    paf, hms, both = found("paf"), found("heatmaps"), found("paf+heatmaps")
    assert set(paf) == {1} and set(hms) == {1, 2} and set(both) == {1, 2}
    np.testing.assert_array_equal(both[1].uv_px, paf[1].uv_px)  # the grouping's instance where it found one
    np.testing.assert_array_equal(both[2].uv_px, hms[2].uv_px)  # the heatmaps' where it found none
    np.testing.assert_allclose(both[2].t_cam_obj_mm, [70.0, 10, 750], atol=5)
    with pytest.raises(ValueError, match="decode.mode"):
        DecodeConfig(mode="heatmaps+paf")


def test_a_batch_of_images_of_different_sizes_predicts_what_each_image_alone_does(tmp_path_factory):
    """``predict_many`` (one network call per scale for the batch; ``kppaf eval``'s path) gives each image
    the maps and poses of its own ``predictor(image, K)`` call, whatever the images' sizes."""
    import cv2

    from kppaf_core.data.bop import BopDataset
    from web_support import BOX_CHECKPOINT, box_dataset, one_torch_thread

    ds = BopDataset(box_dataset(tmp_path_factory))
    frames = [f for split in ds.splits() for f in ds.frames(split)][:2]
    images = [f.load_rgb() for f in frames]
    images.append(cv2.resize(images[0], (500, 300)))  # letterboxed into the same input
    Ks = [f.K for f in frames] + [frames[0].K * np.array([[500 / 640], [300 / 480], [1.0]])]
    with one_torch_thread():
        predictor = Predictor.from_checkpoint(BOX_CHECKPOINT)
        alone = [predictor(im, K) for im, K in zip(images, Ks)]
        batched = predictor.predict_many(images, Ks)
        maps_alone = [predictor.network(im) for im in images]
        maps_batched = predictor.networks(images)
    assert len(batched) == 3 and sum(len(p.instances) for p in alone) >= 2  # the box is found
    for a, b in zip(alone, batched):
        assert [(i.obj_id, i.has_pose) for i in a.instances] == [(i.obj_id, i.has_pose) for i in b.instances]
        for x, y in zip(a.instances, b.instances):
            np.testing.assert_allclose(x.uv_px, y.uv_px, atol=1e-3)
            if x.has_pose:
                np.testing.assert_allclose(x.t_cam_obj_mm, y.t_cam_obj_mm, atol=0.1)
        assert set(b.timings_ms) == set(a.timings_ms)
    for (h1, p1, A1, _), (h2, p2, A2, _) in zip(maps_alone, maps_batched):
        np.testing.assert_array_equal(A1, A2)
        np.testing.assert_allclose(h1, h2, atol=1e-5)
        np.testing.assert_allclose(p1, p2, atol=1e-5)
    assert not np.allclose(maps_batched[0][0], maps_batched[2][0], atol=1e-3)  # each image keeps its own maps
    with pytest.raises(ValueError, match="2 images but 1 intrinsics"):
        predictor.predict_many(images[:2], Ks[:1])
    assert predictor.predict_many([], []) == []


def test_zoom_in_pass_and_keypoint_shift(tmp_path_factory):
    """decode.zoom_px: the instances of the first pass are predicted again on crops at a fixed size, one
    network call for the image, and stay in the image's pixels (the box found again near where it was);
    decode.keypoint_shift_px moves each decoded keypoint along the ray from its instance's centre before
    PnP, and must have one value per keypoint."""
    import dataclasses

    from kppaf_core.data.bop import BopDataset
    from kppaf_core.inference.predict import shift_from_centre
    from web_support import BOX_CHECKPOINT, box_dataset, one_torch_thread

    ds = BopDataset(box_dataset(tmp_path_factory))
    frame = next(f for split in ds.splits() for f in ds.frames(split))
    image = frame.load_rgb()
    with one_torch_thread():
        predictor = Predictor.from_checkpoint(BOX_CHECKPOINT)
        first = predictor(image, frame.K)
        calls = []
        backend = predictor.backend

        class Counted:  # the same network, its calls' input shapes kept
            kind = backend.kind

            def __call__(self, x):
                calls.append(x.shape)
                return backend(x)

        predictor.backend = Counted()
        predictor.decode_cfg = dataclasses.replace(predictor.decode_cfg, zoom_px=160.0)
        zoomed = predictor(image, frame.K)
        predictor.backend = backend
        posed = [i for i in first.instances if i.has_pose]
        assert posed and "zoom" in zoomed.timings_ms
        n_scales = len(predictor.decode_cfg.scales)
        assert len(calls) == n_scales + 1 and calls[-1][2:] == tuple(predictor.input_hw)  # then the crops at once
        assert len(zoomed.instances) == len(first.instances)
        for a, b in zip(first.instances, zoomed.instances):
            ok = np.isfinite(a.uv_px).all(1) & np.isfinite(b.uv_px).all(1)
            assert np.linalg.norm(a.uv_px[ok] - b.uv_px[ok], axis=1).mean() < 40  # the same box, not another
        predictor.decode_cfg = dataclasses.replace(predictor.decode_cfg, zoom_px=0.0, keypoint_shift_px=(3.0,) * 8)
        shifted = predictor(image, frame.K)
        a, b = first.instances[0], shifted.instances[0]
        np.testing.assert_allclose(b.uv_px, shift_from_centre(a.uv_px, np.full(8, 3.0 / 0.5)), atol=1e-6)
        predictor.decode_cfg = dataclasses.replace(predictor.decode_cfg, keypoint_shift_px=(1.0,) * 3)
        with pytest.raises(ValueError, match="keypoint_shift_px has 3 values; these objects have 8 keypoints"):
            predictor(image, frame.K)
