"""Pseudo-labelling on a Dask cluster of 1 and 2 worker processes, and the runner's per-task overhead.

Run: .venv/bin/python benchmarks/bench_dask_runner.py [--sequences 4] [--frames 20] [--preset cpu]
    [--repeats 3] [--trivial 100]
A store of ``--sequences`` simulated sequences is pseudo-labelled by an untrained network of
the SEMIM ``--preset`` through ``flows.fan_out.map_sequences`` with ``pseudo_label_sequence``,
exactly as the ``pseudo_label`` flow fans out, inside a flow under a temporary Prefect server.
Each configuration (threads with 2 workers; Dask LocalCluster with 1 and 2 single-threaded
worker processes) runs once to warm up (worker imports, the model load) and then ``--repeats``
times; the median wall time is printed, with the 1-to-2-worker ratio. The overhead: ``--trivial``
tasks that return at once, the wall time per task on each runner.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from prefect import flow, task
from prefect.cache_policies import NO_CACHE
from prefect.testing.utilities import prefect_test_harness

from autolabel.model.build import build_model
from autolabel.semi.config import semim_preset
from autolabel.sim.simulate import simulate_dataset
from autolabel.train.checkpoint import TrainingData, save_checkpoint
from flows.fan_out import map_sequences
from flows.settings import FlowSettings
from flows.tasks_train import pseudo_label_sequence
from storage.ingest import ingest_kitti
from storage.layout import open_store

DATASET = "bench"


@task(cache_policy=NO_CACHE)
def _trivial(value: int) -> int:
    return value


@flow(name="bench-pseudo-label")
def _pseudo_label(settings: FlowSettings, checkpoint: str, preset: str, names: list[str]) -> int:
    store = open_store(settings.store_root)
    parameters = {
        name: {"store": store, "dataset": DATASET, "sequence": name, "checkpoint": Path(checkpoint),
               "config": semim_preset(preset), "model_id": "bench"}
        for name in names
    }  # fmt: skip
    return sum(len(tracks) for _, tracks in map_sequences(settings, pseudo_label_sequence, parameters))


@flow(name="bench-trivial")
def _trivial_fan_out(settings: FlowSettings, count: int) -> int:
    return sum(value for _, value in map_sequences(settings, _trivial, {str(i): {"value": i} for i in range(count)}))


def _median_seconds(run: Callable[[], object], repeats: int) -> tuple[float, object]:
    result = run()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=4)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--preset", default="cpu", choices=("tiny", "cpu"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--trivial", type=int, default=100)
    args = parser.parse_args()

    import distributed  # the cluster extra

    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")  # offline: no telemetry attempts

    with tempfile.TemporaryDirectory() as tmp, prefect_test_harness(server_startup_timeout=60):
        root = Path(tmp)
        names = simulate_dataset(root / "kitti", args.sequences, args.frames, seed=0)
        store = open_store(root / "store")
        ingest_kitti(store, root / "kitti", DATASET, progress=False)
        config = semim_preset(args.preset)
        checkpoint = save_checkpoint(root / "model.pt", build_model(config.model), config.model, config.train,
                                     epoch=0, data=TrainingData((), (), (), ""))  # fmt: skip
        print(f"{len(names)} sequences x {args.frames} sweeps, untrained {args.preset!r} network, "
              f"median of {args.repeats} after a warm-up")  # fmt: skip

        def measure(settings: FlowSettings, label: str) -> tuple[float, float]:
            labelling, tracks = _median_seconds(
                lambda: _pseudo_label(settings, str(checkpoint), args.preset, names), args.repeats
            )
            overhead, _ = _median_seconds(lambda: _trivial_fan_out(settings, args.trivial), args.repeats)
            per_task_ms = 1000 * overhead / args.trivial
            print(f"{label:>24}: pseudo-labelling {labelling:6.2f} s ({tracks} tracks), "
                  f"{args.trivial} trivial tasks {overhead:6.2f} s = {per_task_ms:6.1f} ms/task")  # fmt: skip
            return labelling, per_task_ms

        measure(FlowSettings(task_runner="threads", max_workers=2, store_root=root / "store"), "threads (2)")
        seconds = {}
        for workers in (1, 2):
            with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                          dashboard_address=None, silence_logs=40) as cluster:  # fmt: skip
                settings = FlowSettings(task_runner="dask", cluster_address=cluster.scheduler_address,
                                        store_root=root / "store")  # fmt: skip
                seconds[workers], _ = measure(settings, f"dask, {workers} worker(s)")
        print(f"pseudo-labelling, 1 worker / 2 workers: {seconds[1] / seconds[2]:.2f}x")


if __name__ == "__main__":
    main()
