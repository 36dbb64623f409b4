"""Start-up of the API and of ``connect()`` on big stores: what a per-file check at start costs.

Each measurement runs in a fresh process (so no unit check is cached from an earlier one):
``api`` times create_app(Settings(store_root=ROOT)) plus the app's start-up through a TestClient;
``connect`` times storage.connect(open_store(ROOT)) plus one query over every view; ``checked``
(the API only) is the time from the start until /ready stops saying "checking" (the full-store
check that runs in the background). Prints the median and the runs, per store.

    .venv/bin/python benchmarks/make_synthetic_store.py /tmp/s1000 --sequences 1000
    .venv/bin/python benchmarks/bench_startup.py /tmp/s100 /tmp/s1000 [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
READY_TIMEOUT_S = 1800.0


def _measure_api(root: str) -> dict[str, float]:
    from fastapi.testclient import TestClient

    from api.main import create_app
    from api.settings import Settings
    from storage.api_keys import create_key
    from storage.layout import open_store

    _, key = create_key(open_store(root), "read", "bench-startup")
    start = time.perf_counter()
    app = create_app(Settings(store_root=root))
    with TestClient(app) as client:
        started = time.perf_counter() - start
        while True:
            body = client.get("/ready", headers={"Authorization": f"Bearer {key}"}).json()
            if body["status"] != "checking" or time.perf_counter() - start > READY_TIMEOUT_S:
                break
            time.sleep(0.05)
        return {"api": started, "checked": time.perf_counter() - start, "damaged": len(body["damaged"])}


def _measure_connect(root: str) -> dict[str, float]:
    from storage.connection import connect
    from storage.layout import TABLES, open_store

    start = time.perf_counter()
    conn = connect(open_store(root))
    for table in TABLES:
        conn.execute(f"SELECT count(*) FROM {table}").fetchone()
    return {"connect": time.perf_counter() - start}


def _child(what: str, root: str) -> dict[str, float]:
    command = [sys.executable, __file__, "--child", what, root]
    out = subprocess.run(command, cwd=REPO, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("roots", nargs="*", type=Path, help="store roots (benchmarks/make_synthetic_store.py)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--what", nargs="+", choices=("api", "connect"), default=["api", "connect"])
    parser.add_argument("--child", nargs=2, metavar=("WHAT", "ROOT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        sys.path.insert(0, str(REPO))
        measure = _measure_api if args.child[0] == "api" else _measure_connect
        print(json.dumps(measure(args.child[1])))
        return
    for root in args.roots:
        sequences = sum(1 for path in (root / "sequences").glob("dataset=*/sequence=*") if "=_" not in str(path))
        for what in args.what:
            runs = [_child(what, str(root)) for _ in range(args.repeat)]
            for name in runs[0]:
                values = [run[name] for run in runs]
                shown = ", ".join(f"{v:.2f}" for v in values)
                print(f"{root.name} ({sequences} sequences) {name}: median {statistics.median(values):.2f} [{shown}]")


if __name__ == "__main__":
    main()
