"""kill -9 of real writers at seeded random points, >= 20 per kind; prints the counts and wall time.

Kinds: ``ingest`` (a 3-sequence ingest process), ``api`` (an ``autolabel serve`` app under
uvicorn killed while a client POSTs corrections) and ``semim`` (``autolabel semim --preset tiny``
killed once in each of its stages per chain: pre-train, pseudo-label, mixed; chains until each
stage has --kills kills that landed inside it, as read from the store). After each kill the
store must hold only whole units (store check, deep), every visible sequence, model and run
record complete, and a re-run must complete with nothing left in staging but expired leftovers
(tests/storage/fault_kills.py and tests/storage/semim_kills.py hold the loops; the tests run a
few of each).

    .venv/bin/python benchmarks/bench_fault_kills.py [--kills 20] [--seed 13] [--kinds ingest api semim]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

WINDOWS_S = {"ingest": 0.6, "api": 1.0}
"""Kill delays are drawn from [0, window): about one uninterrupted ingest, a second of corrections.
semim's windows start from each stage's duration in one uninterrupted calibration run and then
follow the durations the loop observes (tests/storage/semim_kills.py StageWindows)."""
KINDS = ("api", "ingest", "semim")


def _semim(root: Path, kills: int, seed: int) -> str:
    from prefect.settings import PREFECT_API_URL
    from prefect.testing.utilities import prefect_test_harness

    from tests.storage.semim_kills import STAGES, StageWindows, kill_semim_stages, make_template, stage_durations

    os.environ["PREFECT_SERVER_ANALYTICS_ENABLED"] = "false"
    start = time.perf_counter()
    template = make_template(root / "template")
    with prefect_test_harness(server_startup_timeout=120):  # one Prefect server for every child
        url = str(PREFECT_API_URL.value())
        durations = stage_durations(template, root, url)
        windows = StageWindows.calibrated(durations)
        print(f"semim calibration run, stage durations: {_seconds(durations)}", flush=True)

        def report(chain: int, landed: dict[str, str]) -> None:
            where = "; ".join(f"{stage}: {spot}" for stage, spot in landed.items())
            print(f"  chain {chain + 1} ({time.perf_counter() - start:.0f} s): {where}; "
                  f"windows now {_seconds(windows.seconds)}", flush=True)  # fmt: skip

        counts = kill_semim_stages(template, root, kills, seed, windows, url, on_chain=report)
    lines = []
    for stage in STAGES:
        where = ", ".join(f"{n} {landed}" for landed, n in sorted(counts.landed[stage].items()))
        lines.append(f"{stage}: {counts.kills(stage)} kills inside ({where})")
    lines.append(f"{counts.reruns_completed} chains, each re-run to completion, all checks passed")
    return "; ".join(lines)


def _seconds(by_stage: dict[str, float]) -> str:
    return ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds in by_stage.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--seed", type=int, default=13)
    parser.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS))
    args = parser.parse_args()
    sys.path.insert(0, str(REPO))  # the loops live with the tests (tests/storage/fault_kills.py)
    from tests.storage.fault_kills import kill_api_corrections, kill_ingests

    for kind in args.kinds:
        with tempfile.TemporaryDirectory(prefix=f"fault-{kind}-") as root:
            start = time.perf_counter()
            if kind == "semim":
                summary = _semim(Path(root), args.kills, args.seed)
            else:
                loop = kill_ingests if kind == "ingest" else kill_api_corrections
                counts = loop(Path(root), args.kills, args.seed, WINDOWS_S[kind])
                summary = (
                    f"{counts.kills} kills, all checks passed: {counts.killed_before_any_commit} before any "
                    f"commit, {counts.killed_with_some_committed} with some committed, "
                    f"{counts.finished_before_kill} finished before the kill"
                )
            wall = time.perf_counter() - start
        print(f"{kind}: {summary}; wall {wall:.1f} s", flush=True)


if __name__ == "__main__":
    main()
