"""Latency of the store on disk and on S3-compatible object storage (moto's server on loopback).

The same store is written twice by the product's writers (``--sequences`` sequences of
``--frames`` sweeps of ``--points`` points, ``--tracks`` ground-truth tracks and one run of as many
scored tracks each): into a folder and into a fresh bucket of moto's server, started in its own
process on a loopback port.
The real app (api.main.create_app) serves each through fastapi's TestClient. Per store: the
ingest wall time, and per route the first request (cold) and the median of ``--repeats`` more
(each on another frame or sequence where the route names one: for the track page and the
sequence's review queue each is that sequence's first read); the last column is S3 / local.

    .venv/bin/python benchmarks/bench_s3_store.py [--sequences 20 --frames 50 --points 20000 --repeats 15]

Loopback S3 measures the request overhead of the protocol (HTTP, signing, moto's own handling),
not a network: a real endpoint adds its round-trip time to every request counted here.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from autolabel.data.types import Frame, Track
from storage.ingest import SourceSequence, ingest_sources
from storage.layout import Store, open_store
from storage.tracks import write_tracks


def source(name: str, frames: int, points: int, tracks: int, seed: int) -> SourceSequence:
    rng = np.random.default_rng(seed)
    sweeps = [Frame(i, rng.uniform(-60, 60, (points, 4)).astype(np.float32), 0.1 * i) for i in range(frames)]
    return SourceSequence(name, sweeps, truth(tracks, frames, rng), ("x", "y", "z", "r"), "synthetic",
                          Path("/bench") / name, f"bench:{seed}", lambda i: 0)  # fmt: skip


def truth(count: int, frames: int, rng: np.random.Generator, scored: bool = False) -> tuple[Track, ...]:
    made = []
    for track_id in range(1, count + 1):
        boxes = np.column_stack([rng.uniform(-30, 30, (frames, 3)), rng.uniform(1, 5, (frames, 3)),
                                 rng.uniform(-3, 3, frames)])  # fmt: skip
        scores = rng.uniform(0, 1, frames) if scored else None
        made.append(Track(track_id, "Car", np.arange(frames), boxes, scores=scores))
    return tuple(made)


def build(root: str | Path, args: argparse.Namespace) -> tuple[Store, float]:
    store = open_store(root)
    begun = time.perf_counter()
    sources = [source(f"s{i:03d}", args.frames, args.points, args.tracks, i) for i in range(args.sequences)]
    ingest_sources(store, "bench", "synthetic", Path("/bench"), sources, progress=False)
    rng = np.random.default_rng(99)
    for item in sources:
        write_tracks(store, "bench", item.name, truth(args.tracks, args.frames, rng, scored=True), "r1", source="auto")
    return store, time.perf_counter() - begun


def timed_routes(store: Store, args: argparse.Namespace) -> dict[str, dict[str, float]]:
    from fastapi.testclient import TestClient

    from api.main import create_app
    from api.settings import Settings
    from storage.api_keys import create_key

    settings = Settings(store_root=store.location, data_roots=(Path(tempfile.mkdtemp()),))
    client = TestClient(create_app(settings))
    _, key = create_key(store, "read", "bench")
    headers = {"Authorization": f"Bearer {key}"}
    middle = f"bench:s{args.sequences // 2:03d}"
    routes = {
        "datasets": lambda i: "/datasets",
        "frame_points": lambda i: f"/sequences/{middle}/frames/{i % args.frames}/points",
        "frame_boxes": lambda i: f"/sequences/{middle}/frames/{i % args.frames}/boxes",
        "track_page": lambda i: f"/sequences/bench:s{i % args.sequences:03d}/tracks?limit=50",
        "review_queue": lambda i: "/review-queue?limit=50",
        "review_queue_sequence": lambda i: f"/review-queue?limit=50&dataset=bench&sequence=s{i % args.sequences:03d}",
    }
    found = {}
    for name, url in routes.items():
        times = []
        for i in range(args.repeats + 1):
            begun = time.perf_counter()
            response = client.get(url(i), headers=headers)
            times.append((time.perf_counter() - begun) * 1000)
            if response.status_code != 200:
                raise SystemExit(f"{url(i)}: {response.status_code} {response.text[:200]}")
        found[name] = {"cold_ms": times[0], "warm_median_ms": statistics.median(times[1:]),
                       "warm_min_ms": min(times[1:]), "warm_max_ms": max(times[1:])}  # fmt: skip
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=20)
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--points", type=int, default=20000)
    parser.add_argument("--tracks", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/s3_store.json"))
    args = parser.parse_args()

    import socket
    import subprocess
    import sys

    import boto3

    with socket.socket() as probe:  # a free port for the endpoint
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # moto's server in its own process, as an endpoint is: in this one it would share the GIL with the app.
    server = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    os.environ.update(AWS_ENDPOINT_URL=f"http://127.0.0.1:{port}", AWS_ACCESS_KEY_ID="bench",
                      AWS_SECRET_ACCESS_KEY="bench", AWS_DEFAULT_REGION="us-east-1")  # fmt: skip
    results = {}
    try:
        for attempt in range(100):
            try:
                boto3.client("s3").create_bucket(Bucket="bench")
                break
            except Exception:  # not listening yet
                if attempt == 99:
                    raise
                time.sleep(0.1)
        for name, root in (("local", Path(tempfile.mkdtemp()) / "store"), ("s3", "s3://bench/store")):
            store, ingest_s = build(root, args)
            results[name] = {"ingest_s": ingest_s, "routes": timed_routes(store, args)}
    finally:
        server.terminate()
        server.wait(timeout=30)
    size = args.sequences * args.frames * args.points * 16 / 1e6
    print(f"{args.sequences} sequences x {args.frames} frames x {args.points} points ({size:.0f} MB of points), "
          f"{args.repeats} warm requests per route")  # fmt: skip
    print(f"ingest: local {results['local']['ingest_s']:.1f} s, S3 {results['s3']['ingest_s']:.1f} s")
    print("| route | local cold ms | local warm median ms | S3 cold ms | S3 warm median ms | S3 / local (warm) |")
    print("|---|---|---|---|---|---|")
    for route, local in results["local"]["routes"].items():
        remote = results["s3"]["routes"][route]
        ratio = remote["warm_median_ms"] / local["warm_median_ms"]
        print(f"| {route} | {local['cold_ms']:.1f} | {local['warm_median_ms']:.2f} | {remote['cold_ms']:.1f} | "
              f"{remote['warm_median_ms']:.2f} | {ratio:.1f}x |")  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"settings": {k: str(v) for k, v in vars(args).items()}} | results, indent=1))


if __name__ == "__main__":
    main()
