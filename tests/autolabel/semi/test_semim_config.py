"""SemimConfig: the paper's defaults, the presets, the stage configs and strict construction."""

from __future__ import annotations

from dataclasses import replace

import pytest

from autolabel.config import config_from_dict, config_to_dict
from autolabel.errors import ConfigError
from autolabel.model.config import model_preset
from autolabel.refine.offline_labeller import OfflineLabellerConfig
from autolabel.semi.config import SemimConfig, semim_config, semim_preset
from autolabel.train.config import train_preset


def test_defaults_are_the_papers() -> None:
    config = SemimConfig()
    assert (config.pretrain_epochs, config.mixed_epochs) == (60, 60)
    assert (config.unlabelled_weight, config.cycle_weight, config.grad_clip_norm) == (0.1, 0.1, 1.0)
    assert (config.motion_augment.probability, config.motion_augment.gamma) == (0.5, 1.25)
    assert config.mode == "semi" and not config.gt_motion_augment and not config.labelled_cycle
    assert config.pseudo_min_confidence is None  # the paper trains on every pseudo box
    # The departures: pseudo labels from the offline labeller, not the raw forward tracker,
    # each weighing lambda x its confidence; the "paper" preset is the paper's exactly.
    assert config.pseudo_labeller == "offline" and config.offline_labeller == OfflineLabellerConfig()
    assert config.pseudo_weighting == "confidence"
    paper = semim_preset("paper")
    assert (paper.pseudo_labeller, paper.pseudo_weighting, paper.pseudo_min_confidence) == ("forward", "uniform", None)
    assert paper == replace(config, pseudo_labeller="forward", pseudo_weighting="uniform")
    assert config.model == model_preset("paper") and config.train == train_preset("paper")


def test_stage_configs_take_the_stage_epochs_and_only_the_mixed_stage_clips() -> None:
    config = semim_preset("cpu")
    assert config.model == model_preset("cpu") and config.train.batch_size == 32
    pretrain, mixed = config.pretrain_config(), config.mixed_config()
    assert (pretrain.epochs, mixed.epochs) == (30, 30)
    assert pretrain.grad_clip_norm is None and mixed.grad_clip_norm == 1.0
    assert pretrain.lr == mixed.lr == config.train.lr == 3e-3
    slower = replace(config, mixed_lr=3e-4)
    assert slower.mixed_config().lr == 3e-4 and slower.pretrain_config().lr == 3e-3  # the mixed stage's only
    assert replace(slower.mixed_config(), lr=3e-3) == mixed
    assert config.pseudo_min_confidence is None and config.pseudo_weighting == "confidence"
    assert config.pseudo_labeller == "offline"


def test_tiny_preset_is_small() -> None:
    tiny = semim_preset("tiny", kind="mvanilla")
    assert tiny.model.kind == "mvanilla" and tiny.model.points_per_frame == 64
    assert tiny.train.max_steps_per_epoch == 2 and tiny.train.threads == 1
    assert tiny.pretrain_epochs == tiny.mixed_epochs == 1


def test_round_trip_and_errors() -> None:
    config = semim_preset("tiny")
    assert config_from_dict(SemimConfig, config_to_dict(config)) == config
    assert config_from_dict(SemimConfig, {"motion_augment": {"probability": 0.3}}).motion_augment.probability == 0.3
    with pytest.raises(ConfigError, match="unknown key"):
        config_from_dict(SemimConfig, {"lambda": 0.2})
    with pytest.raises(ConfigError, match="mode"):
        SemimConfig(mode="online")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="categories"):
        SemimConfig(categories=("Truck",))
    with pytest.raises(ConfigError, match="mixed_epochs"):
        SemimConfig(mixed_epochs=0)
    with pytest.raises(ConfigError, match="cycle_weight"):
        SemimConfig(cycle_weight=-0.1)
    with pytest.raises(ConfigError, match="grad_clip_norm"):
        SemimConfig(grad_clip_norm=0.0)
    with pytest.raises(ConfigError, match="mixed_lr"):
        config_from_dict(SemimConfig, {"mixed_lr": 0})
    with pytest.raises(ConfigError, match="pseudo_min_confidence"):
        SemimConfig(pseudo_min_confidence=1.5)
    with pytest.raises(ConfigError, match="pseudo_labeller.*'online'"):
        SemimConfig(pseudo_labeller="online")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="pseudo_weighting.*'score'"):
        config_from_dict(SemimConfig, {"pseudo_weighting": "score"})
    with pytest.raises(ConfigError, match="unknown key.*'floor'"):
        config_from_dict(SemimConfig, {"offline_labeller": {"floor": 0.3}})
    with pytest.raises(ConfigError, match="agreement_scale_m"):
        config_from_dict(SemimConfig, {"offline_labeller": {"agreement_scale_m": 0}})
    chosen = config_from_dict(SemimConfig, {"pseudo_labeller": "forward", "pseudo_weighting": "confidence",
                                            "offline_labeller": {"backward": False}})  # fmt: skip
    assert (chosen.pseudo_labeller, chosen.pseudo_weighting, chosen.offline_labeller.backward) == (
        "forward", "confidence", False)
    assert config_from_dict(SemimConfig, config_to_dict(chosen)) == chosen
    with pytest.raises(ConfigError, match="unknown SEMIM preset"):
        semim_preset("gpu")
    assert SemimConfig(categories=("all",), grad_clip_norm=None).grad_clip_norm is None


def test_semim_config_merges_nested_overrides_over_the_preset_and_refuses_unknown_keys() -> None:
    config = semim_config("tiny", {"mixed_epochs": 3, "train": {"batch_size": 4}, "categories": ["Car", "Van"]})
    assert (config.mixed_epochs, config.train.batch_size, config.categories) == (3, 4, ("Car", "Van"))
    assert config.train.max_steps_per_epoch == 2 and config.model.points_per_frame == 64  # the rest: tiny's
    with pytest.raises(ConfigError, match="unknown key"):
        semim_config("tiny", {"train": {"bogus": 1}})
    with pytest.raises(ConfigError, match="unknown SEMIM preset"):
        semim_config("huge")  # type: ignore[arg-type]


def test_pseudo_labels_are_auto_labels_only_from_the_default_offline_labeller_over_every_category() -> None:
    config = SemimConfig(categories=("Car", "Van"))
    assert config.pseudo_labels_are_auto_labels(["Car"]) and config.pseudo_labels_are_auto_labels(["Car", "Van"])
    assert config.pseudo_labels_are_auto_labels([])
    assert not config.pseudo_labels_are_auto_labels(["Car", "Pedestrian"])  # the pedestrian was not pseudo-labelled
    assert SemimConfig(categories=("all",)).pseudo_labels_are_auto_labels(["Car", "Cyclist", "Pedestrian", "Van"])
    for labeller in ("forward", "registration"):  # another labeller than auto-labelling's
        assert not replace(config, pseudo_labeller=labeller).pseudo_labels_are_auto_labels(["Car"])
    unfused = replace(config.offline_labeller, backward=False)
    assert not replace(config, offline_labeller=unfused).pseudo_labels_are_auto_labels(["Car"])
