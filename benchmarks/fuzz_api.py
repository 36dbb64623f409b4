"""Fuzz the API with schemathesis against its own OpenAPI schema: no 5xx, no schema violation.

The API runs under uvicorn (in a thread of this process) over a store written by the project's
writers, named like the schema's examples (sequence ``kitti:0000``, run ``3f2a`` with track 12),
so the examples phase reaches real data. schemathesis gets a write key, so every route is
reachable: corrections and exports really write (into a temporary folder), and POST /runs goes
to a stand-in for the Prefect API (no Prefect server runs here) that accepts runs until the
queue limit, so 202 and 429 are both exercised; without any Prefect POST /runs answers 503 by
design (tests/api/test_runs.py). schemathesis runs its examples, coverage and fuzzing phases
for at most --max-time seconds and checks every answer:

- not_a_server_error: no 5xx;
- status_code_conformance, content_type_conformance, response_schema_conformance: each answer
  is one the schema documents, with the documented media type and body schema.

    .venv/bin/python benchmarks/fuzz_api.py [--max-time 120]

Exit code: schemathesis' (0 when no check failed).
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from datetime import UTC, datetime
from pathlib import Path

import httpx
import numpy as np
import uvicorn

from api.main import create_app
from api.runs_backend import FlowRunInfo
from api.settings import Settings
from autolabel.data.types import Frame, Track
from storage.api_keys import create_key
from storage.ingest import SourceSequence, ingest_sources
from storage.layout import Store, open_store
from storage.tracks import write_tracks

REPO = Path(__file__).resolve().parents[1]
CHECKS = "not_a_server_error,status_code_conformance,content_type_conformance,response_schema_conformance"


class StandInPrefect:
    """Accepts flow runs and remembers them; reports them all as unfinished."""

    def __init__(self) -> None:
        self.runs: dict[uuid.UUID, FlowRunInfo] = {}

    async def start(self, deployment: str, parameters: dict) -> FlowRunInfo:
        run_id = uuid.uuid4()
        self.runs[run_id] = FlowRunInfo(
            str(run_id), deployment, "SCHEDULED", "Scheduled", datetime.now(UTC), None, None
        )
        return self.runs[run_id]

    async def count_unfinished(self) -> int:
        return len(self.runs)

    async def read(self, run_id: uuid.UUID) -> FlowRunInfo | None:
        return self.runs.get(run_id)

    async def healthy(self) -> bool:
        return True


def tracks(first: int, n: int, n_frames: int, seed: int, scored: bool) -> list[Track]:
    rng = np.random.default_rng(seed)
    made = []
    for i in range(first, first + n):
        frames = np.arange(rng.integers(0, n_frames // 2), n_frames, dtype=np.int64)
        boxes = np.column_stack(
            [
                rng.uniform(-30, 30, (len(frames), 3)),
                rng.uniform(0.5, 5, (len(frames), 3)),
                rng.uniform(-3, 3, len(frames)),
            ]
        )
        made.append(Track(i, "Car", frames, boxes, scores=rng.uniform(0, 1, len(frames)) if scored else None))
    return made


def build_store(root: Path) -> Store:
    """Sequence kitti:0000 (12 frames): ground truth tracks 0-2 and run 3f2a (scored) tracks 10-13."""
    store = open_store(root)
    rng = np.random.default_rng(0)
    frames = [Frame(i, rng.uniform(-20, 20, (64, 4)).astype(np.float32), 0.1 * i) for i in range(12)]
    source = SourceSequence(
        name="0000",
        frames=frames,
        tracks=tuple(tracks(0, 3, 12, 1, scored=False)),
        channels=("x", "y", "z", "intensity"),
        source_format="synthetic",
        source_path=root,
        fingerprint="fuzz",
        reader_dropped=lambda i: 0,
    )
    ingest_sources(store, "kitti", "synthetic", root, [source], progress=False)
    run = tracks(10, 4, 12, 2, scored=True)
    write_tracks(store, "kitti", "0000", run, "3f2a", source="auto", model_id="m2track-r2", round=2)
    return store


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--max-time", type=int, default=120, help="seconds schemathesis may run")
    parser.add_argument("--workers", default="1", help="schemathesis workers")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="fuzz-api-") as folder:
        data = Path(folder)
        store = build_store(data / "store")
        _, key = create_key(store, "write", "fuzz")
        port = free_port()
        settings = Settings(store_root=store.root, data_roots=(data,), run_burst=1000, max_queued_runs=20)
        config = uvicorn.Config(create_app(settings, runs_backend=StandInPrefect()), port=port, log_level="warning")
        server = uvicorn.Server(config)
        thread = threading.Thread(target=server.run, daemon=True)
        thread.start()
        try:
            deadline = time.monotonic() + 30
            while not server.started:
                if time.monotonic() > deadline:
                    raise RuntimeError("the API did not start")
                time.sleep(0.1)
            httpx.get(f"http://127.0.0.1:{port}/health", timeout=5).raise_for_status()
            schemathesis = str(Path(sys.executable).parent / "schemathesis")
            run = [
                schemathesis,
                "run",
                f"http://127.0.0.1:{port}/openapi.json",
                "--header",
                f"Authorization: Bearer {key}",
                "--checks",
                CHECKS,
                "--phases",
                "examples,coverage,fuzzing",
                "--max-time",
                str(args.max_time),
                "--workers",
                args.workers,
                "--request-timeout",
                "30",
                "--suppress-health-check",
                "too_slow,filter_too_much",
            ]
            return subprocess.run(run, cwd=REPO, check=False).returncode
        finally:
            server.should_exit = True
            thread.join(timeout=10)


if __name__ == "__main__":
    sys.exit(main())
