"""kill -9 of real writer processes at seeded random points, then: nothing partial, a re-run completes.

Used by tests/storage/test_fault_kills.py (a few kills per kind, on every test run) and by
benchmarks/bench_fault_kills.py (>= 20 per kind). A writer child prints "ready" once imported;
it is then killed after a random delay drawn from [0, window_s), window_s being about one
uninterrupted run, so kills land before, during and after its commits.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

from storage.connection import connect
from storage.ingest import ingest_sources
from storage.layout import Store, open_store
from storage.store_check import check_store
from tests.storage.samples import committed_units, random_frame, synthetic_source

REPO = Path(__file__).resolve().parents[2]
SEQUENCES, FRAMES, POINTS = ("s0", "s1", "s2"), 12, 4000

INGEST_CHILD = textwrap.dedent(
    """
    import sys
    from tests.storage.fault_kills import ingest_all
    from storage.layout import open_store

    store = open_store(sys.argv[1])
    print("ready", flush=True)
    ingest_all(store)
    print("done", flush=True)
    """
)


def sources() -> list:
    """The multi-sequence ingest every kill interrupts (the same content each time)."""
    return [
        synthetic_source(name, [random_frame(i, POINTS, seed=k) for i in range(FRAMES)], tag="fault")
        for k, name in enumerate(SEQUENCES)
    ]


def ingest_all(store: Store) -> None:
    ingest_sources(store, "d", "synthetic", Path("/fault"), sources(), progress=False)


@dataclass
class KillCounts:
    kills: int = 0
    killed_before_any_commit: int = 0
    killed_with_some_committed: int = 0
    finished_before_kill: int = 0


def assert_nothing_partial(store: Store) -> list[str]:
    """Every committed unit whole (deep check) and every visible sequence complete; the units."""
    assert check_store(store, deep=True).problems == ()
    rows = connect(store).execute("SELECT sequence, num_frames, num_points FROM sequences").fetchall()
    assert all(frames == FRAMES and points == FRAMES * POINTS for _, frames, points in rows), rows
    per_sequence = connect(store).execute("SELECT sequence, count(*) FROM frames GROUP BY ALL").fetchall()
    assert all(count == FRAMES for _, count in per_sequence), per_sequence
    return committed_units(store)


def kill_ingests(root: Path, kills: int, seed: int, window_s: float) -> KillCounts:
    """``kills`` times: start the ingest child, kill -9 it at a random point, check, re-run, check."""
    rng = random.Random(seed)
    counts = KillCounts()
    for k in range(kills):
        store = open_store(root / f"store-{k}")
        child = subprocess.Popen(
            [sys.executable, "-c", INGEST_CHILD, str(store.root)], cwd=REPO, stdout=subprocess.PIPE, text=True
        )
        try:
            assert child.stdout is not None and child.stdout.readline().strip() == "ready"
            time.sleep(rng.uniform(0, window_s))
        finally:
            child.send_signal(signal.SIGKILL)
            returncode = child.wait(timeout=30)
        counts.kills += 1
        units = assert_nothing_partial(store)
        if returncode == 0:
            counts.finished_before_kill += 1
        elif units:
            counts.killed_with_some_committed += 1
        else:
            counts.killed_before_any_commit += 1
        ingest_all(store)  # the re-run completes what the killed one did not, idempotently
        assert assert_nothing_partial(store) == [f"d/{name}/ingest" for name in SEQUENCES]
        assert [p for p in store.staging_dir.iterdir()] == []  # the dead writer's leftovers went
    return counts


APP_FACTORY = "api.main:create_app"  # what `autolabel serve` runs (cli.serve_command)
CORRECTION = {
    "boxes": [
        {"frame": f, "x": 1.0, "y": 2.0, "z": 0.5, "w": 1.8, "l": 4.2, "h": 1.5, "yaw": 0.1} for f in (1, 2, 3, 4)
    ]
}
CORRECTED_TRACK = "/tracks/synth:s1:run-r1:1/corrections"


def _free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _serve(store: Store) -> tuple[subprocess.Popen, str]:
    """A real ``autolabel serve`` over ``store``, answering /health; (process, base url)."""
    import httpx

    port = _free_port()
    # What ``autolabel serve`` runs (uvicorn, factory mode, one worker), without the CLI's imports.
    server = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", APP_FACTORY, "--factory", "--port", str(port), "--log-level", "warning"],
        cwd=REPO,
        env={**os.environ, "AUTOLABEL_STORE_ROOT": str(store.root)},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(url + "/health", timeout=1).status_code == 200:
                return server, url
        except httpx.TransportError:
            time.sleep(0.1)
    server.kill()
    raise RuntimeError("autolabel serve did not answer /health within 60 s")


def _post_until_gone(url: str, key: str, posted: list[int]) -> None:
    import httpx

    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {key}"}, timeout=10) as client:
        while True:
            try:
                answer = client.post(CORRECTED_TRACK, json=CORRECTION)
            except httpx.TransportError:
                return
            assert answer.status_code == 201, answer.text
            posted.append(1)


def reviews_whole(store: Store) -> int:
    """The committed corrections, each checked whole (4 boxes, 1 track); their count."""
    assert check_store(store, deep=True).problems == ()
    rows = (
        connect(store).execute("SELECT unit, count(*) FROM boxes WHERE unit LIKE 'review-%' GROUP BY unit").fetchall()
    )
    assert all(count == len(CORRECTION["boxes"]) for _, count in rows), rows
    return len(rows)


def kill_api_corrections(root: Path, kills: int, seed: int, window_s: float) -> KillCounts:
    """``kills`` times: serve, POST corrections from a client, kill -9 the server at a random point."""
    import threading

    from storage.api_keys import create_key
    from tests.api.conftest import build_store

    rng = random.Random(seed)
    store = build_store(root / "store")
    _, key = create_key(store, "write", "fault-test")
    counts = KillCounts()
    for _ in range(kills):
        server, url = _serve(store)
        posted: list[int] = []
        client = threading.Thread(target=_post_until_gone, args=(url, key, posted))
        before = reviews_whole(store)
        client.start()
        time.sleep(rng.uniform(0, window_s))
        server.send_signal(signal.SIGKILL)
        server.wait(timeout=30)
        client.join(timeout=30)
        counts.kills += 1
        after = reviews_whole(store)
        # Every answered POST is committed; the one cut off may or may not be (never half).
        assert len(posted) <= after - before <= len(posted) + 1, (before, after, len(posted))
        if after == before:
            counts.killed_before_any_commit += 1
        else:
            counts.killed_with_some_committed += 1
    server, url = _serve(store)  # the re-run: a server on the same store takes corrections again
    try:
        posted = []
        import httpx

        answer = httpx.post(url + CORRECTED_TRACK, json=CORRECTION, headers={"Authorization": f"Bearer {key}"})
        assert answer.status_code == 201, answer.text
        left = sorted(p.name for p in store.staging_dir.iterdir())
        assert left == [], left  # the killed servers' leftovers went
    finally:
        server.send_signal(signal.SIGKILL)
        server.wait(timeout=30)
    reviews_whole(store)
    return counts
