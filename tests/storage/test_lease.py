"""Writer leases: any container judges a staging folder by its lease, not by PID visibility."""

from __future__ import annotations

import os
import time
from pathlib import Path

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
