"""Atomic files and write units; store layout and names."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from storage.atomic import (
    UnitExists,
    commit_unit,
    exchange_units,
    remove_stale_staging,
    staged_folder,
    write_bytes_atomic,
    write_parquet_atomic,
)
from storage.connection import connect
from storage.layout import FRAME_SCHEMA, TABLES, check_name, open_store, run_unit
from storage.lease import DEFAULT_LEASE_POLICY, write_lease


def test_write_bytes_atomic_replaces_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "blob.bin"
    write_bytes_atomic(target, b"first")
    write_bytes_atomic(target, b"second")
    assert target.read_bytes() == b"second"
    assert [p.name for p in tmp_path.iterdir()] == ["blob.bin"]


def test_write_parquet_atomic_keeps_old_file_when_writing_fails(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = tmp_path / "t.parquet"
    write_parquet_atomic(target, pa.table({"a": [1, 2]}))

    def half_write(table: pa.Table, where: Path, **options: object) -> None:
        Path(where).write_bytes(b"PAR1 half a file")
        raise OSError("killed")

    monkeypatch.setattr(pq, "write_table", half_write)
    with pytest.raises(OSError, match="killed"):
        write_parquet_atomic(target, pa.table({"a": [3]}))
    monkeypatch.undo()
    assert pq.read_table(target).column("a").to_pylist() == [1, 2]
    assert [p.name for p in tmp_path.iterdir()] == ["t.parquet"]


def test_staged_folder_is_removed_when_the_writer_raises(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), staged_folder(tmp_path / "_staging") as folder:
        (folder / "part.bin").write_bytes(b"x" * 100)
        raise RuntimeError("killed midway")
    assert list((tmp_path / "_staging").iterdir()) == []


def test_commit_unit_makes_the_folder_visible_once(tmp_path: Path) -> None:
    final = tmp_path / "sequences" / "unit=a"
    with staged_folder(tmp_path / "_staging") as folder:
        (folder / "x.bin").write_bytes(b"1")
        commit_unit(folder, final)
    assert (final / "x.bin").read_bytes() == b"1"
    with staged_folder(tmp_path / "_staging") as folder:
        (folder / "x.bin").write_bytes(b"2")
        with pytest.raises(UnitExists):
            commit_unit(folder, final)
    assert (final / "x.bin").read_bytes() == b"1"
    assert list((tmp_path / "_staging").iterdir()) == []


def test_exchange_units_swaps_content(tmp_path: Path) -> None:
    final = tmp_path / "unit=a"
    final.mkdir()
    (final / "x.bin").write_bytes(b"old")
    with staged_folder(tmp_path / "_staging") as folder:
        (folder / "x.bin").write_bytes(b"new")
        exchange_units(folder, final)
    assert (final / "x.bin").read_bytes() == b"new"
    assert list((tmp_path / "_staging").iterdir()) == []


def test_remove_stale_staging_removes_only_dead_writers(tmp_path: Path) -> None:
    staging = tmp_path / "_staging"
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    )
    (staging / f"{dead.stdout.strip()}-abc").mkdir(parents=True)
    # The dead writer's lease, written on this host: its PID is gone, so it is dead at once.
    write_lease(staging / f"{dead.stdout.strip()}-abc", DEFAULT_LEASE_POLICY, pid=int(dead.stdout))
    with staged_folder(staging) as live:
        removed = remove_stale_staging(staging)
        assert [p.name for p in removed] == [f"{dead.stdout.strip()}-abc"]
        assert live.is_dir()
        assert sorted(p.name for p in staging.iterdir()) == [live.name, live.name + ".lease"]


def test_open_store_creates_seeds_and_views_of_an_empty_store(tmp_path: Path) -> None:
    store = open_store(tmp_path / "store")
    assert store.root.is_absolute()
    conn = connect(store)
    for table, schema in TABLES.items():
        assert conn.execute(f"SELECT count(*) FROM {table}").fetchone() == (0,)
        columns = [row[0] for row in conn.execute(f"DESCRIBE {table}").fetchall()]
        assert set(schema.names) | {"dataset", "sequence", "unit"} == set(columns)
    assert open_store(tmp_path / "store") == store  # idempotent
    assert "points_offset" in FRAME_SCHEMA.names


@pytest.mark.parametrize("name", ["0000", "kitti", "run_1.a-b", "A" * 128])
def test_check_name_accepts(name: str) -> None:
    assert check_name("dataset", name) == name


@pytest.mark.parametrize("name", ["", "_schema", ".hidden", "a/b", "a=b", "a b", "x" * 129, "é"])
def test_check_name_rejects(name: str) -> None:
    with pytest.raises(ValueError, match="not allowed"):
        check_name("dataset", name)


def test_run_unit_names_the_run() -> None:
    assert run_unit("2024-05-01.r3") == "run-2024-05-01.r3"
    with pytest.raises(ValueError):
        run_unit("../escape")
