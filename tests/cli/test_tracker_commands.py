"""`autolabel track` / `autolabel eval` on the real KITTI mini set, through the real entry point."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from autolabel.data.kitti import read_calib, read_labels, write_labels
from autolabel.data.types import CATEGORIES
from autolabel.metrics import aggregate, evaluate_track, success
from autolabel.model.build import build_model
from autolabel.model.config import model_preset
from autolabel.train.checkpoint import TrainingData, save_checkpoint
from autolabel.train.config import TrainConfig
from cli import build_app, tracker_commands

# One torch thread: the CLI runs in the test process, and the suite shares a 2-core machine.
QUIET = ("--threads", "1")


@pytest.fixture
def cli():
    """Run the real CLI app (with `track` / `eval`) on ``args``; returns (exit code, stdout, stderr)."""
    app = build_app()
    if not any(command.name == "track" for command in app.registered_commands):
        tracker_commands.register(app)
    runner = CliRunner()

    def run(*args: str | Path) -> tuple[int, str, str]:
        result = runner.invoke(app, [str(a) for a in args])
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            raise result.exception
        return result.exit_code, result.stdout, result.stderr

    return run


def zero_motion_scores(kitti_root: Path) -> tuple[float, float, int]:
    """Success, precision and frames of 'every box stays at its first labelled box', from the metrics."""
    tracks = read_labels(kitti_root / "label_02" / "0000.txt", read_calib(kitti_root / "calib" / "0000.txt"))
    evaluations = [
        evaluate_track(t.boxes, np.tile(t.boxes[0], (len(t), 1)), track_id=t.track_id, category=t.category)
        for t in tracks
        if t.category in CATEGORIES
    ]
    report = aggregate(evaluations)
    return report.mean.success, report.mean.precision, report.mean.frames


def test_zero_baseline_round_trip_matches_the_metrics(cli, kitti_root: Path, tmp_path: Path) -> None:
    init = kitti_root / "label_02" / "0000.txt"
    code, _, err = cli("track", "--data", kitti_root, "--sequence", "0000", "--baseline", "zero",
                       "--init", init, "--out", tmp_path / "pred", "--no-progress", *QUIET)  # fmt: skip
    assert code == 0, err
    predicted = read_labels(tmp_path / "pred" / "0000.txt", read_calib(kitti_root / "calib" / "0000.txt"))
    truth = {t.track_id: t for t in read_labels(init, read_calib(kitti_root / "calib" / "0000.txt"))}
    assert {t.track_id for t in predicted} == {i for i, t in truth.items() if t.category in CATEGORIES}
    for p in predicted:
        gt = truth[p.track_id]
        np.testing.assert_array_equal(p.frames, np.arange(gt.frames[0], gt.frames[-1] + 1))
        np.testing.assert_allclose(p.boxes, np.tile(gt.boxes[0], (len(p), 1)), atol=1e-5)
        assert p.scores is not None and p.scores[0] == 1.0 and np.all((p.scores >= 0) & (p.scores <= 1))

    code, out, err = cli("eval", "--data", kitti_root, "--pred", tmp_path / "pred", "--json",
                         "--plot", tmp_path / "curves.png")  # fmt: skip
    assert code == 0, err
    result = json.loads(out)
    assert set(result) == {"mean", "per_category", "per_track"}
    expected_success, expected_precision, frames = zero_motion_scores(kitti_root)
    assert result["mean"]["frames"] == frames
    assert result["mean"]["success"] == pytest.approx(expected_success, abs=1e-6)
    assert result["mean"]["precision"] == pytest.approx(expected_precision, abs=1e-6)
    assert set(result["per_category"]) <= set(CATEGORIES)
    assert all(key.startswith("0000/") for key in result["per_track"])
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    code, table, _ = cli("eval", "--data", kitti_root, "--pred", tmp_path / "pred", "--sequence", "0000")
    assert code == 0 and "mean" in table and f"{expected_success:.2f}" in table


def test_a_missing_track_counts_as_failed(cli, kitti_root: Path, tmp_path: Path) -> None:
    init = kitti_root / "label_02" / "0000.txt"
    code, _, err = cli("track", "--data", kitti_root, "--sequence", "0000", "--baseline", "zero",
                       "--category", "Van", "--init", init, "--out", tmp_path,
                       "--no-progress", *QUIET)  # fmt: skip
    assert code == 0, err
    code, out, _ = cli("eval", "--data", kitti_root, "--pred", tmp_path, "--json")
    result = json.loads(out)
    others = {c: g for c, g in result["per_category"].items() if c != "Van"}
    assert set(others) == {
        "Pedestrian",
        "Cyclist",
    }  # sequence 0000, frames 0-9: 2 vans, 1 cyclist, 1 pedestrian
    # Every frame failed: IoU 0 still clears the 0 threshold (the field's >= convention), nothing else.
    failed = success(np.zeros(1))
    assert all(g["success"] == pytest.approx(failed) and g["precision"] == 0.0 for g in others.values())
    assert result["per_category"]["Van"]["success"] > 0.0


def test_to_end_tracks_every_object_to_the_last_frame(cli, kitti_root: Path, tmp_path: Path) -> None:
    code, _, err = cli("track", "--data", kitti_root, "--sequence", "0000", "--baseline", "icp", "--to-end",
                       "--category", "Van", "--no-ensemble", "--init", kitti_root / "label_02" / "0000.txt",
                       "--out", tmp_path, "--no-progress", *QUIET)  # fmt: skip
    assert code == 0, err
    predicted = read_labels(tmp_path / "0000.txt", read_calib(kitti_root / "calib" / "0000.txt"))
    assert predicted and all(t.frames[-1] == 9 and t.category == "Van" for t in predicted)


def test_track_with_a_checkpoint(cli, kitti_root: Path, tmp_path: Path) -> None:
    model_config = model_preset("cpu")
    torch.manual_seed(0)
    checkpoint = save_checkpoint(
        tmp_path / "tracker.ckpt",
        build_model(model_config),
        model_config,
        TrainConfig(),
        epoch=0,
        data=TrainingData(sequences=(), categories=(), pair_ids=(), fingerprint=""),
    )
    init = kitti_root / "label_02" / "0000.txt"
    code, _, err = cli("track", "--data", kitti_root, "--sequence", "0000", "--checkpoint", checkpoint,
                       "--init", init, "--out", tmp_path / "pred", "--no-progress", *QUIET)  # fmt: skip
    assert code == 0, err
    predicted = read_labels(tmp_path / "pred" / "0000.txt", read_calib(kitti_root / "calib" / "0000.txt"))
    assert len(predicted) == 4 and sum(len(t) for t in predicted) == 31
    # An untrained network moves the boxes, but keeps their sizes; every score is a confidence.
    for p in predicted:
        np.testing.assert_allclose(p.boxes[:, 3:6], np.tile(p.boxes[0, 3:6], (len(p), 1)), atol=1e-5)
        assert np.all((p.scores >= 0) & (p.scores <= 1))
    code, out, _ = cli("eval", "--data", kitti_root, "--pred", tmp_path / "pred", "--json")
    assert code == 0 and json.loads(out)["mean"]["frames"] == 31


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--checkpoint", "missing.ckpt"], "missing.ckpt"),
        (["--baseline", "zero", "--category", "Truck"], "unknown category 'Truck'"),
        (["--baseline", "zero", "--init", "EMPTY"], "empty.txt"),
        (["--baseline", "zero", "--init", "BROKEN"], "broken.txt:1"),
        ([], "exactly one of --checkpoint"),
    ],
    ids=["missing-checkpoint", "unknown-category", "init-without-boxes", "init-unreadable", "no-tracker"],
)
def test_bad_input_exits_2_naming_the_problem(
    cli, kitti_layout_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, extra: list[str], named: str
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty.txt").write_text("0 -1 DontCare -1 -1 -10 0 0 1 1 -1 -1 -1 -1000 -1000 -1000 -10\n")
    (tmp_path / "broken.txt").write_text("0 1 Car 0 0\n")
    init = kitti_layout_root / "label_02" / "0000.txt"
    if "--init" in extra:
        i = extra.index("--init") + 1
        extra[i] = str(tmp_path / ("empty.txt" if extra[i] == "EMPTY" else "broken.txt"))
    else:
        extra = [*extra, "--init", str(init)]
    code, _, err = cli(
        "track", "--data", kitti_layout_root, "--sequence", "0000", "--out", tmp_path / "pred", *extra
    )
    assert code == 2
    assert named in err
    assert not (tmp_path / "pred" / "0000.txt").exists()


def test_eval_bad_input_exits_2(cli, kitti_layout_root: Path, tmp_path: Path) -> None:
    code, _, err = cli("eval", "--data", kitti_layout_root, "--pred", tmp_path / "nowhere")
    assert code == 2 and "nowhere" in err
    (tmp_path / "0000.txt").write_text("1 2 Car\n")
    code, _, err = cli("eval", "--data", kitti_layout_root, "--pred", tmp_path)
    assert code == 2 and "0000.txt:1" in err


def test_a_first_boxes_init_file_is_followed_to_the_last_frame_with_a_note(
    cli, kitti_root: Path, tmp_path: Path
) -> None:
    """Issue 13: one box per track, no --to-end: followed to the end (not over a one-frame span), and said so."""
    calib = read_calib(kitti_root / "calib" / "0000.txt")
    vans = [t for t in read_labels(kitti_root / "label_02" / "0000.txt", calib) if t.category == "Van"]
    first = tmp_path / "first.txt"
    write_labels(first, [replace(t, frames=t.frames[:1], boxes=t.boxes[:1], scores=None) for t in vans], calib)
    code, _, err = cli("track", "--data", kitti_root, "--sequence", "0000", "--baseline", "zero", "--init", first,
                       "--out", tmp_path / "pred", "--no-progress", *QUIET)  # fmt: skip
    assert code == 0, err
    predicted = read_labels(tmp_path / "pred" / "0000.txt", calib)
    assert [t.track_id for t in predicted] == [t.track_id for t in vans]
    assert all(np.array_equal(t.frames, np.arange(v.frames[0], 10)) for t, v in zip(predicted, vans, strict=True))
    assert f"{len(vans)} of {len(vans)} tracks" in err and "followed to the sequence's last frame" in err
