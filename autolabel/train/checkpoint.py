"""Self-describing tracker checkpoints: a network can be rebuilt and resumed from the file alone.

One ``torch.save`` dict (read back with ``weights_only=True``: plain containers and tensors,
no pickled classes):

    format, version        "autolabel-tracker", CHECKPOINT_VERSION
    model_config           ModelConfig as a dict (config_to_dict)
    train_config           TrainConfig as a dict
    model_state            the network's state_dict (never DDP's "module." names)
    epoch                  epochs completed (1-based; 0 = untrained)
    data                   sequences, categories, pair ids and their fingerprint
    metrics, history       the last epoch's numbers and one row per epoch (the CSV log)
    optimizer_state, scheduler_state, scaler_state   for resuming (None when absent)
    provenance             free-form lineage (plain containers), e.g. SEMIM's parent model and round
    created_at, torch_version

Files are written to a temporary name beside the target and renamed into place, so a reader
never sees half a checkpoint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch
from torch import nn

from autolabel.atomic_file import atomic_writer
from autolabel.config import config_from_dict, config_to_dict
from autolabel.errors import ConfigError, InputError
from autolabel.model.build import build_model
from autolabel.model.config import ModelConfig
from autolabel.network_tracker import NetworkTracker
from autolabel.search_region import SearchRegionConfig
from autolabel.train.config import TrainConfig
from autolabel.train.pairs import PairSpec, data_fingerprint

CHECKPOINT_FORMAT = "autolabel-tracker"
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class TrainingData:
    """What a model was trained on: sequence names, categories and the pair ids (PairSpec.pair_id)."""

    sequences: tuple[str, ...]
    categories: tuple[str, ...]
    pair_ids: tuple[str, ...]
    fingerprint: str

    @classmethod
    def from_specs(cls, specs: Sequence[PairSpec], categories: Sequence[str]) -> TrainingData:
        return cls(
            sequences=tuple(sorted({spec.sequence_name for spec in specs})),
            categories=tuple(categories),
            pair_ids=tuple(spec.pair_id for spec in specs),
            fingerprint=data_fingerprint(specs),
        )


@dataclass(frozen=True)
class CheckpointMeta:
    """Everything in a checkpoint besides the network and its two configs."""

    epoch: int
    data: TrainingData
    metrics: dict[str, float] = field(default_factory=dict)
    history: tuple[dict[str, float], ...] = ()
    optimizer_state: dict[str, Any] | None = None
    scheduler_state: dict[str, Any] | None = None
    scaler_state: dict[str, Any] | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    created_at: str = ""
    torch_version: str = ""


@dataclass
class LoadedCheckpoint:
    """A checkpoint read back: the rebuilt network (eval mode, on the requested device) and its record."""

    model: nn.Module
    model_config: ModelConfig
    train_config: TrainConfig
    meta: CheckpointMeta

    @property
    def search_config(self) -> SearchRegionConfig:
        """The search region the network was trained on (what a tracker must feed it)."""
        n = self.model_config.points_per_frame
        return replace(self.train_config.search, n_prev=n, n_cur=n)


def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    model_config: ModelConfig,
    train_config: TrainConfig,
    *,
    epoch: int,
    data: TrainingData,
    metrics: Mapping[str, float] | None = None,
    history: Sequence[Mapping[str, float]] = (),
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: torch.optim.lr_scheduler.LRScheduler | None = None,
    scaler: torch.amp.GradScaler | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> Path:
    """Write the checkpoint atomically (temporary file, fsync, rename); returns ``path``.

    provenance: where the model comes from beyond its data (plain str / number / list / dict
    values only, which ``weights_only`` loading accepts), read back as ``CheckpointMeta.provenance``.
    """
    path = Path(path)
    state = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "model_config": config_to_dict(model_config),
        "train_config": config_to_dict(train_config),
        "model_state": {name: tensor.detach().cpu() for name, tensor in model.state_dict().items()},
        "epoch": int(epoch),
        "data": {
            "sequences": list(data.sequences),
            "categories": list(data.categories),
            "pair_ids": list(data.pair_ids),
            "fingerprint": data.fingerprint,
        },
        "metrics": {str(k): float(v) for k, v in (metrics or {}).items()},
        "history": [dict(row) for row in history],
        "optimizer_state": optimizer.state_dict() if optimizer is not None else None,
        "scheduler_state": scheduler.state_dict() if scheduler is not None else None,
        "scaler_state": scaler.state_dict() if scaler is not None and scaler.is_enabled() else None,
        "provenance": dict(provenance or {}),
        "created_at": datetime.now(UTC).isoformat(timespec="seconds"),
        "torch_version": str(torch.__version__),
    }
    with atomic_writer(path, "wb") as handle:
        torch.save(state, handle)
    return path


def load_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> LoadedCheckpoint:
    """Rebuild the network of a checkpoint written by ``save_checkpoint``; InputError when it is not one."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint file")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises RuntimeError, UnpicklingError, EOFError, ... on bad files
        raise InputError(path, f"not a readable torch checkpoint ({type(error).__name__}: {error})") from error
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise InputError(path, f"not an autolabel tracker checkpoint (no format {CHECKPOINT_FORMAT!r})")
    if state.get("version") != CHECKPOINT_VERSION:
        raise InputError(
            path, f"checkpoint version {state.get('version')!r}; this code reads version {CHECKPOINT_VERSION}"
        )
    try:
        model_config = config_from_dict(ModelConfig, state["model_config"])
        train_config = config_from_dict(TrainConfig, state["train_config"])
        model = build_model(model_config)
        model.load_state_dict(state["model_state"])
        data = TrainingData(
            sequences=tuple(state["data"]["sequences"]),
            categories=tuple(state["data"]["categories"]),
            pair_ids=tuple(state["data"]["pair_ids"]),
            fingerprint=str(state["data"]["fingerprint"]),
        )
    except (ConfigError, KeyError, RuntimeError, TypeError) as error:
        raise InputError(path, f"inconsistent checkpoint: {error}") from error
    meta = CheckpointMeta(
        epoch=int(state["epoch"]),
        data=data,
        metrics=dict(state.get("metrics") or {}),
        history=tuple(state.get("history") or ()),
        optimizer_state=state.get("optimizer_state"),
        scheduler_state=state.get("scheduler_state"),
        scaler_state=state.get("scaler_state"),
        provenance=dict(state.get("provenance") or {}),
        created_at=str(state.get("created_at", "")),
        torch_version=str(state.get("torch_version", "")),
    )
    return LoadedCheckpoint(model.to(device).eval(), model_config, train_config, meta)


def load_tracker(path: str | Path, device: str = "cpu") -> NetworkTracker:
    """The network saved at ``path`` with the search region it was trained on, ready on ``device``.

    InputError when the file is missing or is not an autolabel tracker checkpoint.
    """
    loaded = load_checkpoint(path, device)
    return NetworkTracker(loaded.model, loaded.search_config, device)


def restore_training_state(
    meta: CheckpointMeta,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    scaler: torch.amp.GradScaler | None = None,
) -> None:
    """Load the optimiser, scheduler (and gradient scaler) states saved in ``meta`` to resume."""
    if meta.optimizer_state is not None:
        optimizer.load_state_dict(meta.optimizer_state)
    if meta.scheduler_state is not None:
        scheduler.load_state_dict(meta.scheduler_state)
    if scaler is not None and scaler.is_enabled() and meta.scaler_state is not None:
        scaler.load_state_dict(meta.scaler_state)
