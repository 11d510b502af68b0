"""kppaf_core.config: the stage configs, their value ranges, the decoder knobs and the plain-type round trip."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import typing

import pytest

from conftest import REPO

from kppaf_core.config import (
    DECODE_KNOBS,
    DataConfig,
    DecodeConfig,
    GroupConfig,
    LabelConfig,
    ModelConfig,
    PeakConfig,
    PnPConfig,
    Range,
    RunConfig,
    SynthConfig,
    TrainConfig,
    field_range,
    from_dict,
    knob_range,
    knob_values,
    to_dict,
    with_knobs,
)

# Config class -> the prefix its errors name fields with (the CLI's option groups: --labels.*, --render.*).
PREFIX = {PeakConfig: "peaks", GroupConfig: "group", PnPConfig: "pnp", DecodeConfig: "decode",
          LabelConfig: "labels", ModelConfig: "model", DataConfig: "data", TrainConfig: "train",
          RunConfig: "run", SynthConfig: "render"}


def _numeric_fields(cls: type) -> list[str]:
    """Fields typed int or float (also inside tuples and Optionals); bool is not numeric."""
    hints = typing.get_type_hints(cls)

    def numeric(tp) -> bool:
        if tp in (int, float):
            return True
        return any(numeric(a) for a in typing.get_args(tp) if a is not Ellipsis)

    return [f.name for f in dataclasses.fields(cls) if numeric(hints[f.name])]


def _make(cls: type, **kw):
    return cls(dataset="d", **kw) if cls is RunConfig else cls(**kw)


def test_range_helpers():
    r = Range(0.0, 1.0, lo_open=False, hi_open=True)
    assert r.text() == "[0, 1)" and r.pydantic_kwargs() == {"ge": 0.0, "lt": 1.0}
    assert Range(0.0, None, lo_open=True).text() == "(0, inf)" and Range().text() == "(-inf, inf)"
    assert Range(-1.0, 4.0).pydantic_kwargs() == {"ge": -1.0, "le": 4.0}
    r.check(0.0, "x")
    r.check(0.999, "x")
    for bad in (1.0, -0.1, float("nan"), float("inf"), "0.5", True, None):
        with pytest.raises(ValueError, match=r"^x .*: should be in \[0, 1\)$"):
            r.check(bad, "x")


@pytest.mark.parametrize("cls", list(PREFIX))
def test_every_numeric_field_has_a_range_its_default_lies_in(cls):
    default = _make(cls)
    for name in _numeric_fields(cls):
        rng = field_range(cls, name)  # raises if the field carries none
        value = getattr(default, name)
        for v in value if isinstance(value, tuple) else (value,):
            assert v is None or rng.contains(v), f"{cls.__name__}.{name} default {v} outside {rng.text()}"


@pytest.mark.parametrize("cls", list(PREFIX))
def test_values_out_of_range_raise_naming_the_field(cls):
    default = _make(cls)
    for name in _numeric_fields(cls):
        rng = field_range(cls, name)
        outside = [v for v in (rng.lo - 1 if rng.lo is not None else None, rng.lo if rng.lo_open else None,
                               rng.hi + 1 if rng.hi is not None else None, rng.hi if rng.hi_open else None)
                   if v is not None]
        value = getattr(default, name)
        for v in outside:
            bad = tuple([v] * max(len(value), 1)) if isinstance(value, tuple) else v
            with pytest.raises(ValueError, match=rf"^{PREFIX[cls]}\.{name} .*: should be .*{re.escape(rng.text())}"):
                _make(cls, **{name: bad})


def test_type_and_shape_checks_name_the_field():
    with pytest.raises(ValueError, match=r"model\.stages 2\.5: should be an integer in \[1, inf\)"):
        ModelConfig(stages=2.5)
    with pytest.raises(ValueError, match="model.refine_kernel 4: should be odd"):
        ModelConfig(refine_kernel=4)
    with pytest.raises(ValueError, match=r"render\.distance_mm \(900, 300\): low 900 is above high 300"):
        SynthConfig(distance_mm=(900, 300))
    with pytest.raises(ValueError, match=r"data\.scale_range .*: should be a \(low, high\) pair"):
        DataConfig(scale_range=(0.8, 1.0, 1.2))
    with pytest.raises(ValueError, match="labels.occluded 'hide'"):
        LabelConfig(occluded="hide")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"decode\.scales \(\): give one or more scales in \[0.25, 4\]"):
        DecodeConfig(scales=())
    # Lists (JSON) and integral floats become tuples of plain numbers.
    assert SynthConfig(instances_per_frame=[1.0, 2]).instances_per_frame == (1, 2)  # type: ignore[arg-type]
    assert type(TrainConfig(lr=1).lr) is float and type(ModelConfig(stages=2.0).stages) is int


def test_the_peak_threshold_is_a_heatmap_value_below_1():
    # Labels lie in [0, 1] and a peak must be strictly above the threshold: 1 keeps no labelled keypoint.
    assert field_range(PeakConfig, "threshold") == Range(0.0, 1.0, lo_open=False, hi_open=True)
    assert knob_range("peak_threshold") == field_range(PeakConfig, "threshold")
    PeakConfig(threshold=0.0)
    PeakConfig(threshold=0.99)
    with pytest.raises(ValueError, match=r"^peaks\.threshold 1\.0: should be in \[0, 1\)$"):
        PeakConfig(threshold=1.0)
    with pytest.raises(ValueError, match=r"^peaks\.threshold 1\.5: should be in \[0, 1\)$"):
        PeakConfig(threshold=1.5)


def test_the_decoder_knobs_are_fields_of_decode_config():
    cfg = DecodeConfig()
    assert list(knob_values(cfg)) == list(DECODE_KNOBS)
    stages = {f.name: f.type for f in dataclasses.fields(DecodeConfig)}
    for name, (stage, fname) in DECODE_KNOBS.items():
        assert stage in stages and fname in {f.name for f in dataclasses.fields(type(getattr(cfg, stage)))}
        assert knob_range(name) == field_range(type(getattr(cfg, stage)), fname)
        assert knob_values(cfg)[name] == getattr(getattr(cfg, stage), fname)
    assert DECODE_KNOBS["ransac_threshold_px"] == ("pnp", "reproj_threshold_px")


def test_with_knobs_sets_checks_and_names_the_knob():
    cfg = with_knobs(DecodeConfig(keep="best"), peak_threshold=0.3, paf_score_threshold=-0.1, min_fraction=0.5,
                     min_keypoints=5, ransac_threshold_px=12)
    assert knob_values(cfg) == {"peak_threshold": 0.3, "paf_score_threshold": -0.1, "min_fraction": 0.5,
                                "min_keypoints": 5, "ransac_threshold_px": 12.0}
    assert cfg.keep == "best" and cfg.pnp.method == PnPConfig().method and cfg.group.num_samples == 10
    assert with_knobs(cfg, peak_threshold=None) == cfg and with_knobs(cfg) is cfg
    with pytest.raises(ValueError, match=r"^peak_threshold 1\.0: should be in \[0, 1\)$"):
        with_knobs(cfg, peak_threshold=1.0)
    with pytest.raises(ValueError, match=r"^min_keypoints 2\.5: should be an integer"):
        with_knobs(cfg, min_keypoints=2.5)
    with pytest.raises(ValueError, match="unknown decoder knob 'threshold'"):
        with_knobs(cfg, threshold=0.2)


def test_dict_round_trip_of_a_run():
    run = RunConfig(dataset="d", obj_ids=(1, 5), model=ModelConfig.small(num_classes=2),
                    data=DataConfig(input_hw=(96, 128)), decode=with_knobs(DecodeConfig(scales=(1.0, 1.5)),
                                                                           peak_threshold=0.2))
    d = to_dict(run)
    assert d["decode"]["peaks"]["threshold"] == 0.2 and d["obj_ids"] == [1, 5]
    assert from_dict(RunConfig, d) == run
    with pytest.raises(ValueError, match=r"unknown PeakConfig fields \['thresh'\]"):
        from_dict(RunConfig, {**d, "decode": {**d["decode"], "peaks": {"thresh": 0.2}}})


def test_the_module_imports_neither_numpy_nor_torch():
    code = ("import sys, kppaf_core.config\n"
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'torch', 'cv2', 'pydantic'))\n"
            "assert not heavy, heavy\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_backbone_choices_name_the_lite_variants():
    from kppaf_core.config import ModelConfig

    assert ModelConfig.lite0(backbone="efficientnet-lite2").backbone == "efficientnet-lite2"
    assert ModelConfig.lite0().stages == ModelConfig.lite0(backbone="efficientnet-lite1").stages == 3
    with pytest.raises(ValueError, match=r"model.backbone 'efficientnet-lite3': should be one of .*'efficientnet-lite2'"):
        ModelConfig(backbone="efficientnet-lite3")
