from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest
import torch
from torch import nn

from kppaf_core.config import ModelConfig
from kppaf_core.learning.model import (
    IMAGENET_MEAN,
    OpenPoseNet,
    count_parameters,
    fuse_batch_norm,
    load_backbone_weights,
)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny tensors gain nothing from threads, and on a busy 2-core machine OpenMP's waiting made these
    tests ten times slower with 2 threads than with 1."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def tiny(**overrides) -> ModelConfig:
    """A model small enough for many quick forward passes."""
    base = ModelConfig(width_mult=0.125, stages=2, refine_kernel=3)
    return dataclasses.replace(base, **overrides)


# torchvision's VGG-19 `features`: output channels of its 16 convs, and "M" for its 5 max-pools.
_VGG19 = [64, 64, "M", 128, 128, "M", 256, 256, 256, 256, "M", 512, 512, 512, 512, "M", 512, 512, 512, 512, "M"]


def fake_torchvision_vgg19(*, batch_norm: bool = False, n_convs: int = 10, seed: int = 0) -> dict[str, torch.Tensor]:
    """Random tensors in torchvision's ``vgg19`` / ``vgg19_bn`` ``features.N`` layout (first ``n_convs`` convs)."""
    g = torch.Generator().manual_seed(seed)
    state: dict[str, torch.Tensor] = {}
    idx, c_in, convs = 0, 3, 0
    for item in _VGG19:
        if convs == n_convs:
            break
        if item == "M":
            idx += 1
            continue
        state[f"features.{idx}.weight"] = torch.randn(item, c_in, 3, 3, generator=g)
        state[f"features.{idx}.bias"] = torch.randn(item, generator=g)
        idx += 1
        if batch_norm:
            state[f"features.{idx}.weight"] = torch.rand(item, generator=g) + 0.5
            state[f"features.{idx}.bias"] = torch.randn(item, generator=g)
            state[f"features.{idx}.running_mean"] = torch.randn(item, generator=g)
            state[f"features.{idx}.running_var"] = torch.rand(item, generator=g) + 0.5
            state[f"features.{idx}.num_batches_tracked"] = torch.tensor(7)
            idx += 1
        idx += 1  # the ReLU
        c_in, convs = item, convs + 1
    state["classifier.0.weight"] = torch.randn(4, 4, generator=g)  # not ours: ignored
    return state


@pytest.fixture(scope="module")
def vgg_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("weights") / "vgg19.pth"
    torch.save(fake_torchvision_vgg19(), path)
    return path


@pytest.fixture(scope="module")
def full_width_net() -> OpenPoseNet:
    """The paper's VGG backbone at full width with one cheap stage (for weight loading)."""
    return OpenPoseNet(ModelConfig(stages=1, refine_kernel=1))


# ---- config -------------------------------------------------------------------------------------


@pytest.mark.parametrize("classes", [1, 3])
def test_channel_counts(classes):
    cfg = ModelConfig(num_classes=classes)
    assert cfg.heatmap_channels == 8 * classes + 1
    assert cfg.paf_channels == 24 * classes
    assert cfg.stride == 8


def test_presets():
    paper, small = ModelConfig.paper(), ModelConfig.small()
    assert (paper.backbone, paper.width_mult, paper.stages, paper.refine_kernel) == ("vgg19", 1.0, 6, 7)
    assert small.stages == 3 and small.refine_kernel == 3 and small.width_mult < 1
    assert ModelConfig.paper(num_classes=3).num_classes == 3
    assert ModelConfig.small(stages=2).backbone == small.backbone
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.stages = 2  # type: ignore[misc]


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("stages", 0, "stages"),
        ("num_keypoints", 0, "num_keypoints"),
        ("refine_kernel", 4, "refine_kernel"),
        ("backbone", "resnet", "backbone"),
        ("width_mult", 0.0, "width_mult"),
    ],
)
def test_config_rejects_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        ModelConfig(**{field: value})


def test_config_dict_round_trip():
    cfg = ModelConfig.small(num_classes=2)
    d = cfg.to_dict()
    assert all(isinstance(v, (int, float, str, bool, type(None))) for v in d.values())
    assert ModelConfig.from_dict(d) == cfg
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        ModelConfig.from_dict({**d, "depth": 3})


# ---- shapes -------------------------------------------------------------------------------------


