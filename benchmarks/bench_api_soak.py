"""Soak: the API load of bench_api_load.py for --minutes (default 10) while a flow's stand-in
commits runs into the sequence and is killed with SIGKILL every --kill-every seconds (a new one
starts at once), as a worker dying mid-write would.

Printed every --window seconds and in total: requests/s, p50/p99, answers by status (errors:
anything but 200; a 503 is documented only for a damaged unit or a store changing under a
query, Retry-After set), the server's resident memory (VmRSS) and its growth since the first
window (each committed run adds its boxes to the served sequence, so some growth is data), the
writers killed and the runs committed. At the end /ready must say the store is
whole (no damaged unit) and every committed run must be served whole.

    .venv/bin/python benchmarks/bench_api_soak.py [--minutes 10] [--clients 16]
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_api_load as load  # noqa: E402 (the load benchmark this one runs for longer)


def rss_mib(pid: int) -> float:
    """Resident memory of process ``pid`` in MiB (Linux /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def start_writer(root: Path, prefix: str, args: argparse.Namespace) -> tuple[multiprocessing.Process, object]:
    stop = multiprocessing.Event()
    writer = multiprocessing.Process(
        target=load.write_runs, args=(str(root), prefix, args.tracks, args.frames, args.write_every, stop)
    )
    writer.start()
    return writer, stop


def committed_runs(store_dir: Path) -> int:
    return sum(1 for _ in store_dir.glob("unit=run-w*"))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--window", type=float, default=20.0, help="seconds per printed window")
    parser.add_argument("--kill-every", type=float, default=30.0, help="seconds between SIGKILLs of the writer")
    parser.add_argument("--clients", type=int, default=16)
    parser.add_argument("--tracks", type=int, default=100)
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--page", type=int, default=10)
    parser.add_argument("--write-every", type=float, default=1.0, help="seconds between runs a writer commits")
    args = parser.parse_args()
    totals = load.LoadResult()
    with tempfile.TemporaryDirectory(prefix="bench-soak-") as folder:
        store, key = load.build_store(Path(folder) / "store", args.tracks, args.frames)
        sequence_dir = store.sequence_dir(load.DATASET, load.SEQUENCE)
        port = load.free_port()
        server = load.start_server(store.root, port)
        generation = 0
        writer, stop = start_writer(store.root, f"w{generation}-", args)
        kills, first_rss = 0, None
        start = last_kill = time.monotonic()
        try:
            load.whole_sequence_ms(f"http://127.0.0.1:{port}", key, args.tracks, 1)  # warm the caches
            while time.monotonic() - start < args.minutes * 60:
                left = args.minutes * 60 - (time.monotonic() - start)
                window = asyncio.run(
                    load.load(port, key, args.clients, args.page, min(args.window, left), 10**9)
                )
                totals.latencies_s += window.latencies_s
                totals.errors += window.errors
                totals.statuses += window.statuses
                totals.elapsed_s += window.elapsed_s
                if time.monotonic() - last_kill >= args.kill_every:
                    os.kill(writer.pid, signal.SIGKILL)  # mid-write, wherever it is
                    writer.join()
                    kills += 1
                    generation += 1
                    writer, stop = start_writer(store.root, f"w{generation}-", args)
                    last_kill = time.monotonic()
                rss = rss_mib(server.pid)
                first_rss = rss if first_rss is None else first_rss
                print(f"[{time.monotonic() - start:6.0f} s] {window.describe()}; statuses {dict(window.statuses)}; "
                      f"server RSS {rss:.0f} MiB ({rss - first_rss:+.0f}); writers killed {kills}, "
                      f"runs committed {committed_runs(sequence_dir)}", flush=True)  # fmt: skip
        finally:
            stop.set()
            writer.join(timeout=30)
        load_end_rss = rss_mib(server.pid)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers={"X-API-Key": key}, timeout=30) as client:
            ready = client.get("/ready").json()
            runs = sorted(p.name.removeprefix("unit=run-") for p in sequence_dir.glob("unit=run-w*"))
            whole = [
                len(client.get(f"/sequences/{load.DATASET}:{load.SEQUENCE}/tracks",
                               params={"run_id": run, "limit": args.tracks}).json()["items"])
                for run in runs
            ]  # fmt: skip
        final_rss = rss_mib(server.pid)
        server.terminate()
        server.wait(timeout=10)
    ms = np.array(totals.latencies_s) * 1000
    unexpected = {s: n for s, n in totals.statuses.items() if s not in (200, 503)}
    print(
        f"soak of {args.minutes:g} min, {args.clients} clients: {len(ms)} requests, "
        f"{len(ms) / totals.elapsed_s:.0f} req/s, "
        f"p50 {np.percentile(ms, 50):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms, max {ms.max():.0f} ms; "
        f"statuses {dict(totals.statuses)}; server RSS {first_rss:.0f} -> {load_end_rss:.0f} MiB under load "
        f"({load_end_rss - first_rss:+.0f}; the sequence grew by the runs committed), {final_rss:.0f} MiB after "
        f"serving every run whole; {kills} writers killed; {len(runs)} runs committed, "
        f"{sum(n == args.tracks for n in whole)} served whole; /ready {ready.get('status')} "
        f"(damaged: {len(ready.get('damaged', []))})"
    )
    broken = unexpected or any(n != args.tracks for n in whole) or ready.get("damaged")
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
