"""auto_label, evaluate, the scheduled auto_label_new and auto_label_kitti, under Prefect's harness.

The model is an untrained tiny network: these tests check what is labelled, kept and recorded,
not how well (that is the tracker's and SEMIM's tests' business).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from prefect.exceptions import ParameterTypeError

from autolabel.baselines import IcpTracker, ZeroMotionTracker
from autolabel.data.kitti import read_calib, read_labels, write_labels
from autolabel.data.types import LabelledSequence
from autolabel.errors import InputError
from autolabel.iou import center_distance, iou_3d
from autolabel.metrics import precision, success
from autolabel.refine.keyframes import keyframe_track, select_keyframes
from autolabel.refine.offline_labeller import label_offline
from autolabel.semi.config import semim_config
from autolabel.tracking import TrackingConfig, request_from_first_box
from autolabel.tracking import track as track_all
from flows.auto_label import auto_label
from flows.auto_label_kitti import ADAPT_MIXED_EPOCHS, ADAPT_STEPS_PER_EPOCH, auto_label_kitti, fine_tuning
from flows.auto_label_schedule import auto_label_new
from flows.evaluate import evaluate
from flows.tasks_track import model_free_labeller, score_predictions
from storage.connection import connect
from storage.frames import read_sequence
from storage.ingest import ingest_kitti
from storage.layout import Store
from storage.runs import read_run
from storage.tracks import read_tracks, write_tracks
from tests.flows.conftest import LABELLED, UNLABELLED, make_flow_store, register_untrained_model, store_listing

MODEL = "m0"


@pytest.fixture(scope="module")
def store(prefect_harness: None, sim_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Store:
    store = make_flow_store(tmp_path_factory.mktemp("auto"), sim_root)
    register_untrained_model(store, MODEL)
    return store


def truth(store: Store, dataset: str = LABELLED, sequence: str = "0000") -> list:
    return read_tracks(connect(store), dataset, sequence, source="ground_truth")


def test_each_object_is_followed_from_its_first_box_over_its_labelled_span(store: Store) -> None:
    result = auto_label(LABELLED, model_id=MODEL, run_id="al-first", store_root=str(store.root))
    gt = truth(store)
    labels = read_tracks(connect(store), LABELLED, "0000", run_id="al-first")
    assert [t.track_id for t in labels] == [t.track_id for t in gt]
    for label, track in zip(labels, gt, strict=True):
        np.testing.assert_array_equal(label.frames, np.arange(track.frames[0], track.frames[-1] + 1))
        np.testing.assert_allclose(label.boxes[0], track.boxes[0])
        assert (label.source, label.model_id, label.category) == ("auto", MODEL, track.category)
        assert label.scores is not None and label.scores[0] == 1.0
    assert (result.dataset, result.sequences, result.model_id) == (LABELLED, ("0000",), MODEL)
    assert result.metrics["tracks"] == len(gt) and result.metrics["boxes"] == sum(len(t) for t in labels)
    record = read_run(store, "al-first")
    assert record is not None and (record.flow, record.status) == ("auto_label", "completed")
    assert record.metrics == result.metrics


def test_keyframes_are_kept_exactly_and_every_frame_between_is_filled_to_the_end(store: Store) -> None:
    auto_label(LABELLED, model_id=MODEL, keyframes=4, to_end=True, run_id="al-key", store_root=str(store.root))
    last_frame = 11  # 12 simulated sweeps
    labels = {t.track_id: t for t in read_tracks(connect(store), LABELLED, "0000", run_id="al-key")}
    for track in truth(store):
        label = labels[track.track_id]
        keep = select_keyframes(track, 4)
        np.testing.assert_array_equal(label.frames, np.arange(track.frames[0], last_frame + 1))
        positions = np.searchsorted(label.frames, track.frames[keep])
        np.testing.assert_array_equal(label.boxes[positions], track.boxes[keep])  # exactly the labelled boxes
        np.testing.assert_array_equal(np.flatnonzero(label.extras["keyframe"]), positions)
        assert np.all(label.scores[positions] == 1.0)


def test_a_checkpoint_and_a_sequence_id_work_too_and_a_rerun_adds_nothing(store: Store) -> None:
    checkpoint = str(store.root / "models" / f"model={MODEL}" / "checkpoint.pt")
    first = auto_label(sequence_id=f"{UNLABELLED}:0001", checkpoint=checkpoint, run_id="al-ckpt",
                       store_root=str(store.root))  # fmt: skip
    assert (first.dataset, first.sequences, first.model_id) == (UNLABELLED, ("0001",), None)
    before = store_listing(store)
    again = auto_label(sequence_id=f"{UNLABELLED}:0001", checkpoint=checkpoint, run_id="al-ckpt",
                       store_root=str(store.root))  # fmt: skip
    assert again == first and store_listing(store) == before


def test_bad_requests_fail_with_input_errors_and_a_started_run_is_recorded_failed(store: Store) -> None:
    root = str(store.root)
    with pytest.raises(InputError, match="at most one of model_id"):  # neither: the shipped model
        auto_label(LABELLED, model_id=MODEL, checkpoint="m.pt", run_id="al-bad-0", store_root=root)
    assert read_run(store, "al-bad-0") is None  # refused before it started
    with pytest.raises(InputError, match="no model 'nope'"):
        auto_label(LABELLED, model_id="nope", run_id="al-bad-1", store_root=root)
    failed = read_run(store, "al-bad-1")
    assert failed is not None and failed.status == "failed" and "nope" in (failed.message or "")
    with pytest.raises(InputError, match="holds no ingested sequence"):
        auto_label("absent", model_id=MODEL, store_root=root)


@pytest.mark.slow
def test_evaluating_stored_ground_truth_scores_100_and_a_model_scores_every_track(store: Store) -> None:
    gt = truth(store)
    write_tracks(store, LABELLED, "0000", gt, "gt-copy", source="human_reviewed")
    perfect = evaluate(LABELLED, predictions_run_id="gt-copy", run_id="ev-gt", store_root=str(store.root))
    # Centre errors are 0; IoUs are 1 up to float rounding, which can miss only the last threshold (1.0).
    assert perfect.metrics["precision"] == pytest.approx(100.0) and perfect.metrics["success"] >= 97.5
    assert perfect.metrics["tracks"] == len(gt) and perfect.metrics["frames"] == sum(len(t) for t in gt)
    assert perfect.metrics["precision_Car"] == pytest.approx(100.0) and perfect.metrics["success_Car"] >= 97.5
    scored = evaluate(LABELLED, model_id=MODEL, category="Car", run_id="ev-model", store_root=str(store.root))
    cars = [t for t in gt if t.category == "Car"]
    assert scored.metrics["tracks"] == len(cars)
    assert set(scored.metrics) == {"success", "precision", "frames", "tracks", "success_Car", "precision_Car"}

    # The reference, computed another way: the same model's labels stored by auto_label, matched
    # to the ground truth by track id and frame by hand, every Car frame pooled.
    auto_label(LABELLED, model_id=MODEL, run_id="ev-reference", store_root=str(store.root))
    labels = {t.track_id: t for t in read_tracks(connect(store), LABELLED, "0000", run_id="ev-reference")}
    ious, errors = [], []
    for track in cars:
        label = labels[track.track_id]
        at = np.searchsorted(label.frames, track.frames)
        np.testing.assert_array_equal(label.frames[at], track.frames)
        ious.append(iou_3d(label.boxes[at], track.boxes))
        errors.append(center_distance(label.boxes[at], track.boxes))
    assert scored.metrics["frames"] == sum(len(t) for t in cars)
    assert scored.metrics["success"] == pytest.approx(success(np.concatenate(ious)))
    assert scored.metrics["precision"] == pytest.approx(precision(np.concatenate(errors)))
    assert scored.metrics["success"] < perfect.metrics["success"] - 10  # an untrained model is far from the truth
    record = read_run(store, "ev-model")
    assert record is not None and record.metrics == scored.metrics


def test_model_free_labellers_are_evaluated_as_the_library_tracks_and_scores_them(store: Store) -> None:
    """The demo's zero-motion / ICP / registration rows: the flow's figure is the library's own.

    Cars only and no 3-frame ensembling, because ICP registers every box one by one (it is slow).
    """
    gt = [t for t in truth(store) if t.category == "Car"]
    sequence = read_sequence(store, LABELLED, "0000")
    requests = [request_from_first_box(sequence, t, False) for t in gt]
    pairwise = TrackingConfig(ensemble_frames=2)
    direct = {
        "icp": track_all(requests, IcpTracker(), pairwise, progress=False),
        "zero-motion": track_all(requests, ZeroMotionTracker(), pairwise, progress=False),
        "registration": label_offline(requests, None),
    }
    scores = {}
    for name, tracks in direct.items():
        flowed = evaluate(LABELLED, model_free=name, category="Car", ensemble=False, run_id=f"ev-{name}",
                          store_root=str(store.root))  # fmt: skip
        expected = score_predictions.fn([LabelledSequence(sequence, gt)], {"0000": tracks}, ["Car"])
        assert flowed.metrics["success"] == pytest.approx(expected["mean"]["success"])
        assert flowed.metrics["precision"] == pytest.approx(expected["mean"]["precision"])
        assert flowed.metrics["tracks"] == len(gt)
        scores[name] = flowed.metrics["success"]
    # Simulated objects move: holding the first box still is the worst of the three.
    assert scores["zero-motion"] < min(scores["icp"], scores["registration"])
    with pytest.raises(InputError, match="give exactly one of"):
        evaluate(LABELLED, model_id=MODEL, model_free="icp", store_root=str(store.root))
    with pytest.raises(ParameterTypeError, match="model_free: Input should be 'zero-motion', 'icp' or"):
        evaluate(LABELLED, model_free="ransac", store_root=str(store.root))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="unknown model-free labeller 'ransac'"):
        model_free_labeller("ransac")  # type: ignore[arg-type]


@pytest.mark.slow
def test_the_schedule_labels_each_ingest_once(store: Store, sim_root: Path) -> None:
    root = str(store.root)
    first = auto_label_new(model_id=MODEL, run_id="hourly-1", store_root=root)
    assert first.runs == {LABELLED: "hourly-1.lab", UNLABELLED: "hourly-1.unl"}
    assert first.metrics["sequences"] == 2
    second = auto_label_new(model_id=MODEL, run_id="hourly-2", store_root=root)
    assert second.runs == {} and second.metrics["sequences"] == 0
    ingest_kitti(store, sim_root, "later", sequences=["0001"], progress=False)
    third = auto_label_new(model_id=MODEL, run_id="hourly-3", store_root=root)
    assert third.runs == {"later": "hourly-3.later"}
    labels = read_tracks(connect(store), "later", "0001", run_id="hourly-3.later")
    assert [t.track_id for t in labels] == [t.track_id for t in truth(store, "later", "0001")]


def test_kitti_files_in_and_out_with_a_keyframes_only_label_file(store: Store, sim_root: Path, tmp_path: Path) -> None:
    calib = read_calib(sim_root / "calib" / "0001.txt")
    gt = read_labels(sim_root / "label_02" / "0001.txt", calib)
    init = tmp_path / "keyframes.txt"
    write_labels(init, [keyframe_track(t, 3) for t in gt], calib)
    keyframes = read_labels(init, calib)  # as the flow reads them (the text has 6 decimals)
    result = auto_label_kitti(str(sim_root), "0001", str(init), str(tmp_path / "pred"), keyframes=1,
                              model_id=MODEL, run_id="kitti-1", store_root=str(store.root))  # fmt: skip
    assert result.path == tmp_path / "pred" / "0001.txt" and result.label_run_id == "kitti-1.label"
    assert result.starting_run_id is None and result.selection is None  # no --adapt: no starting labels
    predicted = {t.track_id: t for t in read_labels(result.path, calib)}
    assert sorted(predicted) == sorted(t.track_id for t in keyframes)
    for key in keyframes:
        label = predicted[key.track_id]
        np.testing.assert_array_equal(label.frames, np.arange(key.frames[0], key.frames[-1] + 1))
        positions = np.searchsorted(label.frames, key.frames)
        np.testing.assert_allclose(label.boxes[positions], key.boxes, atol=1e-5)
    assert result.metrics["tracks"] == len(keyframes)
    stored_init = read_tracks(connect(store), result.dataset, "0001", run_id="kitti-1.init")
    assert {t.source for t in stored_init} == {"human_reviewed"} and len(stored_init) == len(keyframes)


def test_a_first_boxes_init_file_is_followed_to_the_sequence_end(store: Store, sim_root: Path, tmp_path: Path) -> None:
    """Issue 13: an init file of one box per track, without to_end, used to label nowhere."""
    calib = read_calib(sim_root / "calib" / "0001.txt")
    gt = read_labels(sim_root / "label_02" / "0001.txt", calib)
    init = tmp_path / "first-boxes.txt"
    write_labels(init, [replace(t, frames=t.frames[:1], boxes=t.boxes[:1], scores=None) for t in gt], calib)
    result = auto_label_kitti(str(sim_root), "0001", str(init), str(tmp_path / "pred"), labeller="registration",
                              run_id="kitti-first", store_root=str(store.root))  # fmt: skip
    predicted = {t.track_id: t for t in read_labels(result.path, calib)}
    assert sorted(predicted) == sorted(t.track_id for t in gt)
    for track in gt:
        np.testing.assert_array_equal(predicted[track.track_id].frames, np.arange(track.frames[0], 12))


def test_adapt_fine_tunes_for_a_bounded_number_of_steps_and_a_given_config_wins() -> None:
    tuned = fine_tuning("cpu", {"categories": ["Car"], "mode": "offline"})
    assert tuned["mixed_init"] == "parent" and tuned["mixed_epochs"] == ADAPT_MIXED_EPOCHS
    assert tuned["train"] == {"max_steps_per_epoch": ADAPT_STEPS_PER_EPOCH} and tuned["categories"] == ["Car"]
    assert semim_config("cpu", tuned).mixed_config().max_steps_per_epoch == ADAPT_STEPS_PER_EPOCH
    assert fine_tuning("tiny", {})["train"] == {"max_steps_per_epoch": 2}  # the preset's smaller limit stays
    given = fine_tuning("cpu", {"mixed_epochs": 2, "mixed_init": "scratch", "train": {"lr": 1e-4}})
    assert given["mixed_epochs"] == 2 and given["mixed_init"] == "scratch"
    assert given["train"] == {"lr": 1e-4, "max_steps_per_epoch": ADAPT_STEPS_PER_EPOCH}
    assert fine_tuning("cpu", {"train": {"max_steps_per_epoch": 500}})["train"] == {"max_steps_per_epoch": 500}
