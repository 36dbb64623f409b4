"""Writer leases: who owns a staging folder, judged the same way by every process and container.

A writer that stages ``_staging/<name>/`` first writes ``_staging/<name>.lease``, a small JSON
file with its host id, PID, a heartbeat time (Unix seconds, wall clock) and the timeout it
promises to refresh within, and rewrites it every ``heartbeat_s`` while it writes. Any process
sharing the store (the API and a worker in separate containers, over one volume) judges a lease:

* expired when its heartbeat is older than its stated timeout (the writer is dead or hung,
  whatever its PID now is on any host: this also clears folders whose PID was reused);
* dead at once when it was written on this host id (same hostname, boot and PID namespace, so
  the PID means the same process) and that PID no longer runs;
* live otherwise, in particular a fresh lease from another host: its folder is kept.

A staging folder without a lease (written by an older version, or a writer killed between its
lease and its folder) is judged by the folder's mtime against the default timeout.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

LEASE_SUFFIX = ".lease"
TEMPORARY_MARK = ".tmp-"
"""In ``.<name>.lease.tmp-<host key>-<pid>-<thread>``: a lease being written (write_lease)."""


@dataclass(frozen=True)
class LeasePolicy:
    """How often a writer refreshes its lease and after how long a silent lease expires (seconds)."""

    heartbeat_s: float = 10.0
    timeout_s: float = 120.0  # 12 missed heartbeats: a loaded machine is slow, not dead


DEFAULT_LEASE_POLICY = LeasePolicy()


def host_id() -> str:
    """hostname/boot id/PID namespace: equal exactly when a PID names the same process table."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        boot = "unknown-boot"
    try:
        namespace = os.readlink("/proc/self/ns/pid")
    except OSError:
        namespace = "unknown-pidns"
    return f"{socket.gethostname()}/{boot}/{namespace}"


def host_key() -> str:
    """A short file-name-safe stand-in for host_id() (its SHA-256, 12 hex digits)."""
    return hashlib.sha256(host_id().encode()).hexdigest()[:12]


def is_stale_temporary(path: Path, now: float | None = None, policy: LeasePolicy = DEFAULT_LEASE_POLICY) -> bool:
    """Whether ``path`` is the temporary file of a lease write whose writer is gone.

    A writer killed between writing it and os.replace leaves it behind. Its name carries the
    writer's host key and PID: a dead PID of this host is stale at once; a file of another host,
    or one named otherwise, is stale once older than the lease timeout (a write takes milliseconds).
    """
    name = path.name
    if not name.startswith(".") or TEMPORARY_MARK not in name:
        return False
    now = time.time() if now is None else now
    host, _, rest = name.rpartition(TEMPORARY_MARK)[2].partition("-")
    pid = rest.partition("-")[0]
    if host == host_key() and pid.isdigit() and not pid_alive(int(pid)):
        return True
    try:
        return now - path.stat().st_mtime > policy.timeout_s
    except FileNotFoundError:
        return False


def lease_path(folder: Path) -> Path:
    """The lease of staging folder ``folder`` (a sibling file)."""
    return folder.with_name(folder.name + LEASE_SUFFIX)


def write_lease(
    folder: Path,
    policy: LeasePolicy,
    *,
    host: str | None = None,
    pid: int | None = None,
    heartbeat: float | None = None,
) -> None:
    """Write (or refresh) ``folder``'s lease atomically: a temporary file, then os.replace."""
    body = {
        "host": host if host is not None else host_id(),
        "pid": pid if pid is not None else os.getpid(),
        "heartbeat": heartbeat if heartbeat is not None else time.time(),
        "timeout_s": policy.timeout_s,
    }
    path = lease_path(folder)
    temporary = path.with_name(f".{path.name}{TEMPORARY_MARK}{host_key()}-{os.getpid()}-{threading.get_ident()}")
    temporary.write_text(json.dumps(body))
    os.replace(temporary, path)


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def is_expired(folder: Path, now: float | None = None, policy: LeasePolicy = DEFAULT_LEASE_POLICY) -> bool:
    """Whether ``folder`` (a staging folder, present or not) has no live writer (see module doc)."""
    now = time.time() if now is None else now
    try:
        lease = json.loads(lease_path(folder).read_text())
        host, pid = str(lease["host"]), int(lease["pid"])
        heartbeat, timeout = float(lease["heartbeat"]), float(lease["timeout_s"])
    except FileNotFoundError:
        try:
            return now - folder.stat().st_mtime > policy.timeout_s
        except FileNotFoundError:
            return True
    except (OSError, ValueError, KeyError, TypeError):
        # Unreadable: a writer killed mid-write never leaves one (os.replace), so it is foreign junk.
        try:
            return now - lease_path(folder).stat().st_mtime > policy.timeout_s
        except FileNotFoundError:
            return True
    if now - heartbeat > timeout:
        return True
    return host == host_id() and not pid_alive(pid)


class Lease:
    """Holds ``folder``'s lease while the ``with`` block runs: written on enter, refreshed by a
    daemon thread every ``policy.heartbeat_s``, deleted on exit (after the folder is gone)."""

    def __init__(self, folder: Path, policy: LeasePolicy = DEFAULT_LEASE_POLICY) -> None:
        self.folder = folder
        self.policy = policy
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name=f"lease-{folder.name}", daemon=True)

    def _beat(self) -> None:
        while not self._stop.wait(self.policy.heartbeat_s):
            try:
                write_lease(self.folder, self.policy)
            except OSError:
                continue  # a full or flaky disk: try again at the next beat, the timeout is long

    def __enter__(self) -> Lease:
        write_lease(self.folder, self.policy)
        self._thread.start()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        self._stop.set()
        self._thread.join()
        lease_path(self.folder).unlink(missing_ok=True)
