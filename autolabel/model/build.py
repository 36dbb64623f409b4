"""The one place that turns a ModelConfig into a network and its criterion (no registry)."""

from __future__ import annotations

from torch import nn

from autolabel.errors import ConfigError
from autolabel.model.config import ModelConfig
from autolabel.model.loss import TrackingCriterion
from autolabel.model.m2track import M2Track
from autolabel.model.mvanilla import MVanilla


def build_model(config: ModelConfig) -> nn.Module:
    """The network of ``config.kind``: M2Track or MVanilla, ``forward(ModelInputs) -> TrackerOutput``."""
    if config.kind == "m2track":
        return M2Track(config)
    if config.kind == "mvanilla":
        return MVanilla(config)
    raise ConfigError(f"ModelConfig.kind: unknown model kind {config.kind!r}")


def build_criterion(config: ModelConfig) -> TrackingCriterion:
    """The loss of eq. (loss_full) with ``config.loss``'s weights; it serves both model kinds."""
    return TrackingCriterion(config.loss)
