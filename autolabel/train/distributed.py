"""Data-parallel training under torchrun; a plain single process is the world of size 1.

torchrun sets RANK, LOCAL_RANK, WORLD_SIZE, MASTER_ADDR and MASTER_PORT; when WORLD_SIZE > 1
``init_distributed`` joins the process group (gloo on CPU, nccl on CUDA, one GPU per local
rank). The trainer runs the same code in both cases: it samples with a DistributedSampler of
``world_size`` replicas (one replica when alone), wraps the model in DDP only when the world
is larger than one, and writes logs and checkpoints on rank 0 only.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Literal

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import Dataset, DistributedSampler

from autolabel.errors import ConfigError


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands: rank among world_size processes, and its torch device."""

    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        """Rank 0: the process that logs, shows progress and writes checkpoints."""
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def resolve_device(device: str, local_rank: int = 0) -> torch.device:
    """The torch device: "auto" is CUDA (this local rank's GPU) when available, else CPU."""
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda":
        device = f"cuda:{local_rank}"
    resolved = torch.device(device)
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {device!r} requested but CUDA is not available")
    return resolved


def init_distributed(device: str = "auto") -> DistributedContext:
    """Join torchrun's process group when WORLD_SIZE > 1; else a context of one process.

    Joining twice (a process group already exists) reuses it.
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    resolved = resolve_device(device, local_rank)
    if world_size > 1:
        if resolved.type == "cuda":
            torch.cuda.set_device(resolved)
        if not dist.is_initialized():
            backend = "nccl" if resolved.type == "cuda" else "gloo"
            dist.init_process_group(backend=backend, init_method="env://", rank=rank, world_size=world_size)
    return DistributedContext(rank=rank, world_size=world_size, local_rank=local_rank, device=resolved)


def shutdown_distributed(context: DistributedContext) -> None:
    """Leave the process group (only if this context joined one)."""
    if context.enabled and dist.is_initialized():
        dist.destroy_process_group()


def make_sampler(dataset: Dataset, context: DistributedContext, seed: int) -> DistributedSampler:
    """Shuffling sampler over this rank's share; call ``set_epoch`` before each epoch.

    Used alone too (one replica): the order is then ``randperm`` seeded by seed + epoch, so a
    resumed run visits the pairs in the order an uninterrupted one would.
    """
    return DistributedSampler(
        dataset, num_replicas=context.world_size, rank=context.rank, shuffle=True, seed=seed, drop_last=False
    )


def wrap_model(model: nn.Module, context: DistributedContext, find_unused_parameters: bool = False) -> nn.Module:
    """DDP around ``model`` (already on context.device) in a distributed run; else the model itself."""
    if not context.enabled:
        return model
    device_ids = [context.device.index] if context.device.type == "cuda" else None
    return DistributedDataParallel(model, device_ids=device_ids, find_unused_parameters=find_unused_parameters)


def unwrap_model(model: nn.Module) -> nn.Module:
    """The network inside a DDP wrapper (what checkpoints and trackers use)."""
    return model.module if isinstance(model, DistributedDataParallel) else model


def all_reduce(values: torch.Tensor, context: DistributedContext, op: Literal["sum", "max"]) -> torch.Tensor:
    """Element-wise sum or max of ``values`` over all ranks (a copy of ``values`` when alone)."""
    reduced = values.clone()
    if context.enabled:
        dist.all_reduce(reduced, op=dist.ReduceOp.SUM if op == "sum" else dist.ReduceOp.MAX)
    return reduced


def barrier(context: DistributedContext) -> None:
    """Wait for every rank (no-op when alone)."""
    if not context.enabled:
        return
    if context.device.type == "cuda":
        dist.barrier(device_ids=[context.device.index])  # nccl must know the rank's GPU
    else:
        dist.barrier()


def per_rank_batch_size(batch_size: int, context: DistributedContext) -> int:
    """The share of the global batch each rank loads; ConfigError when it would be < 2."""
    share = batch_size // context.world_size
    if share < 2:
        raise ConfigError(
            f"batch size {batch_size} over {context.world_size} processes leaves {share} per process; "
            "BatchNorm needs at least 2"
        )
    return share
