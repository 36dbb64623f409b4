"""Numerics of a training run: deterministic kernels and the autocast dtype (bf16 / fp16 / none)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from autolabel.train.config import TrainConfig


@contextlib.contextmanager
def deterministic_mode(enabled: bool) -> Iterator[None]:
    """Deterministic kernels while training (warn-only where torch has none); restores the old mode."""
    previous = (
        torch.are_deterministic_algorithms_enabled(),
        torch.is_deterministic_algorithms_warn_only_enabled(),
    )
    cudnn = (torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic)
    if enabled:
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = False, True
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(previous[0], warn_only=previous[1])
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = cudnn


def cpu_has_native_bf16() -> bool:
    """The start-up probe: does oneDNN run bfloat16 natively here (AVX512-BF16 / AMX)?"""
    return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())


def autocast_dtype(config: TrainConfig, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of a run, None for full precision.

    CUDA: with ``amp``, bfloat16 (float16 on GPUs without it) or float16 as ``amp_dtype`` says.
    CPU: bfloat16 when ``cpu_bf16`` and the probe finds native bf16 kernels; never float16.
    """
    if device.type == "cpu":
        return torch.bfloat16 if config.cpu_bf16 and cpu_has_native_bf16() else None
    if device.type != "cuda" or not config.amp:
        return None
    if config.amp_dtype == "bfloat16" and torch.cuda.is_bf16_supported():
        return torch.bfloat16
    return torch.float16
