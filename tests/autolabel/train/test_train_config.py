"""TrainConfig: the presets, bf16 autocast on CPU, and strict construction from mappings."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from autolabel.config import config_from_dict
from autolabel.errors import ConfigError
from autolabel.model.build import build_criterion, build_model
from autolabel.train.config import TrainConfig, train_preset
from autolabel.train.engine import train_one_epoch
from autolabel.train.objective import SupervisedObjective
from autolabel.train.precision import autocast_dtype, cpu_has_native_bf16
from tests.autolabel.model.synthetic_pairs import synthetic_pair
from tests.autolabel.train.scenes import tiny_model_config

CPU = torch.device("cpu")


def test_cpu_presets_ask_for_bf16_and_the_probe_decides() -> None:
    for name in ("cpu", "cpu-wide"):
        config = train_preset(name)
        assert config.cpu_bf16 and config.batch_size == 32 and config.device == "cpu"
        expected = torch.bfloat16 if cpu_has_native_bf16() else None
        assert autocast_dtype(config, CPU) == expected
    # Off unless asked for: the default (the paper's GPU recipe) and float16 never run on a CPU.
    assert autocast_dtype(TrainConfig(), CPU) is None
    assert autocast_dtype(replace(TrainConfig(), amp_dtype="float16"), CPU) is None


def test_the_probe_gates_bf16(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("autolabel.train.precision.cpu_has_native_bf16", lambda: False)
    assert autocast_dtype(train_preset("cpu"), CPU) is None


def test_unknown_key_and_preset_are_errors() -> None:
    with pytest.raises(ConfigError, match="cpu_amp"):
        config_from_dict(TrainConfig, {"cpu_amp": True})
    with pytest.raises(ConfigError, match="unknown training preset"):
        train_preset("gpu")


def test_a_bf16_step_trains_like_fp32() -> None:
    """Under bf16 autocast the loss stays finite, is computed in float32 and falls as in fp32."""
    config = tiny_model_config()
    inputs, targets = synthetic_pair(batch=8, points_per_frame=32, seed=5)
    finals = {}
    for dtype in (None, torch.bfloat16):
        torch.manual_seed(0)
        model, criterion = build_model(config), build_criterion(config)
        optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
        scaler = torch.amp.GradScaler("cpu", enabled=False)
        objective = SupervisedObjective(criterion)
        stats = [
            train_one_epoch(model, objective, [(inputs, targets)], optimizer, CPU, scaler, epoch, False,
                            amp_dtype=dtype)  # fmt: skip
            for epoch in range(15)
        ]
        assert stats[-1].losses["loss"] < 0.7 * stats[0].losses["loss"]
        finals[dtype] = stats[-1].losses["loss"]
    assert finals[torch.bfloat16] == pytest.approx(finals[None], rel=0.25)
