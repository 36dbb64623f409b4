"""SEMIM's mixed stage as two torchrun-like gloo processes: one model, written once."""

from __future__ import annotations

import os
import socket
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

from autolabel.semi.config import semim_preset
from autolabel.semi.mixed_training import mixed_train
from autolabel.train.checkpoint import load_checkpoint
from tests.autolabel.semi.pseudo_scenes import labelled_and_pseudo

WORLD_SIZE = 2
DEADLINE_S = 300  # a rank stuck in a collective (mismatched DDP steps) fails the test instead of hanging it


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _config():
    tiny = semim_preset("tiny")
    # 16 per step over both ranks: each draws 8 (4 labelled, 4 pseudo-labelled) for 2 steps.
    train = replace(tiny.train, batch_size=16, max_steps_per_epoch=2, lr_decay_epochs=1)
    return replace(tiny, categories=("all",), train=train, mixed_init="scratch")


def _rank_main(rank: int, port: int, root: str) -> None:
    """One process as torchrun starts it: its environment, then the ordinary mixed_train()."""
    os.environ.update(
        RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(WORLD_SIZE),
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port),
    )  # fmt: skip
    config = _config()
    labelled, pseudo = labelled_and_pseudo()
    out = Path(root) / f"rank{rank}" / "semim.pt"  # a write by rank 1 would show in its own folder
    train = replace(config.mixed_config(), epochs=2)
    result = mixed_train([labelled], [pseudo], config.model, train, config, out, progress=False)
    parameters = {name: p.detach().clone() for name, p in result.model.named_parameters()}
    torch.save({"parameters": parameters, "history": list(result.history)}, Path(root) / f"result{rank}.pt")


@pytest.mark.slow
def test_two_gloo_processes_mixed_train_identical_parameters(tmp_path: Path) -> None:
    ranks = mp.spawn(_rank_main, args=(_free_port(), str(tmp_path)), nprocs=WORLD_SIZE, join=False)
    deadline = time.monotonic() + DEADLINE_S
    while not ranks.join(timeout=1):
        if time.monotonic() > deadline:
            for process in ranks.processes:
                process.kill()
            pytest.fail(f"the two ranks did not finish within {DEADLINE_S} s")

    results = [torch.load(tmp_path / f"result{rank}.pt", weights_only=True) for rank in range(WORLD_SIZE)]
    first, second = (r["parameters"] for r in results)
    assert first.keys() == second.keys() and first
    for name, tensor in first.items():
        torch.testing.assert_close(second[name], tensor, rtol=0, atol=0, msg=name)
    # The statistics are pooled over both ranks: 2 steps of 8 samples each, per rank and epoch,
    # half of them pseudo-labelled, and the cycle term had samples.
    histories = [r["history"] for r in results]
    pooled = [{k: v for k, v in row.items() if k not in ("seconds", "samples_per_s")} for row in histories[0]]
    assert pooled == [{k: v for k, v in row.items() if k not in ("seconds", "samples_per_s")} for row in histories[1]]
    assert [(row["samples"], row["steps"], row["unlabelled_samples"]) for row in pooled] == [(32, 2, 16)] * 2
    assert all(row["cycle_samples"] > 0 and row["cycle"] > 0 for row in pooled)

    assert sorted(p.name for p in (tmp_path / "rank0").iterdir()) == ["semim.csv", "semim.pt"]
    assert not (tmp_path / "rank1").exists()
    loaded = load_checkpoint(tmp_path / "rank0" / "semim.pt")
    assert loaded.meta.epoch == 2 and loaded.meta.provenance["stage"] == "semim_mixed"
    for name, tensor in loaded.model.named_parameters():  # plain names, no DDP "module." prefix
        torch.testing.assert_close(tensor, first[name], rtol=0, atol=0, msg=name)
