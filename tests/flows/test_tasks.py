"""The flows' task logic, called through ``.fn()`` (no Prefect server), and their small helpers."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from prefect.task_runners import ThreadPoolTaskRunner

from autolabel.data.types import LabelledSequence
from autolabel.errors import ConfigError, InputError
from flows.auto_label import resolve_target
from flows.evaluate import report_metrics
from flows.io_retries import is_io_failure
from flows.run_records import child_run_id, recorded_parameters
from flows.semim import semim_step_run_ids
from flows.settings import FlowSettings, build_task_runner
from flows.tasks_report import artifact_key, markdown_report
from flows.tasks_store import (
    dataset_sequences,
    read_first_boxes,
    sequences_to_label,
    store_metrics,
    store_tracks,
    summarize_statistics,
)
from flows.tasks_track import score_predictions
from storage.connection import connect
from storage.layout import Store
from storage.runs import RunLabelStatistics, read_run_metrics, record_run_start, record_run_status
from storage.tracks import read_tracks
from tests.autolabel.refine.test_sequence_labeller import still_sequence, truth_track
from tests.flows.conftest import LABELLED, UNLABELLED, make_flow_store


@pytest.fixture
def store(tmp_path: Path, sim_root: Path) -> Store:
    return make_flow_store(tmp_path, sim_root)


def test_dataset_sequences_lists_and_checks_names(store: Store) -> None:
    assert dataset_sequences.fn(store, LABELLED) == ["0000"]
    assert dataset_sequences.fn(store, UNLABELLED, ["0001"]) == ["0001"]
    with pytest.raises(InputError, match="has no sequence 0009"):
        dataset_sequences.fn(store, LABELLED, ["0009"])
    with pytest.raises(InputError, match="holds no ingested sequence"):
        dataset_sequences.fn(store, "nothing")


def test_first_boxes_keep_only_each_tracks_first_box(store: Store) -> None:
    truth = read_tracks(connect(store), UNLABELLED, "0001", source="ground_truth")
    spans = read_first_boxes.fn(store, UNLABELLED, "0001")
    to_end = read_first_boxes.fn(store, UNLABELLED, "0001", to_end=True)
    assert [s.track_id for s in spans.tracks] == [t.track_id for t in truth]
    for start, end, track in zip(spans.tracks, to_end.tracks, truth, strict=True):
        np.testing.assert_array_equal(start.first_box, track.boxes[0])
        assert (start.first_frame, start.last_frame) == (track.frames[0], track.frames[-1])
        assert end.last_frame is None  # to the sequence's end


def test_scoring_counts_a_missing_prediction_as_failed() -> None:
    truth = [LabelledSequence(still_sequence(), (truth_track([0, 1, 2], 1), truth_track([0, 1, 2], 2)))]
    perfect = score_predictions.fn(truth, {"still": list(truth[0].tracks)}, ["Car"])
    half = score_predictions.fn(truth, {"still": [truth[0].tracks[0]]}, ["Car"])
    assert perfect["mean"]["precision"] == pytest.approx(100.0)
    assert half["mean"]["precision"] == pytest.approx(50.0) and half["mean"]["tracks"] == 2
    assert report_metrics(half)["precision_Car"] == pytest.approx(50.0)
    with pytest.raises(InputError, match="no ground-truth track of Van"):
        score_predictions.fn(truth, {}, ["Van"])


def test_metrics_of_a_step_are_written_once_and_only_finite_ones(store: Store) -> None:
    recorded = store_metrics.fn(store, "r1", "step", {"a": 1.0, "b": float("nan"), "c": float("inf")})
    assert recorded == {"a": 1.0}
    store_metrics.fn(store, "r1", "step", {"a": 2.0})  # a retry or re-run: not recorded again
    assert [(m.name, m.value) for m in read_run_metrics(store, "r1")] == [("a", 1.0)]


def test_summaries_weight_the_mean_score_by_boxes() -> None:
    stats = [RunLabelStatistics("d", "a", 2, 10, 0.2, 8), RunLabelStatistics("d", "b", 1, 30, 0.6, 3)]
    assert summarize_statistics(stats) == pytest.approx(
        {"sequences": 2, "tracks": 3, "boxes": 40, "low_score_fraction": 11 / 40, "mean_score": 0.5}
    )
    assert "mean_score" not in summarize_statistics([RunLabelStatistics("d", "a", 1, 4, None, 0)])


def test_the_schedule_picks_sequences_no_completed_run_labelled_since_their_ingest(store: Store) -> None:
    params = {"model_id": "m"}
    record_run_start(store, "h1", "auto_label_new", params)
    assert sequences_to_label.fn(store, "h1", "auto_label_new") == {LABELLED: ["0000"], UNLABELLED: ["0001"]}
    store_tracks.fn(store, LABELLED, "0000", [], child_run_id("h1", LABELLED), "auto")
    record_run_status(store, "h1", "completed")
    record_run_start(store, "h2", "auto_label_new", params)
    assert sequences_to_label.fn(store, "h2", "auto_label_new") == {UNLABELLED: ["0001"]}
    assert sequences_to_label.fn(store, "h2", "auto_label_new", dataset=LABELLED) == {}
    record_run_start(store, "other", "auto_label_new", {"model_id": "n"})  # other parameters: its own history
    assert sequences_to_label.fn(store, "other", "auto_label_new") == {LABELLED: ["0000"], UNLABELLED: ["0001"]}


def test_run_targets_and_parameters() -> None:
    assert resolve_target(None, None, "kitti:0003") == ("kitti", ["0003"])
    assert resolve_target("kitti", ["0001"], None) == ("kitti", ["0001"])
    with pytest.raises(InputError, match="not both"):
        resolve_target("kitti", None, "kitti:0003")
    with pytest.raises(InputError, match="DATASET:SEQUENCE"):
        resolve_target(None, None, "kitti")
    assert recorded_parameters({"a": 1, "run_id": "x", "store_root": "/s"}) == {"a": 1}
    assert child_run_id("r1", "pretrain") == "r1.pretrain"
    # auto_label_kitti finds an adapted run's model and labels by these ids.
    assert semim_step_run_ids("k.semim") == {
        "pretrain": "k.semim.pretrain", "pseudo": "k.semim.pseudo", "mixed": "k.semim.mixed", "label": "k.semim.label",
    }  # fmt: skip


def test_artifacts_have_valid_keys_and_a_metrics_table() -> None:
    assert artifact_key("auto_label", "R.1_X") == "auto-label-r-1-x"
    assert markdown_report("T", {"success": 51.234}).splitlines()[:5] == [
        "# T", "", "| metric | value |", "|---|---:|", "| success | 51.23 |",
    ]  # fmt: skip


def test_task_runner_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    runner = build_task_runner(FlowSettings(task_runner="threads", max_workers=3))
    assert isinstance(runner, ThreadPoolTaskRunner) and runner._max_workers == 3

    from prefect_dask import DaskTaskRunner  # the test extra brings the cluster extra

    local = build_task_runner(FlowSettings(task_runner="dask"))
    assert isinstance(local, DaskTaskRunner) and local.address is None  # None: a local cluster on entry
    monkeypatch.setenv("AUTOLABEL_DASK_ADDRESS", "tcp://scheduler:8786")
    remote = build_task_runner(FlowSettings(task_runner="dask"))
    assert isinstance(remote, DaskTaskRunner) and remote.address == "tcp://scheduler:8786"
    monkeypatch.delenv("AUTOLABEL_DASK_ADDRESS")

    # A runner whose package is missing is a ConfigError naming the install (None in sys.modules: ImportError).
    monkeypatch.setitem(sys.modules, "prefect_dask", None)
    for kind in ("dask", "ray") if importlib.util.find_spec("prefect_ray") is None else ("dask",):
        with pytest.raises(ConfigError, match=f"AUTOLABEL_TASK_RUNNER={kind} needs .*pip install prefect-{kind}"):
            build_task_runner(FlowSettings(task_runner=kind))  # type: ignore[arg-type]


def test_only_io_errors_are_retried() -> None:
    class Failed:
        def __init__(self, error: Exception) -> None:
            self.error = error

        def result(self, raise_on_failure: bool = True) -> Exception:
            return self.error

    assert is_io_failure(None, None, Failed(TimeoutError("share")))
    assert not is_io_failure(None, None, Failed(InputError(None, "bad label file")))
    assert not is_io_failure(None, None, Failed(LookupError("no such model")))
