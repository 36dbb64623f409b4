"""`autolabel pretrain` on a tiny budget: it trains, scores and writes a self-describing checkpoint."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from autolabel.data.types import CATEGORIES
from autolabel.train.checkpoint import load_checkpoint
from cli import build_app

TINY = ("--steps", "2", "--epochs", "1", "--sequences", "1", "--frames", "6", "--eval-sequences", "1",
        "--eval-frames", "4", "--quick-frames", "3", "--no-progress")  # fmt: skip


@pytest.mark.slow
def test_a_tiny_pretrain_writes_weights_configs_fingerprints_and_metrics(tmp_path: Path) -> None:
    out = tmp_path / "m.pt"
    result = CliRunner().invoke(build_app(), ["pretrain", "--out", str(out), *TINY])
    assert result.exit_code == 0, result.output
    assert re.search(rf"{re.escape(str(out))}: \d+\.\d MB in \d+ s; loss ", result.stdout), result.stdout
    assert "heldout_success" in result.stdout
    loaded = load_checkpoint(out)
    meta = loaded.meta
    assert (meta.epoch, meta.data.categories, meta.optimizer_state) == (1, CATEGORIES, None)
    assert meta.history[-1]["steps"] == 2 and meta.metrics["loss"] > 0
    for prefix in ("quick", "heldout"):
        assert 0 <= meta.metrics[f"{prefix}_success"] <= 100 and meta.metrics[f"{prefix}_median_one_step_error_m"] > 0
    assert meta.metrics["quick_frames"] < meta.metrics["heldout_frames"]  # 3 sweeps, then 4
    recipe = meta.provenance["recipe"]
    assert (recipe["steps"], recipe["train_frames"], recipe["quick_frames"], recipe["threads"]) == (2, 6, 3, 1)
    assert meta.provenance["code"]["commit"] != "" and meta.provenance["eval_set_sha256"].startswith("sha256:")


def test_an_out_folder_exits_2_with_one_line(tmp_path: Path) -> None:
    result = CliRunner().invoke(build_app(), ["pretrain", "--out", str(tmp_path), *TINY])
    assert result.exit_code == 2 and result.stderr.strip().count("\n") == 0
    assert "is a folder; --out names the checkpoint file" in result.stderr


@pytest.mark.parametrize(("option", "value"), [("--steps", "0"), ("--frames", "1"), ("--threads", "0")])
def test_a_budget_or_size_below_its_minimum_exits_2(tmp_path: Path, option: str, value: str) -> None:
    result = CliRunner().invoke(build_app(), ["pretrain", "--out", str(tmp_path / "m.pt"), option, value])
    assert result.exit_code == 2 and option in result.stderr and not (tmp_path / "m.pt").exists()
