"""The semim flow (pretrain -> pseudo_label -> mixed_train) with the tiny preset under Prefect's harness."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from autolabel.train.checkpoint import load_checkpoint
from flows.semim import SemimRun, pretrain, semim
from storage.connection import connect
from storage.corrections import write_correction
from storage.layout import Store
from storage.models import get_model, list_models, model_lineage
from storage.runs import list_runs, read_run
from storage.tracks import read_tracks
from tests.flows.conftest import LABELLED, UNLABELLED, make_flow_store, store_listing

RUN = "semim-1"


@pytest.fixture(scope="module")
def semim_run(
    prefect_harness: None, sim_root: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Store, SemimRun]:
    store = make_flow_store(tmp_path_factory.mktemp("semim"), sim_root)
    return store, semim(LABELLED, UNLABELLED, preset="tiny", run_id=RUN, store_root=str(store.root))


def test_semim_registers_the_pretrained_and_the_mixed_model_with_their_lineage(
    semim_run: tuple[Store, SemimRun],
) -> None:
    store, result = semim_run
    assert (result.pretrained_model, result.pseudo_run_id, result.model_id, result.label_run_id) == (
        f"{RUN}.pretrain", f"{RUN}.pseudo", f"{RUN}.mixed", None,
    )  # fmt: skip
    pre, mixed = get_model(store, f"{RUN}.pretrain"), get_model(store, f"{RUN}.mixed")
    assert (pre.parent, pre.datasets, pre.run_id) == (None, (LABELLED,), f"{RUN}.pretrain")
    assert (mixed.parent, mixed.datasets, mixed.run_id) == (pre.model_id, (LABELLED, UNLABELLED), f"{RUN}.mixed")
    assert [m.model_id for m in model_lineage(store, mixed.model_id)] == [mixed.model_id, pre.model_id]
    for model in (pre, mixed):
        assert model.checkpoint.is_file() and model.checkpoint.is_relative_to(store.root)
        assert load_checkpoint(model.checkpoint).meta.epoch == 1  # the tiny preset: one epoch per stage
        assert model.config["model"]["points_per_frame"] == 64 and model.config["mode"] == "semi"
        assert math.isfinite(model.metrics["loss"]) and model.metrics["loss"] > 0


def test_pseudo_labels_follow_every_car_of_the_unlabelled_set_from_its_first_box(
    semim_run: tuple[Store, SemimRun],
) -> None:
    store, _ = semim_run
    conn = connect(store)
    cars = [t for t in read_tracks(conn, UNLABELLED, "0001", source="ground_truth") if t.category == "Car"]
    pseudo = read_tracks(conn, UNLABELLED, "0001", source="pseudo", run_id=f"{RUN}.pseudo")
    assert cars and [t.track_id for t in pseudo] == [t.track_id for t in cars]
    for label, truth in zip(pseudo, cars, strict=True):
        np.testing.assert_array_equal(label.frames, truth.frames)  # over the first box's labelled span
        np.testing.assert_allclose(label.boxes[0], truth.boxes[0])
        assert label.scores is not None and label.scores[0] == 1.0 and np.all((label.scores >= 0) & (label.scores <= 1))
        assert label.model_id == f"{RUN}.pretrain"
    provenance = conn.execute(
        "SELECT DISTINCT source, round, model_id FROM boxes WHERE unit = ?", [f"run-{RUN}.pseudo"]
    ).fetchall()
    assert provenance == [("pseudo", 1, f"{RUN}.pretrain")]
    assert read_tracks(conn, LABELLED, "0000", source="pseudo") == []  # the labelled set is not pseudo-labelled


def test_every_step_is_a_completed_run_with_its_parameters_and_metrics(semim_run: tuple[Store, SemimRun]) -> None:
    store, result = semim_run
    runs = {r.run_id: r for r in list_runs(store)}
    assert {r: runs[r].flow for r in runs} == {
        RUN: "semim", f"{RUN}.pretrain": "pretrain", f"{RUN}.pseudo": "pseudo_label", f"{RUN}.mixed": "mixed_train",
    }  # fmt: skip
    for run in runs.values():
        assert run.status == "completed" and run.started_at is not None
        assert run.finished_at is not None and run.finished_at >= run.started_at >= run.created_at
    assert (runs[RUN].parameters["labelled"], runs[RUN].parameters["preset"]) == (LABELLED, "tiny")
    assert "run_id" not in runs[RUN].parameters and "store_root" not in runs[RUN].parameters
    conn = connect(store)
    n_cars = len([t for t in read_tracks(conn, UNLABELLED, "0001", source="ground_truth") if t.category == "Car"])
    n_boxes = sum(len(t) for t in read_tracks(conn, UNLABELLED, "0001", run_id=f"{RUN}.pseudo"))
    assert runs[f"{RUN}.pseudo"].metrics["tracks"] == n_cars and runs[f"{RUN}.pseudo"].metrics["boxes"] == n_boxes
    assert runs[RUN].metrics == result.metrics
    assert result.metrics["pseudo_tracks"] == n_cars
    assert result.metrics["mixed_loss"] == get_model(store, result.model_id).metrics["loss"]


def test_rerunning_a_completed_run_id_writes_nothing(semim_run: tuple[Store, SemimRun]) -> None:
    store, result = semim_run
    before = store_listing(store)
    again = semim(LABELLED, UNLABELLED, preset="tiny", run_id=RUN, store_root=str(store.root))
    assert again == result
    assert store_listing(store) == before


def test_a_run_resumed_after_its_pretraining_step_reuses_that_step(semim_run: tuple[Store, SemimRun]) -> None:
    """As after a run killed once pre-training finished: re-running does the rest, duplicates nothing."""
    store, _ = semim_run
    root = str(store.root)
    assert pretrain(LABELLED, preset="tiny", run_id="semim-2.pretrain", store_root=root) == "semim-2.pretrain"
    first = get_model(store, "semim-2.pretrain")
    result = semim(LABELLED, UNLABELLED, preset="tiny", run_id="semim-2", store_root=root)
    assert get_model(store, "semim-2.pretrain") == first  # registered once, by the first attempt
    assert [m.model_id for m in list_models(store) if m.model_id.startswith("semim-2")] == [
        "semim-2.pretrain", "semim-2.mixed",
    ]  # fmt: skip
    assert result.pretrained_model == "semim-2.pretrain" and get_model(store, result.model_id).parent == first.model_id
    pretrain_run = read_run(store, "semim-2.pretrain")
    assert pretrain_run is not None and pretrain_run.status == "completed"


def test_a_review_round_trains_on_the_corrected_tracks_of_the_unlabelled_set(semim_run: tuple[Store, SemimRun]) -> None:
    """Round 2 after a person reviewed one pseudo-labelled car's every box: that track is labelled data
    now, and the object's own pseudo track of round 2 leaves the pseudo set."""
    store, result = semim_run
    root, conn = str(store.root), connect(store)
    pseudo = read_tracks(conn, UNLABELLED, "0001", source="pseudo", run_id=result.pseudo_run_id)[0]
    truth = next(t for t in read_tracks(conn, UNLABELLED, "0001", source="ground_truth")
                 if t.track_id == pseudo.track_id)  # fmt: skip
    write_correction(store, UNLABELLED, "0001", pseudo, f"run-{result.pseudo_run_id}", truth.frames, truth.boxes,
                     reviewer="test")  # fmt: skip
    rounds = {
        flag: semim(LABELLED, UNLABELLED, preset="tiny", pretrained_model=result.model_id, corrections=flag,
                    run_id=f"review-{flag}", store_root=root)  # fmt: skip
        for flag in (True, False)
    }
    assert rounds[True].metrics["mixed_corrected_tracks"] == 1 and rounds[False].metrics["mixed_corrected_tracks"] == 0
    assert rounds[True].metrics["mixed_reviewed_boxes"] == len(truth)
    provenance = {flag: load_checkpoint(get_model(store, r.model_id).checkpoint).meta.provenance
                  for flag, r in rounds.items()}  # fmt: skip
    summaries = {flag: p["labelled"] for flag, p in provenance.items()}
    assert summaries[True]["sequences"] == ["0000", "0001"] and summaries[False]["sequences"] == ["0000"]
    assert summaries[True]["pairs"] > summaries[False]["pairs"]
    assert provenance[True]["pseudo"]["pairs"] < provenance[False]["pseudo"]["pairs"]