@pytest.mark.parametrize("backbone", ["vgg19", "mobilenet"])
@pytest.mark.parametrize("classes", [1, 3])
def test_output_shapes(backbone, classes):
    cfg = tiny(backbone=backbone, num_classes=classes, stages=3)
    net = OpenPoseNet(cfg).eval()
    with torch.no_grad():
        heatmaps, pafs = net(torch.rand(2, 3, 64, 48))
    assert len(heatmaps) == len(pafs) == 3
    for h, p in zip(heatmaps, pafs):
        assert h.shape == (2, 8 * classes + 1, 8, 6)
        assert p.shape == (2, 24 * classes, 8, 6)
        assert torch.isfinite(h).all() and torch.isfinite(p).all()
    # Refinement stages see features and the previous maps; each stage's output differs.
    assert not torch.equal(heatmaps[0], heatmaps[1])


def test_paper_preset_structure_and_forward():
    net = OpenPoseNet(ModelConfig.paper()).eval()
    assert len(net.stages) == 6
    convs = [m for m in net.backbone.modules() if isinstance(m, nn.Conv2d)]
    assert [c.out_channels for c in convs] == [64, 64, 128, 128, 256, 256, 256, 256, 512, 512, 256, 128]
    refine_kernels = {m.kernel_size for m in net.stages[1].modules() if isinstance(m, nn.Conv2d)}
    assert refine_kernels == {(7, 7), (1, 1)}
    assert net.stages[1].heatmaps[0].conv.in_channels == 128 + 9 + 24
    assert 45e6 < count_parameters(net) < 60e6  # OpenPose's ~52 M, with fewer output channels
    with torch.no_grad():
        heatmaps, pafs = net(torch.rand(1, 3, 32, 24))
    assert heatmaps[-1].shape == (1, 9, 4, 3) and pafs[-1].shape == (1, 24, 4, 3)


def test_small_preset_is_small_and_runs():
    net = OpenPoseNet(ModelConfig.small())
    assert count_parameters(net) < 1e6
    heatmaps, pafs = net(torch.rand(2, 3, 64, 48))
    assert len(heatmaps) == 3 and heatmaps[-1].shape == (2, 9, 8, 6) and pafs[-1].shape == (2, 24, 8, 6)


def test_initial_background_is_near_one():
    # The background label is ~1 almost everywhere, so the untrained net starts close to it. Seeded: the
    # bound holds for typical initialisations, and an unseeded draw made the test depend on test order.
    torch.manual_seed(0)
    net = OpenPoseNet(tiny()).eval()
    with torch.no_grad():
        heatmaps, pafs = net(torch.rand(1, 3, 32, 32))
    assert torch.allclose(heatmaps[-1][:, -1], torch.ones(1, 4, 4), atol=0.2)
    assert heatmaps[-1][:, :-1].abs().max() < 0.2 and pafs[-1].abs().max() < 0.2


# ---- input checks -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "shape", [(3, 32, 32), (1, 4, 32, 32), (1, 1, 32, 32), (1, 3, 30, 32), (1, 3, 32, 36), (1, 3, 0, 32)]
)
def test_rejects_bad_input_shapes(shape):
    net = OpenPoseNet(tiny())
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\).*divisible by 8.*" + re.escape(str(shape))):
        net(torch.rand(shape))


def test_rejects_integer_images():
    net = OpenPoseNet(tiny())
    with pytest.raises(ValueError, match="float RGB in \\[0, 1\\].*uint8"):
        net(torch.zeros(1, 3, 32, 32, dtype=torch.uint8))


def test_normalises_inside_with_imagenet_statistics():
    net = OpenPoseNet(tiny()).eval()
    seen = []
    net.backbone.register_forward_hook(lambda m, inp, out: seen.append(inp[0]))
    mean_image = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1).expand(1, 3, 16, 16)
    with torch.no_grad():
        net(mean_image)
    assert seen[0].abs().max() < 1e-6
    assert "mean" not in net.state_dict() and "std" not in net.state_dict()  # constants, not weights
    net.double()
    with torch.no_grad():
        heatmaps, _ = net(torch.rand(1, 3, 16, 16, dtype=torch.float64))
    assert heatmaps[-1].dtype == torch.float64


@pytest.mark.parametrize("backbone", ["mobilenet", "efficientnet-lite0"])
def test_fusing_batch_norm_keeps_the_maps_and_removes_every_batch_norm(backbone):
    torch.manual_seed(0)
    net = OpenPoseNet(tiny(backbone=backbone, batch_norm=True))
    for m in net.modules():  # batch norms that do something: statistics and affine away from identity
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    net.eval()
    x = torch.rand(2, 3, 40, 56)
    with torch.inference_mode():
        want_h, want_p = net(x)
        assert fuse_batch_norm(net) is net
        got_h, got_p = net(x)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in net.modules())
    for got, want in zip(got_h + got_p, want_h + want_p):
        torch.testing.assert_close(got, want, rtol=1e-3, atol=1e-4)  # float32 rounding, 20 layers deep


