"""`autolabel semim` and `autolabel auto-label` through the real typer app, under Prefect's harness."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from autolabel.data.kitti import read_calib, read_labels
from autolabel.train.checkpoint import load_checkpoint
from cli import build_app, semim_commands
from flows.auto_label import auto_label
from flows.auto_label_kitti import ADAPT_MIXED_EPOCHS
from storage.connection import connect
from storage.datasets import list_datasets
from storage.layout import Store
from storage.models import get_model
from storage.runs import read_run
from storage.tracks import read_tracks
from tests.flows.conftest import LABELLED, UNLABELLED, make_flow_store


@pytest.fixture(scope="module")
def store(prefect_harness: None, sim_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Store:
    return make_flow_store(tmp_path_factory.mktemp("cli"), sim_root)


@pytest.fixture(scope="module")
def cli(store: Store):
    """Run the CLI (with `semim` / `auto-label`) on ``args`` with --store; -> (exit code, stdout, stderr)."""
    # Load Prefect (the commands import it lazily) before the first invoke: it binds its console
    # log handler to the stderr of the moment, which must not be a CliRunner stream closed after.
    import prefect.main  # noqa: F401

    app = build_app()
    if not any(command.name == "semim" for command in app.registered_commands):
        semim_commands.register(app)
    runner = CliRunner()

    def run(*args: str | Path) -> tuple[int, str, str]:
        result = runner.invoke(app, [*map(str, args), "--store", str(store.root)])
        if result.exception is not None and not isinstance(result.exception, SystemExit):
            raise result.exception
        return result.exit_code, result.stdout, result.stderr

    return run


@pytest.fixture(scope="module")
def semim_model(cli, store: Store) -> str:
    # --pretrain: pre-train the tiny preset on "lab" (without it semim starts from the shipped model).
    code, out, err = cli("semim", "--labeled", LABELLED, "--unlabeled", UNLABELLED, "--preset", "tiny",
                         "--pretrain", "--run-id", "cli-semim")  # fmt: skip
    assert code == 0, err
    assert "model cli-semim.mixed (from cli-semim.pretrain)" in out and "pseudo_tracks" in out
    assert re.search(r"mixed_corrected_tracks 0(,|$)", out, re.M)  # nothing of "unl" was corrected yet
    return "cli-semim.mixed"


@pytest.mark.slow
def test_semim_trains_and_registers_the_mixed_model(semim_model: str, store: Store) -> None:
    model = get_model(store, semim_model)
    assert (model.parent, model.datasets) == ("cli-semim.pretrain", (LABELLED, UNLABELLED))
    record = read_run(store, "cli-semim")
    assert record is not None and (record.flow, record.status, record.parameters["preset"]) == (
        "semim", "completed", "tiny",
    )  # fmt: skip
    assert record.parameters["corrections"] is True  # --corrections is the default


def test_auto_label_a_stored_dataset_with_keyframes(cli, semim_model: str, store: Store) -> None:
    code, out, err = cli("auto-label", "--dataset", LABELLED, "--model", semim_model, "--keyframes", "2",
                         "--run-id", "cli-label")  # fmt: skip
    assert code == 0, err
    assert "run cli-label: auto-labelled 0000 of lab" in out
    conn = connect(store)
    gt = read_tracks(conn, LABELLED, "0000", source="ground_truth")
    labels = {t.track_id: t for t in read_tracks(conn, LABELLED, "0000", run_id="cli-label")}
    assert sorted(labels) == sorted(t.track_id for t in gt)
    for track in gt:
        label = labels[track.track_id]
        np.testing.assert_array_equal(label.frames, np.arange(track.frames[0], track.frames[-1] + 1))
        np.testing.assert_array_equal(label.boxes[np.searchsorted(label.frames, track.frames[::2])], track.boxes[::2])
        assert label.model_id == semim_model


def test_keyframes_and_the_registration_labeller_need_no_model(cli, store: Store) -> None:
    code, out, err = cli("auto-label", "--dataset", LABELLED, "--keyframes", "1", "--run-id", "cli-keys")
    assert code == 0, err
    conn = connect(store)
    gt = {t.track_id: t for t in read_tracks(conn, LABELLED, "0000", source="ground_truth")}
    keyed = read_tracks(conn, LABELLED, "0000", run_id="cli-keys")
    assert sorted(t.track_id for t in keyed) == sorted(gt)
    for label in keyed:  # every box is a keyframe: kept as labelled, and no model was used
        np.testing.assert_array_equal(label.boxes[np.searchsorted(label.frames, gt[label.track_id].frames)],
                                      gt[label.track_id].boxes)  # fmt: skip
        assert label.model_id is None
    code, out, err = cli("auto-label", "--dataset", LABELLED, "--labeller", "registration", "--run-id", "cli-reg")
    assert code == 0, err
    registered = read_tracks(conn, LABELLED, "0000", run_id="cli-reg")
    assert sorted(t.track_id for t in registered) == sorted(gt)
    assert all(t.model_id is None and t.scores[0] == 1.0 for t in registered)
    code, _, err = cli("auto-label", "--dataset", LABELLED, "--labeller", "registration", "--model", "m")
    assert code == 2 and "uses no model" in err


@pytest.mark.slow
def test_adapt_a_model_to_a_kitti_sequence_on_generated_simulated_data(
    cli, semim_model: str, store: Store, sim_root: Path, tmp_path: Path
) -> None:
    init = sim_root / "label_02" / "0001.txt"
    code, out, err = cli(
        "auto-label", "--data", sim_root, "--sequence", "0001", "--init", init, "--out", tmp_path / "pred",
        "--adapt", "--model", semim_model, "--preset", "tiny", "--sim-sequences", "1", "--sim-frames", "12",
        "--run-id", "cli-adapt",
    )  # fmt: skip
    assert code == 0, err
    calib = read_calib(sim_root / "calib" / "0001.txt")
    labels = {t.track_id: t for t in read_labels(tmp_path / "pred" / "0001.txt", calib)}
    init_tracks = read_labels(init, calib)
    assert sorted(labels) == sorted(t.track_id for t in init_tracks)
    for track in init_tracks:  # from the first box, over the labelled span (no --to-end)
        np.testing.assert_array_equal(labels[track.track_id].frames, np.arange(track.frames[0], track.frames[-1] + 1))
    adapted = get_model(store, "cli-adapt.semim.mixed")
    assert adapted.parent == semim_model  # started from --model: no pre-training
    assert adapted.datasets[0] == "sim-s0-1x12" and "sim-s0-1x12" in {d.name for d in list_datasets(connect(store))}
    assert read_run(store, "cli-adapt.semim.pretrain") is None
    # Adapted to the categories of the init labels (not only SEMIM's default, Cars).
    semim_config = load_checkpoint(adapted.checkpoint).meta.provenance["semim_config"]
    assert list(semim_config["categories"]) == sorted({t.category for t in init_tracks})
    assert semim_config["mixed_init"] == "parent" and semim_config["mixed_epochs"] == ADAPT_MIXED_EPOCHS
    # Model selection: the model it started from labelled the sequence too; the run record holds
    # both label-free scores and the choice, and the file holds the chosen run's labels.
    metrics = read_run(store, "cli-adapt").metrics
    assert 0 < metrics["starting_score"] <= 1 and 0 < metrics["adapted_score"] <= 1
    assert metrics["starting_boxes"] == metrics["adapted_boxes"] > 0
    took_adapted = metrics["adapted_score"] - metrics["starting_score"] > metrics["selection_margin"]
    assert metrics["selected_adapted"] == float(took_adapted)
    kept = ("cli-adapt.semim.label", adapted.model_id) if took_adapted else ("cli-adapt.start-label", semim_model)
    assert f"labels of run {kept[0]} (model {kept[1]})" in out
    choice = "adapted" if took_adapted else "starting"
    assert f"labelled by the {choice} model {kept[1]}: label-free score {metrics['adapted_score']:.3f} adapted" in out
    stored = {t.track_id: t for t in read_tracks(connect(store), result_dataset(out), "0001", run_id=kept[0])}
    for track_id, label in labels.items():  # the file holds the chosen run's boxes (KITTI text: 2 decimals)
        np.testing.assert_allclose(label.boxes[:, :3], stored[track_id].boxes[:, :3], atol=0.01)


@pytest.mark.slow
def test_adapt_to_the_end_scores_the_pseudo_labels_as_the_starting_models_labels(
    cli, semim_model: str, store: Store, sim_root: Path, tmp_path: Path
) -> None:
    init = sim_root / "label_02" / "0001.txt"
    code, out, err = cli(
        "auto-label", "--data", sim_root, "--sequence", "0001", "--init", init, "--out", tmp_path / "pred",
        "--adapt", "--to-end", "--model", semim_model, "--preset", "tiny", "--sim-sequences", "1",
        "--sim-frames", "12", "--run-id", "cli-adapt-end",
    )  # fmt: skip
    assert code == 0, err
    metrics = read_run(store, "cli-adapt-end").metrics
    # Offline-labeller pseudo labels of every object to the end: the sequence is not labelled again.
    assert metrics["starting_labels_reused"] == 1.0 and read_run(store, "cli-adapt-end.start-label") is None
    dataset, pseudo_run = result_dataset(out), "cli-adapt-end.semim.pseudo"
    conn = connect(store)
    pseudo = {t.track_id: t for t in read_tracks(conn, dataset, "0001", run_id=pseudo_run)}
    assert sorted(pseudo) == sorted(t.track_id for t in read_labels(init, read_calib(sim_root / "calib" / "0001.txt")))
    # The selection scored the pseudo tracks: every box but each track's given first one.
    assert metrics["starting_boxes"] == sum(len(t) - 1 for t in pseudo.values()) == metrics["adapted_boxes"]
    # What the reuse rests on: the starting model labelling the sequence again gives the pseudo labels.
    relabelled = auto_label(dataset, model_id=semim_model, sequences=["0001"], to_end=True,
                            init_run_id="cli-adapt-end.init", run_id="relabel-end",
                            store_root=str(store.root))  # fmt: skip
    assert relabelled.metrics["boxes"] == sum(len(t) for t in pseudo.values())
    for label in read_tracks(conn, dataset, "0001", run_id="relabel-end"):
        np.testing.assert_array_equal(label.frames, pseudo[label.track_id].frames)
        np.testing.assert_allclose(label.boxes, pseudo[label.track_id].boxes, atol=1e-4)
        np.testing.assert_allclose(label.scores, pseudo[label.track_id].scores, atol=1e-4)
    if metrics["selected_adapted"] == 0.0:  # the file and the line name the pseudo-labelling run
        assert f"labels of run {pseudo_run} (model {semim_model})" in out


def result_dataset(out: str) -> str:
    """The dataset the `auto-label --data` output names ("..., dataset NAME")."""
    return out.split("dataset ", 1)[1].split()[0]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("auto-label",), "give --dataset NAME"),
        (("auto-label", "--data", "/nowhere", "--sequence", "0000"), "--data needs --sequence, --init and --out"),
        (("auto-label", "--dataset", "absent", "--model", "m"), "holds no ingested sequence"),
        (("auto-label", "--dataset", LABELLED, "--model", "not-registered"), "no model 'not-registered'"),
        (("semim", "--labeled", "absent", "--unlabeled", UNLABELLED, "--preset", "tiny"), "holds no ingested"),
    ],
)
def test_bad_input_exits_2_with_the_reason(cli, args: tuple[str, ...], message: str) -> None:
    code, _, err = cli(*args)
    assert code == 2 and message in err


def test_reusing_a_run_id_for_other_parameters_exits_2(cli, semim_model: str) -> None:
    code, _, err = cli("auto-label", "--dataset", LABELLED, "--model", semim_model, "--run-id", "cli-label")
    assert code == 2 and "run id 'cli-label' was started as auto_label with parameters" in err
