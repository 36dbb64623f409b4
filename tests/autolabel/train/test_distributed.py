"""Data-parallel training with two CPU processes (gloo), as torchrun would start them."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from autolabel.errors import ConfigError
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.distributed import init_distributed, make_sampler, per_rank_batch_size, wrap_model
from autolabel.train.trainer import train
from tests.autolabel.train.scenes import synthetic_sequence, tiny_model_config, tiny_train_config

WORLD_SIZE = 2


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _rank_main(rank: int, port: int, root: str) -> None:
    """One torchrun-like process: the environment torchrun sets, then the ordinary train()."""
    os.environ.update(
        RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(WORLD_SIZE),
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
    )  # fmt: skip
    # Each rank gets its own output folder, so that a write by rank 1 would show.
    out = Path(root) / f"rank{rank}" / "model.pt"
    config = tiny_train_config()
    result = train([synthetic_sequence(n_frames=5)], "all", tiny_model_config(), config, out, progress=False)
    parameters = {name: p.detach().clone() for name, p in result.model.named_parameters()}
    torch.save({"parameters": parameters, "history": list(result.history)}, Path(root) / f"result{rank}.pt")


@pytest.mark.slow
def test_two_gloo_processes_train_identical_parameters(tmp_path: Path) -> None:
    mp.spawn(_rank_main, args=(_free_port(), str(tmp_path)), nprocs=WORLD_SIZE, join=True)

    results = [torch.load(tmp_path / f"result{rank}.pt", weights_only=True) for rank in range(WORLD_SIZE)]
    first, second = (r["parameters"] for r in results)
    assert first.keys() == second.keys() and first
    for name, tensor in first.items():
        torch.testing.assert_close(second[name], tensor, rtol=0, atol=0, msg=name)
    # The epoch statistics are reduced over both ranks: 2 steps of 4 samples each, per rank.
    assert results[0]["history"] == results[1]["history"]
    assert results[0]["history"][0]["samples"] == 16 and results[0]["history"][0]["steps"] == 2

    assert sorted(p.name for p in (tmp_path / "rank0").iterdir()) == ["model.csv", "model.pt"]
    assert not (tmp_path / "rank1").exists()
    loaded = load_checkpoint(tmp_path / "rank0" / "model.pt")
    for name, tensor in loaded.model.named_parameters():  # plain names, no DDP "module." prefix
        torch.testing.assert_close(tensor, first[name], rtol=0, atol=0, msg=name)


def test_a_single_process_is_a_world_of_one(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("RANK", "LOCAL_RANK", "WORLD_SIZE"):
        monkeypatch.delenv(name, raising=False)
    context = init_distributed("cpu")
    assert (context.rank, context.world_size, context.is_main, context.enabled) == (0, 1, True, False)
    assert not dist.is_initialized()
    model = torch.nn.Linear(2, 2)
    assert wrap_model(model, context) is model
    sampler = make_sampler(list(range(10)), context, seed=3)  # type: ignore[arg-type]
    sampler.set_epoch(1)
    order = list(sampler)
    sampler.set_epoch(1)
    assert sorted(order) == list(range(10)) and list(sampler) == order
    sampler.set_epoch(2)
    assert list(sampler) != order
    assert per_rank_batch_size(32, context) == 32


def test_batch_too_small_to_split_is_a_config_error() -> None:
    from autolabel.train.distributed import DistributedContext

    context = DistributedContext(rank=0, world_size=4, local_rank=0, device=torch.device("cpu"))
    assert per_rank_batch_size(16, context) == 4
    with pytest.raises(ConfigError, match="BatchNorm"):
        per_rank_batch_size(6, context)