# ---- training -----------------------------------------------------------------------------------


@pytest.mark.parametrize("backbone, batch_norm", [("vgg19", False), ("mobilenet", True), ("mobilenet", False)])
def test_gradient_reaches_the_first_layer(backbone, batch_norm):
    torch.manual_seed(0)
    net = OpenPoseNet(tiny(backbone=backbone, batch_norm=batch_norm))
    heatmaps, pafs = net(torch.rand(2, 3, 32, 32))
    sum(h.square().mean() for h in heatmaps + pafs).backward()
    first = next(m for m in net.backbone.modules() if isinstance(m, nn.Conv2d))
    assert first.in_channels == 3
    assert first.weight.grad is not None and torch.isfinite(first.weight.grad).all()
    assert first.weight.grad.abs().sum() > 0


def label_like_target(cfg: ModelConfig, size: int, seed: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """``(1, K*C+1, size, size)`` Gaussian blobs with the background channel last, ``(1, 2E*C, size, size)``
    unit vectors on a random 30 % of the cells: shaped like the real labels."""
    g = torch.Generator().manual_seed(seed)
    yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    centres = torch.rand(cfg.heatmap_channels - 1, 2, generator=g) * (size - 1)
    blobs = torch.exp(-((yy - centres[:, :1, None]) ** 2 + (xx - centres[:, 1:, None]) ** 2) / 2)
    heatmaps = torch.cat([blobs, (1 - blobs.amax(0, keepdim=True)).clamp(min=0)])  # (K*C+1, size, size)
    angle = torch.rand(cfg.paf_channels // 2, 1, 1, generator=g) * 2 * torch.pi
    on = (torch.rand(cfg.paf_channels // 2, size, size, generator=g) < 0.3).float()
    pafs = torch.stack([angle.cos() * on, angle.sin() * on], dim=1).flatten(0, 1)  # (2E*C, size, size)
    return heatmaps[None], pafs[None]


@pytest.mark.parametrize("backbone, batch_norm", [("vgg19", False), ("mobilenet", True)])
def test_tiny_model_overfits_a_fixed_target(backbone, batch_norm):
    torch.manual_seed(0)
    cfg = tiny(backbone=backbone, batch_norm=batch_norm)
    net = OpenPoseNet(cfg)
    x = torch.rand(1, 3, 32, 32)
    target_h, target_p = label_like_target(cfg, 4)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(30):
        heatmaps, pafs = net(x)
        # OpenPose's loss: MSE summed over the stages (intermediate supervision).
        loss = sum(((h - target_h) ** 2).mean() + ((p - target_p) ** 2).mean() for h, p in zip(heatmaps, pafs))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], losses


def test_count_parameters():
    net = OpenPoseNet(tiny())
    assert count_parameters(net) == sum(p.numel() for p in net.parameters())
    n_backbone = sum(p.numel() for p in net.backbone.parameters())
    net.backbone.requires_grad_(False)
    assert count_parameters(net, trainable_only=True) == count_parameters(net) - n_backbone
    assert count_parameters(OpenPoseNet(tiny(num_classes=3))) > count_parameters(net)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_runs_on_cuda():
    net = OpenPoseNet(tiny()).cuda()
    heatmaps, pafs = net(torch.rand(1, 3, 32, 32, device="cuda"))
    assert heatmaps[-1].device.type == "cuda" and pafs[-1].shape == (1, 24, 4, 4)


# ---- loading backbone weights -------------------------------------------------------------------


def test_loads_torchvision_vgg19_by_order(vgg_file, full_width_net):
    net = full_width_net
    cpm_before = net.backbone.conv4_3_CPM.conv.weight.clone()
    loaded = load_backbone_weights(net, vgg_file, strict=True)
    source = fake_torchvision_vgg19()
    assert len(loaded) == 20  # weight and bias of 10 convs
    conv_idx = [0, 2, 5, 7, 10, 12, 14, 16, 19, 21]  # torchvision's indices of VGG-19's first 10 convs
    for block, idx in zip(net.backbone.vgg_convs(), conv_idx):
        assert torch.equal(block.conv.weight, source[f"features.{idx}.weight"])
        assert torch.equal(block.conv.bias, source[f"features.{idx}.bias"])
    assert loaded[0] == "backbone.conv1_1.conv.weight" and loaded[-1] == "backbone.conv4_2.conv.bias"
    assert torch.equal(net.backbone.conv4_3_CPM.conv.weight, cpm_before)  # OpenPose's extras: not in VGG


def test_wrong_shape_names_the_key(tmp_path, full_width_net):
    state = fake_torchvision_vgg19()
    state["features.5.weight"] = torch.zeros(128, 64, 1, 1)
    path = tmp_path / "bad.pth"
    torch.save(state, path)
    before = full_width_net.backbone.conv1_1.conv.weight.clone()
    with pytest.raises(ValueError, match=r"features\.5\.weight.*\(128, 64, 1, 1\).*expected \(128, 64, 3, 3\)"):
        load_backbone_weights(full_width_net, path)
    assert torch.equal(full_width_net.backbone.conv1_1.conv.weight, before)  # nothing half-loaded


def test_torchvision_weights_need_a_full_width_vgg(vgg_file):
    with pytest.raises(ValueError, match=r"features\.0\.weight.*expected \(16, 3, 3, 3\).*width_mult=0.25"):
        load_backbone_weights(OpenPoseNet(tiny(width_mult=0.25)), vgg_file)
    with pytest.raises(ValueError, match="backbone='vgg19'"):
        load_backbone_weights(OpenPoseNet(tiny(backbone="mobilenet")), vgg_file)


def test_too_few_convs_and_foreign_files_are_rejected(tmp_path, full_width_net):
    path = tmp_path / "short.pth"
    torch.save(fake_torchvision_vgg19(n_convs=4), path)
    with pytest.raises(ValueError, match="4 conv weights"):
        load_backbone_weights(full_width_net, path)
    torch.save({"layer1.weight": torch.zeros(3)}, path)
    with pytest.raises(ValueError, match="no backbone weights found"):
        load_backbone_weights(full_width_net, path)
    torch.save([torch.zeros(3)], path)
    with pytest.raises(ValueError, match="expected a state dict"):
        load_backbone_weights(full_width_net, path)


def test_loads_torchvision_vgg19_bn_into_a_batch_norm_model(tmp_path):
    net = OpenPoseNet(ModelConfig(stages=1, refine_kernel=1, batch_norm=True))
    path = tmp_path / "vgg19_bn.pth"
    source = fake_torchvision_vgg19(batch_norm=True)
    torch.save(source, path)
    loaded = load_backbone_weights(net, path, strict=True)
    assert len(loaded) == 10 * 6  # conv weight (no bias: batch norm follows) + 5 batch-norm tensors
    conv1_2 = net.backbone.conv1_2  # torchvision vgg19_bn: conv 3, batch norm 4
    assert torch.equal(conv1_2.conv.weight, source["features.3.weight"])
    assert torch.equal(conv1_2.bn.running_mean, source["features.4.running_mean"])
    assert torch.equal(conv1_2.bn.weight, source["features.4.weight"])


def test_vgg19_bn_into_a_plain_model_fails_under_strict(tmp_path, full_width_net):
    path = tmp_path / "vgg19_bn.pth"
    torch.save(fake_torchvision_vgg19(batch_norm=True), path)
    with pytest.raises(ValueError, match="batch norm"):
        load_backbone_weights(full_width_net, path, strict=True)


@pytest.mark.parametrize("backbone", ["vgg19", "mobilenet"])
def test_own_keys_round_trip(tmp_path, backbone):
    cfg = tiny(backbone=backbone, batch_norm=True)
    torch.manual_seed(0)
    src = OpenPoseNet(cfg)
    torch.manual_seed(1)
    dst = OpenPoseNet(cfg)
    full, bare = tmp_path / "full.pth", tmp_path / "bare.pth"
    torch.save({"model": src.state_dict(), "step": 3}, full)  # a checkpoint-like wrapper
    torch.save(src.backbone.state_dict(), bare)  # keys without the "backbone." prefix
    for path in (full, bare):
        loaded = load_backbone_weights(dst, path, strict=True)
        assert set(loaded) == {f"backbone.{k}" for k in src.backbone.state_dict()}
        for k, v in src.backbone.state_dict().items():
            assert torch.equal(dst.backbone.state_dict()[k], v), k
    # Only the backbone is taken from the file.
    assert not torch.equal(dst.stages[0].heatmaps[0].conv.weight, src.stages[0].heatmaps[0].conv.weight)


def test_strict_reports_missing_own_keys(tmp_path):
    net = OpenPoseNet(tiny())
    state = {f"backbone.{k}": v for k, v in net.backbone.state_dict().items()}
    del state["backbone.conv1_1.conv.bias"]
    path = tmp_path / "partial.pth"
    torch.save(state, path)
    with pytest.raises(ValueError, match=r"missing.*backbone\.conv1_1\.conv\.bias"):
        load_backbone_weights(net, path, strict=True)
    assert "backbone.conv1_1.conv.bias" not in load_backbone_weights(net, path)


# ---- EfficientNet-Lite0: ImageNet weights shipped in a package, loaded offline ---------------------


@pytest.fixture
def no_network(monkeypatch):
    """Any attempt to open a connection fails the test: the weights must come from the installed package."""
    import socket

    def refuse(*args, **kwargs):
        raise AssertionError(f"network access attempted: {args!r}")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)


def imagenet_input(image) -> torch.Tensor:
    """``(H, W, 3)`` uint8 -> ``(1, 3, 224, 224)`` float RGB in [0, 1], the whole image resized."""
    import numpy as np
    from PIL import Image

    resized = np.array(Image.fromarray(image).resize((224, 224), Image.BILINEAR))
    return torch.from_numpy(resized).permute(2, 0, 1)[None].float() / 255


@pytest.fixture(scope="module")
def lite0_classifier():
    from kppaf_core.learning.model import EfficientNetLite, load_lite_weights

    net = EfficientNetLite().eval()
    assert len(load_lite_weights(net)) == 296  # every tensor of the shipped file, and nothing else
    return net


def test_lite0_weights_classify_the_images_scikit_image_ships(no_network):
    """The shipped weights are ImageNet's, not merely loadable: a cat and a cup of espresso are recognised.
    Loaded here, under the network guard (the module's fixture loads before function fixtures apply)."""
    import skimage.data

    from kppaf_core.learning.model import EfficientNetLite, load_lite_weights

    net = EfficientNetLite().eval()
    load_lite_weights(net)
    # ImageNet-1k classes 285 Egyptian cat and 967 espresso.
    for image, imagenet_class in ((skimage.data.chelsea(), 285), (skimage.data.coffee(), 967)):
        with torch.no_grad():
            p = net(imagenet_input(image)).softmax(-1)[0]  # (1000,)
        top5 = p.topk(5).indices.tolist()
        assert imagenet_class in top5, top5
        assert top5[0] == imagenet_class and p[imagenet_class] > 0.5


def test_lite0_agrees_with_the_builder_package(lite0_classifier):
    """Two implementations of Lite0 (ours, with TensorFlow's SAME padding, and efficientnet-lite-pytorch's)
    give the same logits from the same file."""
    import skimage.data
    from efficientnet_lite_pytorch import EfficientNet

    from kppaf_core.learning.model import lite_weights_path

    ref = EfficientNet.from_name("efficientnet-lite0")
    ref.load_state_dict(torch.load(lite_weights_path(), map_location="cpu", weights_only=True), strict=True)
    x = imagenet_input(skimage.data.chelsea())
    with torch.no_grad():
        ours, theirs = lite0_classifier(x), ref.eval()((x * 255 - 127) / 128)  # theirs takes normalised input
    assert torch.allclose(ours, theirs, atol=1e-4), (ours - theirs).abs().max()


def test_lite0_backbone_carries_exactly_the_shipped_weights(lite0_classifier, no_network):
    from kppaf_core.learning.model import EfficientNetLiteBackbone, initialise_backbone

    torch.manual_seed(0)
    net = OpenPoseNet(tiny(backbone="efficientnet-lite0", stages=2))
    cpm_before = {k: v.clone() for k, v in net.backbone.cpm.state_dict().items()}
    loaded = initialise_backbone(net)
    assert isinstance(net.backbone, EfficientNetLiteBackbone)
    reference = lite0_classifier.state_dict()
    trunk = {k: v for k, v in net.backbone.state_dict().items() if k.startswith(("stem.", "blocks."))}
    assert len(trunk) == len(loaded) == 90  # stem + blocks 0..4, batch-norm statistics included
    for k, v in trunk.items():
        assert torch.equal(v, reference[k]), k
    assert set(reference) - set(trunk) >= {"blocks.5.depthwise.conv.weight", "head.conv.weight", "fc.weight"}
    for k, v in net.backbone.cpm.state_dict().items():  # OpenPose's extra convs: not in Lite0, left as they were
        assert torch.equal(v, cpm_before[k]), k
    # Stride 8 before and after the extra convs; the maps of every stage at H/8 x W/8.
    net.eval()
    x = torch.rand(2, 3, 64, 48)
    with torch.no_grad():
        trunk_out = net.backbone.blocks(net.backbone.stem(x))
        feats = net.backbone(x)
        heatmaps, pafs = net(x)
    assert trunk_out.shape == (2, 40, 8, 6)
    assert feats.shape == (2, net.backbone.out_channels, 8, 6)
    assert [tuple(h.shape) for h in heatmaps] == [(2, 9, 8, 6)] * 2
    assert [tuple(p.shape) for p in pafs] == [(2, 24, 8, 6)] * 2


@pytest.mark.parametrize(("variant", "size", "n_tensors", "n_trunk", "trunk_channels"),
                         [("lite1", 240, 386, 126, 40), ("lite2", 260, 386, 126, 48)])
def test_deeper_lite_variants_carry_their_shipped_imagenet_weights(variant, size, n_tensors, n_trunk, trunk_channels,
                                                                   no_network):
    """Lite1 and Lite2 (Lite0's layout with more blocks, Lite2 also wider): every tensor of the file in its
    package fits our classifier, which agrees with efficientnet-lite-pytorch's and recognises the cat at its
    training resolution; the pose backbone takes the stem and the blocks to stride 8 from the same file."""
    import numpy as np
    import skimage.data
    from efficientnet_lite_pytorch import EfficientNet
    from PIL import Image

    from kppaf_core.learning.model import (EfficientNetLite, initialise_backbone, lite_variant_of, lite_weights_path,
                                           load_lite_weights)

    net = EfficientNetLite(variant).eval()
    assert len(load_lite_weights(net)) == n_tensors
    state = torch.load(lite_weights_path(variant), map_location="cpu", weights_only=True)
    assert lite_variant_of(state) == variant
    ref = EfficientNet.from_name(f"efficientnet-{variant}")
    ref.load_state_dict(state, strict=True)
    image = np.array(Image.fromarray(skimage.data.chelsea()).resize((size, size), Image.BILINEAR))
    x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255
    with torch.no_grad():
        ours, theirs = net(x), ref.eval()((x * 255 - 127) / 128)
    assert torch.allclose(ours, theirs, atol=1e-4), (ours - theirs).abs().max()
    assert ours.argmax().item() == 285  # Egyptian cat

    pose = OpenPoseNet(tiny(backbone=f"efficientnet-{variant}", stages=2))
    assert len(initialise_backbone(pose)) == n_trunk
    reference = net.state_dict()
    for k, v in pose.backbone.state_dict().items():
        if k.startswith(("stem.", "blocks.")):
            assert torch.equal(v, reference[k]), k
    with torch.no_grad():
        assert pose.backbone.blocks(pose.backbone.stem(torch.rand(1, 3, 64, 48))).shape == (1, trunk_channels, 8, 6)
    # Another variant's file is refused, naming the variant it holds.
    with pytest.raises(ValueError, match=f"holds efficientnet-{variant} weights.*fit only backbone='efficientnet-"
                                         f"{variant}'"):
        load_backbone_weights(OpenPoseNet(tiny(backbone="efficientnet-lite0")), lite_weights_path(variant))


def test_lite0_input_is_normalised_as_its_weights_were_trained():
    from kppaf_core.learning.model import LITE0_MEAN

    net = OpenPoseNet(tiny(backbone="efficientnet-lite0")).eval()
    seen = []
    net.backbone.register_forward_hook(lambda m, inp, out: seen.append(inp[0]))
    with torch.no_grad():
        net(torch.tensor(LITE0_MEAN).view(1, 3, 1, 1).expand(1, 3, 16, 16).clone())
        net(torch.ones(1, 3, 16, 16))
    assert seen[0].abs().max() < 1e-6  # pixel value 127 -> 0
    assert torch.allclose(seen[1], torch.full_like(seen[1], 1.0))  # 255 -> (255 - 127) / 128 = 1


def test_no_pretrained_and_other_backbones_start_from_scratch():
    from kppaf_core.learning.model import initialise_backbone

    assert initialise_backbone(OpenPoseNet(tiny(backbone="efficientnet-lite0", pretrained=False))) == []
    assert initialise_backbone(OpenPoseNet(tiny(backbone="mobilenet"))) == []
    assert initialise_backbone(OpenPoseNet(tiny())) == []  # vgg19 ships no weights


def test_lite0_file_fits_only_the_lite0_backbone(tmp_path, full_width_net):
    from kppaf_core.learning.model import lite_weights_path

    with pytest.raises(ValueError, match="holds efficientnet-lite0 weights.*fit only backbone='efficientnet-lite0'"):
        load_backbone_weights(full_width_net, lite_weights_path())
    # A Lite0 file with a block missing: strict loading names the missing keys.
    state = torch.load(lite_weights_path(), map_location="cpu", weights_only=True)
    del state["_blocks.2._depthwise_conv.weight"]
    state["_blocks.0._extra.weight"] = torch.zeros(1)
    path = tmp_path / "partial_lite0.pth"
    torch.save(state, path)
    net = OpenPoseNet(tiny(backbone="efficientnet-lite0"))
    with pytest.raises(ValueError, match=r"partial_lite0\.pth.*not EfficientNet-Lite's.*_blocks\.0\._extra\.weight"):
        load_backbone_weights(net, path, strict=True)
    del state["_blocks.0._extra.weight"]
    torch.save(state, path)
    with pytest.raises(ValueError, match=r"partial_lite0\.pth.*missing.*backbone\.blocks\.2\.depthwise\.conv\.weight"):
        load_backbone_weights(net, path, strict=True)


def test_old_configs_load_and_default_to_pretrained():
    d = ModelConfig.small().to_dict()
    del d["pretrained"], d["backbone_weights"]  # a checkpoint written before these fields
    cfg = ModelConfig.from_dict(d)
    assert cfg.pretrained and cfg.backbone_weights is None and cfg == ModelConfig.small()
    assert ModelConfig(backbone_weights=Path("/w/vgg19.pth")).backbone_weights == "/w/vgg19.pth"  # plain text


def test_shipped_demo_models_still_load():
    from kppaf_core.learning import checkpoint as ckpt

    for path in sorted((Path(__file__).parents[2] / "keypoint_sets" / "demo_models").glob("*.pt")):
        c = ckpt.load(path)
        net = OpenPoseNet(c.config.model)
        net.load_state_dict(c.state["model"])  # strict: every key fits


# ---- --model.backbone-weights: a local torchvision VGG-19 file ---------------------------------------


def torchvision_style_vgg19(net: OpenPoseNet) -> dict[str, torch.Tensor]:
    """The first 10 convs of a freshly built VGG backbone, renamed as torchvision's ``vgg19().features``
    numbers its layers (conv, ReLU and pool each take an index), plus keys of later layers torchvision has."""
    conv_idx = [0, 2, 5, 7, 10, 12, 14, 16, 19, 21]
    state: dict[str, torch.Tensor] = {}
    for block, idx in zip(net.backbone.vgg_convs(), conv_idx):
        state[f"features.{idx}.weight"] = block.conv.weight.detach().clone()
        state[f"features.{idx}.bias"] = block.conv.bias.detach().clone()
    state["features.23.weight"] = torch.zeros(512, 512, 3, 3)  # conv4_3: past OpenPose's cut, ignored
    state["classifier.0.weight"] = torch.zeros(4, 4)
    return state


def test_backbone_weights_file_initialises_a_new_vgg19_run(tmp_path):
    from kppaf_core.learning.model import initialise_backbone

    cfg = ModelConfig(stages=1, refine_kernel=1)
    torch.manual_seed(0)
    source = OpenPoseNet(cfg)
    path = tmp_path / "vgg19-imagenet.pth"
    torch.save(torchvision_style_vgg19(source), path)
    torch.manual_seed(1)
    net = OpenPoseNet(dataclasses.replace(cfg, backbone_weights=str(path)))
    loaded = initialise_backbone(net)
    assert len(loaded) == 20
    for a, b in zip(net.backbone.vgg_convs(), source.backbone.vgg_convs()):
        assert torch.equal(a.conv.weight, b.conv.weight) and torch.equal(a.conv.bias, b.conv.bias)
    assert not torch.equal(net.backbone.conv4_3_CPM.conv.weight, source.backbone.conv4_3_CPM.conv.weight)


def test_backbone_weights_that_do_not_fit_name_the_file_and_keys(tmp_path):
    from kppaf_core.learning.model import initialise_backbone

    cfg = ModelConfig(stages=1, refine_kernel=1)
    state = torchvision_style_vgg19(OpenPoseNet(cfg))
    del state["features.7.bias"]
    partial = tmp_path / "partial.pth"
    torch.save(state, partial)
    with pytest.raises(ValueError, match=r"partial\.pth.*missing.*'backbone\.conv2_2\.conv\.bias'"):
        initialise_backbone(OpenPoseNet(dataclasses.replace(cfg, backbone_weights=str(partial))))
    resnet = tmp_path / "resnet50.pth"
    torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7), "bn1.weight": torch.zeros(64)}, resnet)
    with pytest.raises(ValueError, match=r"resnet50\.pth: no backbone weights found.*'bn1\.weight', 'conv1\.weight'.*"
                       r"model's keys \('backbone\.conv1_1\.conv\.weight'"):
        initialise_backbone(OpenPoseNet(dataclasses.replace(cfg, backbone_weights=str(resnet))))
    garbage = tmp_path / "notes.txt"
    garbage.write_text("not weights")
    with pytest.raises(ValueError, match=r"notes\.txt: not a torch state-dict file"):
        initialise_backbone(OpenPoseNet(dataclasses.replace(cfg, backbone_weights=str(garbage))))


