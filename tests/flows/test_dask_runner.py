"""The per-sequence fan-out on a real Dask cluster: two worker processes, the same labels as threads."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from prefect import flow, task
from prefect.cache_policies import NO_CACHE

from autolabel.errors import InputError
from autolabel.semi.config import semim_preset
from autolabel.sim.simulate import simulate_dataset
from flows.fan_out import map_sequences
from flows.settings import FlowSettings
from flows.tasks_train import pseudo_label_sequence
from storage.ingest import ingest_kitti
from storage.layout import Store, open_store
from tests.flows.conftest import register_untrained_model

distributed = pytest.importorskip("distributed", reason="the cluster extra (pip install -e '.[cluster]')")

pytestmark = pytest.mark.slow  # worker processes and a Prefect server: tens of seconds

DATASET = "unl"
SEQUENCES = ("0000", "0001", "0002", "0003")


@pytest.fixture(scope="module")
def cluster() -> Iterator[distributed.LocalCluster]:
    """Two single-threaded worker processes, as a small real cluster would run them."""
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
    ) as local:
        yield local


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> tuple[Store, Path]:
    """Four simulated sequences of 8 sweeps in one dataset, and an untrained tiny tracker registered as "m"."""
    folder = tmp_path_factory.mktemp("dask")
    simulate_dataset(folder / "kitti", len(SEQUENCES), 8, seed=3)
    store = open_store(folder / "store")
    ingest_kitti(store, folder / "kitti", DATASET, progress=False)
    return store, register_untrained_model(store, "m")


@flow(name="dask-fan-out-test")
def _pseudo_label(runner: str, address: str | None, store_root: str, checkpoint: str) -> dict[str, list]:
    """Pseudo-label every sequence with the untrained model, fanned out as the flows do it."""
    settings = FlowSettings(task_runner=runner, cluster_address=address, max_workers=2, store_root=store_root)
    parameters = {
        name: {"store": open_store(Path(store_root)), "dataset": DATASET, "sequence": name,
               "checkpoint": Path(checkpoint), "config": semim_preset("tiny"), "model_id": "m"}
        for name in SEQUENCES
    }  # fmt: skip
    return dict(map_sequences(settings, pseudo_label_sequence, parameters))


@task(cache_policy=NO_CACHE)
def _checked(value: int) -> int:
    if value < 0:
        raise InputError(None, f"negative value {value}")
    return value * 10


@flow(name="dask-fan-out-errors")
def _fan_out(address: str, values: dict[str, int]) -> dict[str, int]:
    settings = FlowSettings(task_runner="dask", cluster_address=address)
    return dict(map_sequences(settings, _checked, {name: {"value": v} for name, v in values.items()}))


def test_pseudo_labels_on_two_dask_workers_equal_the_thread_runners(
    prefect_harness: None, cluster: distributed.LocalCluster, store: tuple[Store, Path]
) -> None:
    root, checkpoint = str(store[0].root), str(store[1])
    threads = _pseudo_label("threads", None, root, checkpoint)
    # Not the default client: prefect-dask would run on a default client's cluster whatever the settings say.
    with distributed.Client(cluster, set_as_default=False) as client, distributed.get_task_stream(client) as stream:
        dask = _pseudo_label("dask", cluster.scheduler_address, root, checkpoint)
    assert sorted(dask) == sorted(threads) == list(SEQUENCES)
    assert sum(len(tracks) for tracks in threads.values()) >= len(SEQUENCES)
    for name in SEQUENCES:
        assert [t.track_id for t in dask[name]] == [t.track_id for t in threads[name]], name
        for ours, theirs in zip(dask[name], threads[name], strict=True):
            np.testing.assert_array_equal(ours.frames, theirs.frames)
            np.testing.assert_array_equal(ours.boxes, theirs.boxes)
            np.testing.assert_array_equal(ours.scores, theirs.scores)
            assert (ours.model_id, ours.source) == ("m", "pseudo")
    workers = {record["worker"] for record in stream.data}
    assert workers == set(cluster.scheduler_info["workers"]) and len(workers) == 2  # both worker processes ran tasks


def test_the_fan_out_on_dask_returns_every_result_and_raises_a_tasks_error(
    prefect_harness: None, cluster: distributed.LocalCluster
) -> None:
    assert _fan_out(cluster.scheduler_address, {"a": 1, "b": 2, "c": 3}) == {"a": 10, "b": 20, "c": 30}
    assert _fan_out(cluster.scheduler_address, {}) == {}
    with pytest.raises(InputError, match="negative value -1"):
        _fan_out(cluster.scheduler_address, {"a": 1, "b": -1})
