"""`autolabel train` end to end: KITTI-layout data in, a checkpoint that `autolabel track` uses out."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from autolabel.data.kitti import read_calib, read_labels, write_kitti_sequence
from autolabel.data.kitti_calib import default_calib
from autolabel.train.checkpoint import load_checkpoint
from cli import main
from tests.autolabel.train.scenes import synthetic_sequence

REPO = Path(__file__).resolve().parents[2]
TINY = (
    "--preset", "cpu", "--epochs", "1", "--points", "128", "--batch-size", "8", "--steps-per-epoch", "2",
    "--threads", "1", "--no-progress",
)  # fmt: skip
"""The cpu preset cut down to 2 steps of 8 pairs on 128 points per frame, one thread."""


@pytest.fixture(scope="module")
def kitti_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A KITTI tracking root holding one synthetic sequence "0000" (6 frames, 2 cars, 1 pedestrian)."""
    root = tmp_path_factory.mktemp("kitti")
    labelled = synthetic_sequence(n_frames=6)
    write_kitti_sequence(root, "0000", labelled.sequence, labelled.tracks, default_calib())
    return root


@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]):
    """Run the real `autolabel` entry point with ``args``; -> (exit code, stdout, stderr)."""

    def run(*args: str | Path) -> tuple[int, str, str]:
        monkeypatch.setattr(sys, "argv", ["autolabel", *map(str, args)])
        with pytest.raises(SystemExit) as exit_info:
            main()
        captured = capsys.readouterr()
        return int(exit_info.value.code or 0), captured.out, captured.err

    return run


def test_train_then_track_with_the_checkpoint(cli, kitti_dir: Path, tmp_path: Path) -> None:
    checkpoint = tmp_path / "car.pt"
    code, out, err = cli("train", "--data", kitti_dir, "--category", "Car", "--out", checkpoint, *TINY)
    assert code == 0, err
    assert f"{checkpoint}: epoch 1" in out
    loaded = load_checkpoint(checkpoint)
    assert loaded.model_config.kind == "m2track" and loaded.model_config.points_per_frame == 128
    assert loaded.meta.data.sequences == ("0000",) and loaded.meta.data.categories == ("Car",)
    assert all(pair_id.startswith("0000/") for pair_id in loaded.meta.data.pair_ids)
    assert (tmp_path / "car.csv").read_text().splitlines()[0].startswith("epoch,loss,")

    init = kitti_dir / "label_02" / "0000.txt"
    code, _, err = cli("track", "--data", kitti_dir, "--sequence", "0000", "--init", init,
                       "--out", tmp_path / "pred", "--checkpoint", checkpoint, "--category", "Car",
                       "--no-progress")  # fmt: skip
    assert code == 0, err
    predicted = read_labels(tmp_path / "pred" / "0000.txt", read_calib(kitti_dir / "calib" / "0000.txt"))
    assert sorted(t.track_id for t in predicted) == [0, 1]
    assert all(len(t) == 6 for t in predicted)

    # Resuming continues the numbering: epoch 2 of 2, from the checkpoint's own configs.
    code, out, err = cli("train", "--data", kitti_dir, "--category", "Car", "--out", checkpoint,
                         "--resume", checkpoint, "--epochs", "2", "--no-progress")  # fmt: skip
    assert code == 0, err
    assert load_checkpoint(checkpoint).meta.epoch == 2
    assert [row.split(",")[0] for row in (tmp_path / "car.csv").read_text().splitlines()[1:]] == ["1", "2"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--category", "Truck"), "unknown category"),
        (("--category", "Car", "--sequences", "0042"), "no sweeps"),
        (("--category", "Car", "--resume", "absent.pt"), "no such checkpoint"),
        (("--category", "Car", "--batch-size", "1"), "batch_size"),
    ],
)
def test_bad_input_exits_2(cli, kitti_dir: Path, tmp_path: Path, args: tuple[str, ...], message: str) -> None:
    code, _, err = cli("train", "--data", kitti_dir, "--out", tmp_path / "m.pt", "--no-progress", *args)
    assert code == 2
    assert message in err
    assert not (tmp_path / "m.pt").exists()


def test_missing_data_folder_exits_2(cli, tmp_path: Path) -> None:
    code, _, err = cli("train", "--data", tmp_path / "nowhere", "--category", "all", "--out", tmp_path / "m.pt")
    assert code == 2 and "no such KITTI root" in err


@pytest.mark.slow
def test_torchrun_runs_the_same_command_with_two_processes(kitti_dir: Path, tmp_path: Path) -> None:
    checkpoint = tmp_path / "ddp.pt"
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
        "-m", "cli.train_command",
        "--data", str(kitti_dir), "--category", "all", "--out", str(checkpoint), *TINY,
    ]  # fmt: skip
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.count(f"{checkpoint}: epoch 1") == 1  # rank 0 alone reports
    history = load_checkpoint(checkpoint).meta.history
    assert len(history) == 1 and history[0]["samples"] == 16  # 2 steps x 2 processes x 4 pairs
