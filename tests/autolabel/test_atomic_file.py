"""autolabel.atomic_file: the target holds the old content or the new, never part; no temporary is left."""

from __future__ import annotations

import os
import stat
import threading
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autolabel.atomic_file import atomic_path, atomic_writer, create_once, write_atomic


class WriterFailed(Exception):
    pass


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    old=st.one_of(st.none(), st.binary(max_size=2000)),
    new=st.binary(max_size=2000),
    fail_after=st.one_of(st.none(), st.integers(min_value=0, max_value=2000)),
)
def test_target_is_old_or_new_and_no_temporary_is_left(
    tmp_path_factory: pytest.TempPathFactory, old: bytes | None, new: bytes, fail_after: int | None
) -> None:
    folder = tmp_path_factory.mktemp("atomic")
    target = folder / "labels.bin"
    if old is not None:
        target.write_bytes(old)
    fails = fail_after is not None and fail_after <= len(new)
    try:
        with atomic_writer(target, "wb") as stream:
            if fails:
                stream.write(new[:fail_after])
                stream.flush()  # the partial bytes really are in the temporary file
                raise WriterFailed
            stream.write(new)
    except WriterFailed:
        pass
    expected = old if fails else new  # None: there was no file and the writer failed
    if expected is None:
        assert not target.exists()
    else:
        assert target.read_bytes() == expected
    assert sorted(p.name for p in folder.iterdir()) == ([] if expected is None else ["labels.bin"])


def test_a_concurrent_reader_sees_only_whole_files(tmp_path: Path) -> None:
    target = tmp_path / "big.bin"
    versions = [bytes([i]) * 400_000 for i in range(2)]
    write_atomic(target, versions[0])
    seen: set[bytes] = set()
    stop = threading.Event()

    def read() -> None:
        while not stop.is_set():
            data = target.read_bytes()
            seen.add(data[:1] + bytes([len(set(data))]) + len(data).to_bytes(4, "little"))

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for i in range(40):
            write_atomic(target, versions[i % 2])
    finally:
        stop.set()
        reader.join()
    whole = {v[:1] + b"\x01" + len(v).to_bytes(4, "little") for v in versions}
    assert seen and seen <= whole


def test_policy_fsyncs_the_file_before_the_rename_and_the_folder_after(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append("fsync-folder" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync-file")
        real_fsync(fd)

    def replace(source: str | Path, target: str | Path) -> None:
        events.append("replace")
        real_replace(source, target)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    write_atomic(tmp_path / "sub" / "a.txt", "text")  # the folder is created
    assert events[-3:] == ["fsync-file", "replace", "fsync-folder"] and "replace" not in events[:-2]
    assert (tmp_path / "sub" / "a.txt").read_text() == "text"
    events.clear()
    with atomic_path(tmp_path / "figure.png") as temporary:
        temporary.write_bytes(b"png")  # a writer that does not fsync (savefig, open3d)
    assert events == ["fsync-file", "replace", "fsync-folder"]
    events.clear()
    assert create_once(tmp_path / "once.parquet", lambda temporary: temporary.write_bytes(b"p"))
    assert events == ["fsync-file", "fsync-folder"]


def test_new_files_get_the_umask_permissions_like_open(tmp_path: Path) -> None:
    previous = os.umask(0o022)
    try:
        write_atomic(tmp_path / "shared.mcap", b"x")
    finally:
        os.umask(previous)
    assert stat.S_IMODE((tmp_path / "shared.mcap").stat().st_mode) == 0o644


def test_atomic_path_for_writers_that_want_a_name(tmp_path: Path) -> None:
    target = tmp_path / "cloud.pcd"
    with atomic_path(target, keep_suffix=True) as temporary:
        assert temporary.parent == tmp_path and temporary.suffix == ".pcd" and temporary.name.startswith(".")
        temporary.write_text("new")
    assert target.read_text() == "new"
    with pytest.raises(OSError, match="created no file"), atomic_path(target):
        pass
    with pytest.raises(WriterFailed), atomic_path(target) as temporary:
        temporary.write_text("half")
        raise WriterFailed
    assert target.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["cloud.pcd"]


def test_text_mode_keeps_the_newlines_it_is_given(tmp_path: Path) -> None:
    with atomic_writer(tmp_path / "log.csv", "w", newline="") as stream:
        stream.write("a,b\r\n1,2\r\n")
    assert (tmp_path / "log.csv").read_bytes() == b"a,b\r\n1,2\r\n"
    with pytest.raises(ValueError, match="mode"), atomic_writer(tmp_path / "x", "ab"):
        pass


def test_create_once_never_replaces(tmp_path: Path) -> None:
    target = tmp_path / "run.parquet"
    assert create_once(target, lambda temporary: temporary.write_bytes(b"first"))
    assert not create_once(target, lambda temporary: temporary.write_bytes(b"second"))
    assert target.read_bytes() == b"first"

    def fails(temporary: Path) -> None:
        temporary.write_bytes(b"half")
        raise WriterFailed

    with pytest.raises(WriterFailed):
        create_once(tmp_path / "other.parquet", fails)
    assert [p.name for p in tmp_path.iterdir()] == ["run.parquet"]