def torchvision_style_mobilenet_v2(net: OpenPoseNet) -> dict[str, torch.Tensor]:
    """A freshly built MobileNet backbone renamed as torchvision's ``mobilenet_v2().features`` names it:
    ``features.0`` the stem (conv ``.0``, batch norm ``.1``); in ``features.N.conv`` of block N, for the first
    block dw ``0.0``/``0.1`` and project ``1``/``2``, for the others expand ``0.0``/``0.1``, dw ``1.0``/``1.1``
    and project ``2``/``3``; plus keys of its later blocks and classifier, which do not fit ours."""
    bb = net.backbone
    fields = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
    state: dict[str, torch.Tensor] = {}

    def put(conv_key: str, bn_key: str, block) -> None:
        state[f"{conv_key}.weight"] = block.conv.weight.detach().clone()
        for f in fields:
            state[f"{bn_key}.{f}"] = getattr(block.bn, f).detach().clone()

    put("features.0.0", "features.0.1", bb.stem)
    for n in range(1, 14):
        convs = list(getattr(bb, f"block{n}").block)
        names = [("conv.0.0", "conv.0.1"), ("conv.1", "conv.2")] if n == 1 else \
            [("conv.0.0", "conv.0.1"), ("conv.1.0", "conv.1.1"), ("conv.2", "conv.3")]
        for block, (c, b) in zip(convs, names, strict=True):
            put(f"features.{n}.{c}", f"features.{n}.{b}", block)
    state["features.14.conv.0.0.weight"] = torch.zeros(576, 96, 1, 1)  # its stride-32 blocks: ignored
    state["classifier.1.weight"] = torch.zeros(1000, 1280)
    return state


