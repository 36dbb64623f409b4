"""`autolabel ingest` through the typer app: summaries, exit code 2 on bad input, default store root."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from click.testing import Result
from typer.testing import CliRunner

from cli import build_app
from storage.connection import connect
from storage.layout import open_store
from tests.autolabel.data.test_av2 import copy_log
from tests.storage.samples import assert_store_empty, small_kitti_root, write_json_only_mcap

app = build_app()

runner = CliRunner()


def ingest(*args: str) -> Result:
    return runner.invoke(app, ["ingest", "--no-progress", *args])


@pytest.fixture
def small_root(kitti_layout_root: Path, tmp_path: Path) -> Path:
    return small_kitti_root(kitti_layout_root, tmp_path / "kitti")


def test_kitti_ingest_prints_a_summary(small_root: Path, tmp_path: Path) -> None:
    store_root = tmp_path / "store"
    result = ingest(
        "--format", "kitti", "--src", str(small_root), "--dataset", "kitti", "--store", str(store_root)
    )
    assert result.exit_code == 0, result.output
    assert "0000: written: 3 frames, 6000 points" in result.stdout
    assert "1 sequences (1 written, 0 replaced, 0 unchanged)" in result.stdout
    conn = connect(open_store(store_root))
    assert conn.execute("SELECT count(*) FROM frames WHERE dataset = 'kitti'").fetchone() == (3,)

    again = ingest(
        "--format", "kitti", "--src", str(small_root), "--dataset", "kitti", "--store", str(store_root)
    )
    assert again.exit_code == 0 and "0000: unchanged" in again.stdout
    assert conn.execute("SELECT count(*) FROM frames").fetchone() == (3,)


def test_default_store_root_is_data_store(
    small_root: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    result = ingest("--format", "kitti", "--src", str(small_root), "--dataset", "kitti")
    assert result.exit_code == 0, result.output
    assert (
        tmp_path / "data" / "store" / "sequences" / "dataset=kitti" / "sequence=0000" / "unit=ingest"
    ).is_dir()


def test_mcap_ingest(mcap_dir: Path, tmp_path: Path) -> None:
    source = mcap_dir / "ouster-os1-64-ros2.mcap"
    args = ["--format", "mcap", "--src", str(source), "--dataset", "ouster", "--store", str(tmp_path / "s")]
    result = ingest(*args, "--sequence", "lab")
    assert result.exit_code == 0, result.output
    assert "lab: written: 2 frames" in result.stdout and "(0, 0, 0) points dropped" in result.stdout


def test_bad_label_line_exits_2_naming_file_and_line(small_root: Path, tmp_path: Path) -> None:
    labels = small_root / "label_02" / "0000.txt"
    lines = labels.read_text().splitlines()
    lines[3] = " ".join(lines[3].split()[:12])
    labels.write_text("\n".join(lines) + "\n")
    store_root = tmp_path / "store"
    result = ingest(
        "--format", "kitti", "--src", str(small_root), "--dataset", "kitti", "--store", str(store_root)
    )
    assert result.exit_code == 2
    assert f"error: {labels}:4: expected 17 or 18 columns, got 12" in result.stderr
    assert_store_empty(open_store(store_root))


def test_truncated_sweep_exits_2(small_root: Path, tmp_path: Path) -> None:
    sweep = small_root / "velodyne" / "0000" / "000001.bin"
    os.truncate(sweep, sweep.stat().st_size - 3)
    store_root = tmp_path / "store"
    result = ingest(
        "--format", "kitti", "--src", str(small_root), "--dataset", "kitti", "--store", str(store_root)
    )
    assert result.exit_code == 2 and str(sweep) in result.stderr
    assert_store_empty(open_store(store_root))


def test_mcap_without_clouds_exits_2(tmp_path: Path) -> None:
    path = write_json_only_mcap(tmp_path / "status.mcap")
    store_root = tmp_path / "store"
    result = ingest("--format", "mcap", "--src", str(path), "--dataset", "d", "--store", str(store_root))
    assert result.exit_code == 2 and f"error: {path}: no point-cloud topic" in result.stderr
    assert_store_empty(open_store(store_root))


def test_option_misuse_exits_2(small_root: Path, tmp_path: Path) -> None:
    store = ["--store", str(tmp_path / "store")]
    topic = ingest("--format", "kitti", "--src", str(small_root), "--dataset", "k", "--topic", "/p", *store)
    assert topic.exit_code == 2 and "--topic applies to MCAP" in topic.stderr
    name = ingest("--format", "kitti", "--src", str(small_root), "--dataset", "bad name", *store)
    assert name.exit_code == 2 and "dataset name 'bad name'" in name.stderr
    fmt = ingest("--format", "las", "--src", str(small_root), "--dataset", "k", *store)
    assert fmt.exit_code == 2  # click's usage error


def test_av2_ingest(av2_log: Path, tmp_path: Path) -> None:
    store_root = tmp_path / "store"
    args = ["--format", "av2", "--src", str(av2_log.parent), "--dataset", "av2", "--store", str(store_root)]
    result = ingest(*args)
    assert result.exit_code == 0, result.output
    assert f"{av2_log.name}: written: 2 frames, 198695 points, 81 tracks / 162 boxes" in result.stdout
    again = ingest(*args)
    assert again.exit_code == 0 and f"{av2_log.name}: unchanged" in again.stdout
    assert connect(open_store(store_root)).execute("SELECT count(*) FROM boxes").fetchone() == (162,)


def test_bad_av2_log_exits_2_with_one_line(av2_log: Path, tmp_path: Path) -> None:
    log = copy_log(av2_log, tmp_path / av2_log.name)
    (log / "annotations.feather").unlink()
    store_root = tmp_path / "store"
    result = ingest("--format", "av2", "--src", str(log), "--dataset", "av2", "--store", str(store_root))
    assert result.exit_code == 2
    assert result.stderr == f"error: {log / 'annotations.feather'}: missing annotations file\n"
    assert_store_empty(open_store(store_root))
    topic = ingest(
        "--format", "av2", "--src", str(av2_log), "--dataset", "av2", "--topic", "/p", "--store", str(store_root)
    )
    assert topic.exit_code == 2 and "do not apply to Argoverse 2" in topic.stderr
