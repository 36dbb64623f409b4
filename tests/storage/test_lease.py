"""Writer leases: any container judges a staging folder by its lease, not by PID visibility."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from storage.atomic import remove_stale_staging, staged_folder
from storage.lease import DEFAULT_LEASE_POLICY, Lease, LeasePolicy, host_id, lease_path, write_lease

TIMEOUT = DEFAULT_LEASE_POLICY.timeout_s
UNUSED_PID = 2**22 + 17  # above the default pid_max: no process has it here


def leased_folder(staging: Path, name: str, **lease: object) -> Path:
    folder = staging / name
    folder.mkdir(parents=True)
    (folder / "points.bin").write_bytes(b"x" * 10)
    write_lease(folder, DEFAULT_LEASE_POLICY, **lease)
    return folder


def test_a_live_lease_of_another_host_is_kept_even_if_its_pid_is_not_running_here(tmp_path: Path) -> None:
    folder = leased_folder(tmp_path, "other", host="worker-container/boot/pid:[1]", pid=UNUSED_PID)
    assert remove_stale_staging(tmp_path) == []
    assert folder.is_dir() and lease_path(folder).is_file()


def test_an_expired_lease_is_removed_whoever_wrote_it(tmp_path: Path) -> None:
    old = time.time() - TIMEOUT - 5
    folder = leased_folder(tmp_path, "expired", host="worker-container/boot/pid:[1]", pid=1, heartbeat=old)
    fresh = leased_folder(tmp_path, "fresh", host="worker-container/boot/pid:[1]", pid=1)
    assert remove_stale_staging(tmp_path) == [folder]
    assert not folder.exists() and not lease_path(folder).exists()
    assert fresh.is_dir()


def test_a_reused_pid_does_not_keep_an_expired_lease(tmp_path: Path) -> None:
    # Our own PID on our own host: alive, but the heartbeat stopped long ago (a reused PID).
    folder = leased_folder(tmp_path, "reused", pid=os.getpid(), heartbeat=time.time() - TIMEOUT - 1)
    assert remove_stale_staging(tmp_path) == [folder]


def test_a_dead_writer_on_this_host_is_removed_at_once(tmp_path: Path) -> None:
    folder = leased_folder(tmp_path, "dead", host=host_id(), pid=UNUSED_PID)
    assert remove_stale_staging(tmp_path) == [folder]


def test_an_unleased_folder_waits_for_the_timeout(tmp_path: Path) -> None:
    folder = tmp_path / "unleased"
    folder.mkdir()
    assert remove_stale_staging(tmp_path) == []
    assert remove_stale_staging(tmp_path, now=time.time() + TIMEOUT + 1) == [folder]


def test_a_writer_keeps_its_lease_fresh_and_removes_it_when_done(tmp_path: Path) -> None:
    policy = LeasePolicy(heartbeat_s=0.05, timeout_s=0.5)
    folder = tmp_path / "writing"
    with Lease(folder, policy):
        folder.mkdir()
        first = lease_path(folder).stat().st_mtime_ns
        time.sleep(0.7)  # past the timeout: only the heartbeat keeps the folder
        assert lease_path(folder).stat().st_mtime_ns > first
        assert remove_stale_staging(tmp_path) == []
        folder.rmdir()
    assert list(tmp_path.iterdir()) == []


def test_staged_folders_are_leased_and_leave_nothing(tmp_path: Path) -> None:
    with staged_folder(tmp_path) as folder:
        assert lease_path(folder).is_file()
        assert remove_stale_staging(tmp_path) == []
    assert list(tmp_path.iterdir()) == []


def test_a_lease_write_killed_before_its_rename_leaves_nothing_once_judged(tmp_path: Path) -> None:
    from storage.lease import TEMPORARY_MARK, host_key

    folder = tmp_path / "killed"
    name = f".{lease_path(folder).name}{TEMPORARY_MARK}"
    dead_here = tmp_path / f"{name}{host_key()}-{UNUSED_PID}-1"  # a kill -9 between write and os.replace
    alive_here = tmp_path / f"{name}{host_key()}-{os.getpid()}-1"  # a write in progress
    other_host = tmp_path / f"{name}0123456789ab-{UNUSED_PID}-1"  # its PID means nothing here
    for path in (dead_here, alive_here, other_host):
        path.write_text('{"host": "h", "pid": 1')
    remove_stale_staging(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([alive_here.name, other_host.name])
    # After the lease timeout nothing written by a lease write is left, whoever wrote it.
    remove_stale_staging(tmp_path, now=time.time() + TIMEOUT + 1)
    assert list(tmp_path.iterdir()) == []


def test_lease_writes_name_their_temp_file_by_host_and_pid(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import storage.lease as lease

    seen: list[str] = []
    real_replace = os.replace

    def replace(source: str | Path, target: str | Path) -> None:
        seen.append(Path(source).name)
        real_replace(source, target)

    monkeypatch.setattr(lease.os, "replace", replace)
    write_lease(tmp_path / "unit", DEFAULT_LEASE_POLICY)
    assert seen == [f".unit.lease{lease.TEMPORARY_MARK}{lease.host_key()}-{os.getpid()}-{lease.threading.get_ident()}"]
    assert [p.name for p in tmp_path.iterdir()] == ["unit.lease"]
