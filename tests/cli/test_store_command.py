"""`autolabel store check` on a real KITTI ingest: exit 1 and a list when damaged, quarantine, repair."""

from __future__ import annotations

import os
import time
from pathlib import Path

from click.testing import Result
from typer.testing import CliRunner

from cli import build_app
from storage.layout import open_store
from storage.store_check import check_store
from tests.storage.samples import small_kitti_root

app = build_app()

runner = CliRunner()


def run(*args: str) -> Result:
    return runner.invoke(app, list(args))


def ingested(kitti_layout_root: Path, tmp_path: Path) -> tuple[Path, Path]:
    src, store = small_kitti_root(kitti_layout_root, tmp_path / "kitti"), tmp_path / "store"
    result = run(
        "ingest", "--no-progress", "--format", "kitti", "--src", str(src), "--dataset", "k", "--store", str(store)
    )
    assert result.exit_code == 0, result.output
    return src, store


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:100])


def test_store_check_lists_damage_and_quarantine_then_reingest_repairs(kitti_layout_root: Path, tmp_path: Path) -> None:
    src, store = ingested(kitti_layout_root, tmp_path)
    clean = run("store", "check", "--store", str(store))
    assert (clean.exit_code, clean.stdout) == (0, "store ok: 1 units, none damaged\n")
    truncate(store / "sequences/dataset=k/sequence=0000/unit=ingest/frames.parquet")
    damaged = run("store", "check", "--store", str(store))
    assert damaged.exit_code == 1
    lines = damaged.stdout.splitlines()
    assert lines[0].startswith("k:0000:ingest: frames.parquet: not a readable Parquet file") and len(lines) == 2
    moved = run("store", "check", "--quarantine", "--store", str(store))
    assert moved.exit_code == 0 and "moved 1 damaged units" in moved.stdout
    assert run("store", "check", "--store", str(store)).exit_code == 0
    again = run(
        "ingest", "--no-progress", "--format", "kitti", "--src", str(src), "--dataset", "k", "--store", str(store)
    )
    assert again.exit_code == 0 and "1 written" in again.stdout
    assert check_store(open_store(store), deep=True).problems == ()


def test_ingest_replace_repairs_a_damaged_unit_and_plain_ingest_says_how(
    kitti_layout_root: Path, tmp_path: Path
) -> None:
    src, store = ingested(kitti_layout_root, tmp_path)
    truncate(store / "sequences/dataset=k/sequence=0000/unit=ingest/sequence.parquet")
    args = ["ingest", "--no-progress", "--format", "kitti", "--src", str(src), "--dataset", "k", "--store", str(store)]
    plain = run(*args)
    assert plain.exit_code == 2 and "Traceback" not in plain.output
    assert "sequence k/0000 is damaged in the store (sequence.parquet: " in plain.stderr
    replaced = run(*args, "--replace")
    assert replaced.exit_code == 0, replaced.output
    assert "0000: replaced" in replaced.stdout
    assert run("store", "check", "--store", str(store)).exit_code == 0


def test_store_check_of_a_missing_store_is_one_line_and_exit_2(tmp_path: Path) -> None:
    result = run("store", "check", "--store", str(tmp_path / "nothing"))
    assert result.exit_code == 2 and result.stderr.strip().endswith("no store here (not a folder)")


def test_store_compact_writes_once_and_replaces_a_damaged_index(kitti_layout_root: Path, tmp_path: Path) -> None:
    _, store = ingested(kitti_layout_root, tmp_path)
    past = time.time_ns() - 60 * 10**9  # a store quiet for a minute: its sequence is indexed
    os.utime(store / "sequences/dataset=k/sequence=0000", ns=(past, past))
    first = run("store", "compact", "--store", str(store))
    assert first.exit_code == 0, first.output
    assert first.stdout.endswith("written: 1 sequences indexed, 0 with damaged units left out\n")
    again = run("store", "compact", "--store", str(store))
    assert again.exit_code == 0 and "already current: 1 sequences indexed" in again.stdout
    (covered,) = (store / "_index").glob("*.covered.parquet")
    covered.write_bytes(b"not parquet")
    replaced = run("store", "compact", "--store", str(store))
    assert replaced.exit_code == 0 and "written: 1 sequences indexed" in replaced.stdout
    assert "the newest index could not be read and was replaced" in replaced.stderr
    rebuilt = run("store", "compact", "--full", "--store", str(store))
    assert rebuilt.exit_code == 0 and "written: 1 sequences indexed" in rebuilt.stdout
    assert run("store", "compact", "--store", str(tmp_path / "nothing")).exit_code == 2
    for path in (store / "_index").iterdir():
        path.unlink()
    (store / "_index").rmdir()
    (store / "_index").write_text("not a folder")  # nowhere to write: one line, exit 2, no traceback
    blocked = run("store", "compact", "--store", str(store))
    assert blocked.exit_code == 2 and "the index could not be written" in blocked.stderr
    assert "Traceback" not in blocked.output


def test_store_check_and_quarantine_on_object_storage(kitti_layout_root: Path, tmp_path: Path, s3_url: str) -> None:
    src = small_kitti_root(kitti_layout_root, tmp_path / "kitti")
    ingest = ("ingest", "--no-progress", "--format", "kitti", "--src", str(src), "--dataset", "k", "--store", s3_url)
    first = run(*ingest)
    assert first.exit_code == 0 and "1 written" in first.stdout and s3_url in first.stdout
    clean = run("store", "check", "--store", s3_url)
    assert (clean.exit_code, clean.stdout) == (0, "store ok: 1 units, none damaged\n")
    store = open_store(s3_url)
    manifest = store.manifest("k", "0000", "ingest")  # type: ignore[attr-defined]
    points = manifest.file("points.bin")
    data = bytearray(store.objects.get(points.key))  # type: ignore[attr-defined]
    data[10] ^= 0xFF  # same size, other bytes: only the checksum tells
    store.objects.put(points.key, bytes(data))  # type: ignore[attr-defined]
    damaged = run("store", "check", "--store", s3_url)
    assert damaged.exit_code == 1
    assert damaged.stdout.splitlines()[0] == "k:0000:ingest: points.bin: its bytes are not the ones committed (SHA-256)"
    moved = run("store", "check", "--quarantine", "--store", s3_url)
    assert moved.exit_code == 0 and "moved 1 damaged units" in moved.stdout
    assert run("store", "check", "--store", s3_url).stdout == "store ok: 0 units, none damaged\n"
    again = run(*ingest)
    assert again.exit_code == 0 and "1 written" in again.stdout
    compact = run("store", "compact", "--store", s3_url)
    assert compact.exit_code == 2 and "has no compacted index" in compact.stderr
