"""Load on loopback: clients paging through one sequence's tracks, alone and while a flow writes.

The API runs under uvicorn in its own process (as ``autolabel serve`` runs it) over a store made
by the project's writers: one sequence of --frames frames with a run of --tracks tracks, one box
per track per frame. Each of --clients clients pages through that run's tracks (pages of
--page tracks, following next_cursor) for --duration seconds or --max-requests requests in all,
whichever comes first. Then one request for the whole run (every box) is timed, --repeats
times. Phase 2 repeats both while another process commits a new run of the same size into the
sequence every --write-every seconds, as a flow would.

    .venv/bin/python benchmarks/bench_api_load.py [--duration 30] [--clients 16]

Targets (the issue's, on a 2-core machine): >= 300 requests/s, p99 < 100 ms, no errors; the
whole-sequence request (15,000 boxes) < 300 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import numpy as np

from autolabel.data.types import Frame, Track
from storage.api_keys import create_key
from storage.ingest import SourceSequence, ingest_sources
from storage.layout import Store, open_store
from storage.tracks import write_tracks

REPO = Path(__file__).resolve().parents[1]

DATASET, SEQUENCE = "bench", "seq"
CHECK_EVERY = 20
"""Every CHECK_EVERY-th page of each client is parsed whole and checked."""


def run_tracks(n_tracks: int, n_frames: int, seed: int) -> list[Track]:
    """``n_tracks`` scored Car tracks, each with a box in every frame."""
    rng = np.random.default_rng(seed)
    tracks = []
    for i in range(n_tracks):
        boxes = np.column_stack(
            [
                rng.uniform(-40, 40, (n_frames, 3)),
                rng.uniform(1, 5, (n_frames, 3)),
                rng.uniform(-3, 3, n_frames),
            ]
        )
        frames = np.arange(n_frames, dtype=np.int64)
        tracks.append(Track(i, "Car", frames, boxes, scores=rng.uniform(0, 1, n_frames)))
    return tracks


def build_store(root: Path, n_tracks: int, n_frames: int) -> tuple[Store, str]:
    """The store (one sequence, run r0) and a read key for it."""
    store = open_store(root)
    rng = np.random.default_rng(0)
    frames = [Frame(i, rng.uniform(-50, 50, (100, 4)).astype(np.float32), 0.1 * i) for i in range(n_frames)]
    source = SourceSequence(
        name=SEQUENCE,
        frames=frames,
        tracks=(),
        channels=("x", "y", "z", "intensity"),
        source_format="synthetic",
        source_path=root,
        fingerprint="bench",
        reader_dropped=lambda i: 0,
    )
    ingest_sources(store, DATASET, "synthetic", root, [source], progress=False)
    write_tracks(store, DATASET, SEQUENCE, run_tracks(n_tracks, n_frames, 1), "r0", source="auto", model_id="m")
    return store, create_key(store, "read", "bench")[1]


def write_runs(
    root: str, prefix: str, n_tracks: int, n_frames: int, every_s: float, stop: multiprocessing.Event
) -> None:
    """A flow's stand-in: commit runs <prefix>1, <prefix>2, ... into the sequence every ``every_s`` s."""
    store = open_store(root)
    i = 0
    while not stop.is_set():
        i += 1
        tracks = run_tracks(n_tracks, n_frames, 100 + i)
        write_tracks(store, DATASET, SEQUENCE, tracks, f"{prefix}{i}", source="auto", model_id="m", round=i)
        stop.wait(every_s)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(store_root: Path, port: int) -> subprocess.Popen:
    env = {
        **os.environ,
        "AUTOLABEL_STORE_ROOT": str(store_root),
        "AUTOLABEL_DATA_ROOTS": str(store_root.parent),
    }
    command = [sys.executable, "-m", "uvicorn", "--factory", "api.main:create_app", "--host", "127.0.0.1"]
    server = subprocess.Popen([*command, "--port", str(port), "--log-level", "warning"], cwd=REPO, env=env)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/health", timeout=1).status_code == 200:
                return server
        except httpx.HTTPError:
            time.sleep(0.1)
    server.kill()
    raise RuntimeError("the API did not start within 30 s")