def test_backbone_weights_loads_torchvision_mobilenet_v2(tmp_path):
    from kppaf_core.learning.model import initialise_backbone

    cfg = ModelConfig(backbone="mobilenet", width_mult=1.0, batch_norm=True, stages=1, refine_kernel=1)
    torch.manual_seed(0)
    source = OpenPoseNet(cfg)
    for m in source.modules():  # batch-norm statistics that differ from a fresh model's
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.normal_()
    path = tmp_path / "mobilenet_v2-imagenet.pth"
    torch.save(torchvision_style_mobilenet_v2(source), path)
    torch.manual_seed(1)
    net = OpenPoseNet(dataclasses.replace(cfg, backbone_weights=str(path)))
    loaded = initialise_backbone(net)
    assert len(loaded) == 39 * 6  # stem + 13 blocks: 39 convs, each with its batch norm's 5 tensors
    src, dst = source.backbone.state_dict(), net.backbone.state_dict()
    for k in src:
        if not k.startswith("cpm"):
            assert torch.equal(dst[k], src[k]), k
    assert not torch.equal(dst["cpm1_pw.conv.weight"], src["cpm1_pw.conv.weight"])  # not MobileNetV2's: random
    with pytest.raises(ValueError, match="--model.batch-norm"):
        initialise_backbone(OpenPoseNet(dataclasses.replace(cfg, batch_norm=False, backbone_weights=str(path))))
    with pytest.raises(ValueError, match=r"mobilenet_v2-imagenet\.pth.*fit only backbone='mobilenet'"):
        initialise_backbone(OpenPoseNet(ModelConfig(stages=1, refine_kernel=1, backbone_weights=str(path))))
    with pytest.raises(ValueError, match=r"features\.0\.0\.weight.*\(32, 3, 3, 3\).*expected \(8, 3, 3, 3\)"):
        initialise_backbone(OpenPoseNet(dataclasses.replace(cfg, width_mult=0.25, backbone_weights=str(path))))
