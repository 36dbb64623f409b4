"""ModelConfig: paper defaults, presets, and strict construction from mappings."""

from __future__ import annotations

import pytest

from autolabel.config import config_from_dict, config_to_dict
from autolabel.errors import ConfigError
from autolabel.model.config import LossConfig, ModelConfig, model_preset


def test_defaults_are_the_papers_values() -> None:
    config = ModelConfig()
    assert config.kind == "m2track"
    assert config.points_per_frame == 1024
    assert config.seg_point_widths == (64, 64, 64, 128, 1024)
    assert config.seg_skip_layer == 2
    assert config.seg_head_widths == (512, 256, 128, 128)
    assert config.encoder_point_widths == (64, 128, 256, 512)
    assert config.encoder_global_widths == (512, 256)
    assert config.head_hidden_widths == (128, 128, 128)
    loss = config.loss
    assert (loss.seg_weight, loss.motion_cls_weight, loss.box_aware_weight, loss.regression_weight) == (
        0.1,
        0.1,
        1.0,
        1.0,
    )


def test_presets() -> None:
    assert model_preset("paper") == ModelConfig()
    assert model_preset("paper", kind="mvanilla") == ModelConfig(kind="mvanilla")
    cpu = model_preset("cpu")
    assert cpu.points_per_frame == 256
    assert cpu.seg_point_widths == (16, 16, 16, 32, 256)
    assert model_preset("cpu", kind="mvanilla").kind == "mvanilla"
    wide = model_preset("cpu-wide")
    assert wide.points_per_frame == cpu.points_per_frame
    for name in ("seg_point_widths", "seg_head_widths", "encoder_point_widths", "encoder_global_widths",
                 "head_hidden_widths", "refine_point_widths", "refine_global_widths"):  # fmt: skip
        assert getattr(wide, name) == tuple(2 * w for w in getattr(cpu, name)), name


def test_unknown_preset_is_an_error() -> None:
    with pytest.raises(ConfigError, match="unknown model preset 'gpu'"):
        model_preset("gpu")


def test_unknown_key_is_an_error() -> None:
    with pytest.raises(ConfigError, match="seg_widths"):
        config_from_dict(ModelConfig, {"seg_widths": [8, 8]})
    with pytest.raises(ConfigError, match="lambda1"):
        config_from_dict(ModelConfig, {"loss": {"lambda1": 0.2}})


def test_invalid_values_are_errors() -> None:
    with pytest.raises(ConfigError, match="kind"):
        config_from_dict(ModelConfig, {"kind": "bat"})
    with pytest.raises(ConfigError, match="seg_skip_layer"):
        ModelConfig(seg_skip_layer=5)
    with pytest.raises(ConfigError, match="encoder_point_widths"):
        ModelConfig(encoder_point_widths=())
    with pytest.raises(ConfigError, match="weights"):
        LossConfig(seg_weight=-1.0)
    with pytest.raises(ConfigError, match="box_aware_points"):
        LossConfig(box_aware_points="background")  # type: ignore[arg-type]


def test_round_trip_through_a_dict() -> None:
    config = config_from_dict(
        ModelConfig, {"kind": "mvanilla", "head_hidden_widths": [32], "loss": {"seg_weight": 1}}
    )
    assert config.head_hidden_widths == (32,)
    assert config.loss.seg_weight == 1.0
    assert config_from_dict(ModelConfig, config_to_dict(config)) == config
    assert config_from_dict(ModelConfig, config_to_dict(model_preset("cpu"))) == model_preset("cpu")