@dataclass
class LoadResult:
    latencies_s: list[float] = field(default_factory=list)
    errors: int = 0
    elapsed_s: float = 0.0
    statuses: Counter = field(default_factory=Counter)  # every answer's status (errors: the non-200 ones)

    @property
    def rate(self) -> float:
        return len(self.latencies_s) / self.elapsed_s

    @property
    def p99_ms(self) -> float:
        return float(np.percentile(np.array(self.latencies_s) * 1000, 99))

    def describe(self) -> str:
        n = len(self.latencies_s)
        ms = np.array(self.latencies_s) * 1000
        return (
            f"{n} requests in {self.elapsed_s:.1f} s: {n / self.elapsed_s:.0f} req/s, "
            f"p50 {np.percentile(ms, 50):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms, "
            f"max {ms.max():.1f} ms, {self.errors} errors"
        )


def next_cursor(body: bytes, check: bool, page: int) -> str | None:
    """The page's next_cursor. The response puts it last, so it is read from the tail; with
    ``check`` the whole page is parsed and its items counted (json.loads of a 150 kB page costs
    about 5 ms here, CPU the server would otherwise lose on a 2-core machine)."""
    if check:
        parsed = json.loads(body)
        if not 0 < len(parsed["items"]) <= page:
            raise ValueError(f"a page of {len(parsed['items'])} tracks")
        return parsed["next_cursor"]
    tail = body[body.rindex(b'"next_cursor":') :]
    return json.loads(tail[len(b'"next_cursor":') : -1])


class Connection:
    """One keep-alive HTTP/1.1 connection doing GETs. A few lines of asyncio instead of httpx:
    on a 2-core machine the load generator shares the CPU with the server, and httpx's
    per-request overhead (about 2 ms here) would measure the client, not the API."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, key: str) -> None:
        self.reader, self.writer = reader, writer
        self.head = f"Host: 127.0.0.1\r\nAuthorization: Bearer {key}\r\n\r\n".encode()

    @classmethod
    async def open(cls, port: int, key: str) -> Connection:
        reader, writer = await asyncio.open_connection("127.0.0.1", port, limit=1 << 24)
        return cls(reader, writer, key)

    async def get(self, target: str) -> tuple[int, bytes]:
        """(status, body) of GET ``target``; the API always sends Content-Length here."""
        self.writer.write(f"GET {target} HTTP/1.1\r\n".encode() + self.head)
        head = (await self.reader.readuntil(b"\r\n\r\n")).decode("latin-1").split("\r\n")
        length = next(int(line[15:]) for line in head if line.lower().startswith("content-length:"))
        return int(head[0].split()[1]), await self.reader.readexactly(length)

    def close(self) -> None:
        self.writer.close()


async def page_through(port: int, key: str, page: int, deadline: float, budget: list[int], result: LoadResult) -> None:
    connection = await Connection.open(port, key)
    path = f"/sequences/{DATASET}:{SEQUENCE}/tracks?run_id=r0&limit={page}"
    cursor = None
    count = 0
    try:
        while time.monotonic() < deadline and budget[0] > 0:
            budget[0] -= 1
            count += 1
            start = time.perf_counter()
            status, body = await connection.get(path + (f"&cursor={cursor}" if cursor else ""))
            result.latencies_s.append(time.perf_counter() - start)
            result.statuses[status] += 1
            if status != 200:
                result.errors += 1
                cursor = None
                continue
            cursor = next_cursor(body, check=count % CHECK_EVERY == 1, page=page)
    finally:
        connection.close()


async def load(port: int, key: str, clients: int, page: int, duration_s: float, max_requests: int) -> LoadResult:
    result = LoadResult()
    budget = [max_requests]
    start = time.monotonic()
    deadline = start + duration_s
    await asyncio.gather(*(page_through(port, key, page, deadline, budget, result) for _ in range(clients)))
    result.elapsed_s = time.monotonic() - start
    return result


def whole_sequence_ms(base: str, key: str, n_tracks: int, repeats: int) -> tuple[float, int]:
    """Median ms of one request for all of run r0's tracks, and the boxes it returned."""
    times, boxes = [], 0
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {key}"}, timeout=30) as client:
        for _ in range(repeats):
            start = time.perf_counter()
            response = client.get(f"/sequences/{DATASET}:{SEQUENCE}/tracks", params={"run_id": "r0", "limit": n_tracks})
            times.append((time.perf_counter() - start) * 1000)
            response.raise_for_status()
            boxes = sum(len(t["boxes"]) for t in response.json()["items"])
    return statistics.median(times), boxes


