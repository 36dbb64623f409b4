"""Latency of the catalog, track page, review queue and export routes as the store grows.

Each store (written by benchmarks/make_synthetic_store.py: N sequences of 1,000 boxes) is served
by the real app (api.main.create_app) through fastapi's TestClient, in this process. Per store
and route: the first request (cold: nothing cached) and the median of --repeats more (warm).

    .venv/bin/python benchmarks/make_synthetic_store.py /tmp/s1000 --sequences 1000
    .venv/bin/python benchmarks/bench_store_scale.py /tmp/s100 /tmp/s1000 /tmp/s10000 [--repeats 5]
    .venv/bin/python benchmarks/bench_store_scale.py /tmp/s1000 --compact --routes datasets review_queue

--compact first writes the store's compacted index (storage.store_compaction, timed: compact_ms, and
again once it is current: recompact_ms), which /datasets and /review-queue then read; without it
they read every unit's files (a store that has an index from an earlier --compact still uses it).

A route whose warm time grows with N where its answer does not (a sequence's page, one export)
reads more of the store than it needs to.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from fastapi.testclient import TestClient
from make_synthetic_store import RUN_ID, dataset_name, sequence_name  # this folder (run as a script)

from api.main import create_app
from api.settings import Settings
from storage.api_keys import create_key
from storage.layout import open_store
from storage.store_compaction import compact


def _routes(num_sequences: int, num_datasets: int) -> dict[str, str]:
    """Route name -> URL; the sequence is one in the middle of the store."""
    middle = num_sequences // 2
    sequence_id = f"{dataset_name(middle % num_datasets)}:{sequence_name(middle)}"
    return {
        "datasets": "/datasets",
        "sequence": f"/sequences/{sequence_id}",
        "track_page": f"/sequences/{sequence_id}/tracks?limit=50",
        "review_queue": "/review-queue?limit=50",
        "review_queue_sequence": f"/review-queue?limit=50&sequence_id={sequence_id}",
        "export_openlabel": f"/sequences/{sequence_id}/export?format=openlabel&run_id={RUN_ID}",
        "export_kitti": f"/sequences/{sequence_id}/export?format=kitti&run_id={RUN_ID}",
    }


def _timed(call: Callable[[], object]) -> float:
    start = time.perf_counter()
    call()
    return (time.perf_counter() - start) * 1000.0


def bench_store(root: Path, repeats: int, compacted: bool = False, only: list[str] | None = None) -> dict[str, object]:
    """{"sequences": N, "startup_ms": ..., route: {"cold_ms", "warm_median_ms"}} for one store.

    compacted: write the store's index first (timed); only: these routes (default: all).
    """
    store = open_store(root)
    compaction: dict[str, object] = {}
    if compacted:
        for name in ("compact_ms", "recompact_ms"):
            start = time.perf_counter()
            compact(store)
            compaction[name] = round((time.perf_counter() - start) * 1000, 1)
    num_sequences = sum(1 for _ in store.sequences_dir.glob("dataset=synth*/sequence=*"))
    num_datasets = sum(1 for _ in store.sequences_dir.glob("dataset=synth*"))
    key = create_key(store, "read", "bench-scale")[1]
    settings = Settings(store_root=root, data_roots=(root.parent,), exports_per_minute=1e6, export_burst=10_000)
    start = time.perf_counter()
    app = create_app(settings)
    result: dict[str, object] = {"sequences": num_sequences, "startup_ms": (time.perf_counter() - start) * 1000}
    result |= compaction
    headers = {"X-API-Key": key}
    with TestClient(app) as client:

        def get(url: str) -> None:
            response = client.get(url, headers=headers)
            if response.status_code != 200:
                raise RuntimeError(f"{url}: {response.status_code} {response.text[:200]}")
            _ = response.content

        for name, url in _routes(num_sequences, num_datasets).items():
            if only and name not in only:
                continue
            cold = _timed(lambda url=url: get(url))
            warm = [_timed(lambda url=url: get(url)) for _ in range(repeats)]
            result[name] = {"cold_ms": round(cold, 1), "warm_median_ms": round(statistics.median(warm), 1)}
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("stores", type=Path, nargs="+", help="stores made by make_synthetic_store.py")
    parser.add_argument("--repeats", type=int, default=5, help="warm requests per route (the median is reported)")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--compact", action="store_true", help="write each store's index first (timed)")
    parser.add_argument("--routes", nargs="+", help="only these routes (names as printed)")
    args = parser.parse_args(argv)
    results = [bench_store(root, args.repeats, args.compact, args.routes) for root in args.stores]
    names = [name for name in results[0] if isinstance(results[0][name], dict)]
    print(f"{'route (warm median / cold, ms)':32s}" + "".join(f"{r['sequences']:>18,}" for r in results))
    print(f"{'startup':32s}" + "".join(f"{r['startup_ms']:>18.0f}" for r in results))
    for name in ("compact_ms", "recompact_ms"):
        if name in results[0]:
            print(f"{name:32s}" + "".join(f"{r[name]:>18.0f}" for r in results))
    for name in names:
        cells = "".join(f"{r[name]['warm_median_ms']:>10.1f} /{r[name]['cold_ms']:>6.0f}" for r in results)
        print(f"{name:32s}{cells}")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
