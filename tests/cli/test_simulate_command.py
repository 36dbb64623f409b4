"""`autolabel simulate` writes the KITTI tracking layout that autolabel.data.kitti reads back."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from autolabel.data.kitti import read_kitti_sequence
from autolabel.sim.config import SimConfig
from autolabel.sim.scenario import build_scenario
from autolabel.sim.simulate import SweepRenderer, ground_truth_tracks, sequence_seed
from cli import build_app

app = build_app()

runner = CliRunner()


def simulate(out: Path, *options: str) -> tuple[int, str]:
    result = runner.invoke(app, ["simulate", "--out", str(out), "--frames", "3", "--seed", "7", *options])
    return result.exit_code, result.output


def test_writes_kitti_layout_that_reads_back_with_the_same_boxes_and_points(tmp_path: Path) -> None:
    code, output = simulate(tmp_path / "sim", "--sequences", "2")
    assert code == 0, output
    root = tmp_path / "sim"
    for folder in ("velodyne/0000", "velodyne/0001", "label_02", "calib", "times"):
        assert (root / folder).exists()
    assert sorted(p.name for p in (root / "velodyne" / "0001").iterdir()) == ["000000.bin", "000001.bin", "000002.bin"]

    read = read_kitti_sequence(root, "0000")
    scenario = build_scenario(replace(SimConfig(), n_frames=3), sequence_seed(7, 0))
    expected = ground_truth_tracks(scenario)
    assert len(read.sequence) == 3
    assert [(t.track_id, t.category) for t in read.tracks] == [(t.track_id, t.category) for t in expected]
    for got, want in zip(read.tracks, expected, strict=True):
        np.testing.assert_array_equal(got.frames, want.frames)
        np.testing.assert_allclose(got.boxes[:, :6], want.boxes[:, :6], atol=2e-6)
        np.testing.assert_allclose(np.cos(got.boxes[:, 6] - want.boxes[:, 6]), 1.0, atol=1e-9)
    renderer = SweepRenderer(scenario)
    for frame in read.sequence:
        np.testing.assert_array_equal(frame.points, renderer.points(frame.index))
        assert frame.timestamp == np.float64(frame.index * 0.1)


def test_same_seed_same_files(tmp_path: Path) -> None:
    for name in ("a", "b"):
        code, output = simulate(tmp_path / name, "--sequences", "1")
        assert code == 0, output
    files_a = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) == 6  # 3 sweeps, labels, calib, times
    for rel in files_a:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_categories_option_and_bad_input(tmp_path: Path) -> None:
    code, output = simulate(tmp_path / "people", "--sequences", "1", "--categories", "Pedestrian,Cyclist")
    assert code == 0, output
    categories = {t.category for t in read_kitti_sequence(tmp_path / "people", "0000").tracks}
    assert categories and categories <= {"Pedestrian", "Cyclist"}

    code, output = simulate(tmp_path / "bad", "--sequences", "1", "--categories", "Truck")
    assert code == 2 and "Truck" in output
    assert not (tmp_path / "bad").exists()

    config = tmp_path / "sim.json"
    config.write_text('{"traffic": {"label_range_m": 40.0, "lanes": 3}}')
    code, output = simulate(tmp_path / "bad", "--config", str(config))
    assert code == 2 and "lanes" in output and str(config) in output