def run_phase(
    args: argparse.Namespace, store: Store, key: str, port: int, writing: bool, round_: int
) -> tuple[LoadResult, float]:
    """One round of load (and the whole-sequence timing), with the writer running if ``writing``."""
    base = f"http://127.0.0.1:{port}"
    stop = multiprocessing.Event()
    writer = None
    if writing:
        writer = multiprocessing.Process(
            target=write_runs,
            args=(str(store.root), f"w{round_}-", args.tracks, args.frames, args.write_every, stop),
        )
        writer.start()
    try:
        whole_sequence_ms(base, key, args.tracks, 1)  # warm the caches
        result = asyncio.run(load(port, key, args.clients, args.page, args.duration, args.max_requests))
        median_ms, boxes = whole_sequence_ms(base, key, args.tracks, args.repeats)
    finally:
        stop.set()
        if writer is not None:
            writer.join()
    if boxes != args.tracks * args.frames:
        raise RuntimeError(f"the whole-sequence request returned {boxes} boxes")
    return result, median_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=30.0, help="seconds of load per round")
    parser.add_argument("--max-requests", type=int, default=100_000, help="requests per round at most")
    parser.add_argument("--rounds", type=int, default=3, help="rounds per phase; medians are printed")
    parser.add_argument("--clients", type=int, default=16)
    parser.add_argument("--tracks", type=int, default=100)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--page", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=7, help="timings of the whole-sequence request")
    parser.add_argument("--write-every", type=float, default=1.0, help="seconds between runs the writer commits")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-api-") as folder:
        store, key = build_store(Path(folder) / "store", args.tracks, args.frames)
        port = free_port()
        server = start_server(store.root, port)
        try:
            for phase, writing in (("idle store", False), ("while a flow writes runs", True)):
                rates, p99s, wholes, errors = [], [], [], 0
                for round_ in range(args.rounds):
                    result, whole_ms = run_phase(args, store, key, port, writing, round_)
                    units = len(list(store.sequence_dir(DATASET, SEQUENCE).glob("unit=*")))
                    print(f"[{phase}] round {round_ + 1}: {result.describe()}")
                    print(f"[{phase}] round {round_ + 1}: whole sequence {whole_ms:.1f} ms; {units} units in it")
                    rates.append(result.rate)
                    p99s.append(result.p99_ms)
                    wholes.append(whole_ms)
                    errors += result.errors
                print(
                    f"[{phase}] median of {args.rounds} rounds, {args.clients} clients, pages of {args.page} "
                    f"tracks: {statistics.median(rates):.0f} req/s, p99 {statistics.median(p99s):.1f} ms, "
                    f"{errors} errors; whole sequence ({args.tracks * args.frames} boxes) "
                    f"{statistics.median(wholes):.1f} ms"
                )
        finally:
            server.terminate()
            server.wait(timeout=10)


if __name__ == "__main__":
    main()
