"""Latency of /datasets and /review-queue as the store grows: the cost of keeping the views current.

Every request refreshes the API's DuckDB views (storage.connection.StoreViews), so a unit
committed or damaged since the last one is seen or left out. This writes a store of N sequences
with the store's own writers (each an ingest unit of --frames small frames plus one scored run
unit of 5 tracks), serves it in-process (FastAPI TestClient, no network) and times --requests
requests of each route after a warm-up, plus StoreViews.refresh() alone, for each
--recheck-s (the API's store_recheck_s; 0 lists every file on every request, as before it
existed). Numbers are medians in ms on whatever machine runs it (the report's: a shared 2-core one).

    .venv/bin/python benchmarks/bench_view_refresh.py [--sequences 100 1000] [--requests 50]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def build(root: Path, sequences: int, frames: int) -> None:
    """N sequences of dataset "bench", each with its ingest unit and one run unit (run r1)."""
    from storage.ingest import ingest_sources
    from storage.layout import open_store
    from storage.tracks import write_tracks
    from tests.api.conftest import RUN_R1
    from tests.storage.samples import random_frame, synthetic_source

    store = open_store(root)
    names = [f"s{i:04d}" for i in range(sequences)]
    sources = [synthetic_source(name, [random_frame(i, 20) for i in range(frames)]) for name in names]
    ingest_sources(store, "bench", "synthetic", Path("/bench"), sources, progress=False)
    for name in names:
        write_tracks(store, "bench", name, [t for t in RUN_R1 if t.frames.max() < frames], "r1", source="auto")


def _timed(call) -> float:
    start = time.perf_counter()
    call()
    return time.perf_counter() - start


def measure(root: Path, requests: int, rechecks: list[float]) -> dict[float, dict[str, float]]:
    """recheck_s -> target -> median ms; the apps take turns request by request, so a load that
    comes and goes on a shared machine weighs on each alike."""
    from fastapi.testclient import TestClient

    from api.main import create_app
    from api.settings import Settings
    from storage.api_keys import create_key
    from storage.layout import open_store

    _, key = create_key(open_store(root), "read", "bench")
    headers = {"Authorization": f"Bearer {key}"}
    calls: dict[float, dict[str, object]] = {}
    for recheck_s in rechecks:
        app = create_app(Settings(store_root=root, data_roots=(root.parent,), store_recheck_s=recheck_s))
        client = TestClient(app)

        def get(route: str, client: TestClient = client):
            def call() -> None:
                answer = client.get(route, headers=headers)
                if answer.status_code != 200:
                    raise RuntimeError(f"{route}: {answer.status_code} {answer.text[:200]}")

            return call

        views = app.state.autolabel.cursors.views
        calls[recheck_s] = {
            "/datasets": get("/datasets"), "/review-queue": get("/review-queue?limit=20"), "refresh()": views.refresh,
        }  # fmt: skip
    times: dict[float, dict[str, list[float]]] = {r: {name: [] for name in calls[r]} for r in rechecks}
    for target in ("/datasets", "/review-queue", "refresh()"):
        for recheck_s in rechecks:
            calls[recheck_s][target]()  # warm-up: the first listing checks every unit (then cached by stamps)
        for _ in range(requests):
            for recheck_s in rechecks:
                times[recheck_s][target].append(_timed(calls[recheck_s][target]))
    return {r: {name: 1000 * statistics.median(t) for name, t in times[r].items()} for r in rechecks}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--requests", type=int, default=50)
    parser.add_argument(
        "--recheck-s",
        type=float,
        nargs="+",
        default=[0.0, 2.0],
        help="The API's store_recheck_s values to compare (0: list every file on every request, as before).",
    )
    parser.add_argument("--keep", type=Path, help="Build (or reuse) the stores under this folder.")
    args = parser.parse_args()
    sys.path.insert(0, str(REPO))  # the sample tracks live with the tests
    with tempfile.TemporaryDirectory(prefix="views-") as scratch:
        base = args.keep or Path(scratch)
        for n in args.sequences:
            root = base / f"store-{n}"
            if not root.is_dir():
                start = time.perf_counter()
                build(root, n, args.frames)
                print(f"{n} sequences written in {time.perf_counter() - start:.1f} s", flush=True)
            for recheck_s, numbers in measure(root, args.requests, args.recheck_s).items():
                line = ", ".join(f"{k} {v:.2f} ms" for k, v in numbers.items())
                print(f"{n} sequences, store_recheck_s {recheck_s:g}: {line}", flush=True)


if __name__ == "__main__":
    main()
