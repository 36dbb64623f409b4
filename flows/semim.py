"""SEMIM as Prefect flows: ``pretrain``, ``pseudo_label``, ``mixed_train``, and ``semim`` (the three
in order, as subflows).

    semim(labelled="kitti", unlabelled="waymo", preset="cpu")

Data comes from the store: the labelled dataset's ground truth trains, and so do the corrected tracks
of the unlabelled dataset (storage.corrections, saved by the review page); the unlabelled dataset
gives only the first box of each track (its ground truth's, or run ``init_run_id``'s). Models go
to the models table (checkpoint in ``models/model=<id>/``), pseudo labels to the unlabelled
sequences as ``source="pseudo"`` tracks of the pseudo-labelling run, round 1. A run with id R
runs its steps as R.pretrain, R.pseudo and R.mixed (models R.pretrain and R.mixed), so re-running
R re-runs nothing that finished and adds nothing to the store. With config mode "offline" the
final model then labels the unlabelled sequences (auto_label, run R.label): offline auto-labelling.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from prefect import flow

from autolabel.config import config_to_dict
from autolabel.errors import InputError
from autolabel.semi.config import SemimPreset, semim_config
from autolabel.semi.pipeline import mixed_network
from autolabel.semi.reviewed_labels import apply_corrections
from flows.auto_label import auto_label
from flows.fan_out import map_sequences
from flows.run_records import begin_run, child_run_id
from flows.tasks_report import Progress, publish_report
from flows.tasks_store import (
    dataset_sequences,
    find_model,
    read_labelled,
    read_reviewed,
    require_model,
    run_metrics,
    run_statistics,
    sequences_written,
    store_metrics,
    store_model,
    store_tracks,
    summarize_statistics,
)
from flows.tasks_train import mixed_train_model, pretrain_model, pseudo_label_sequence
from storage.models import ModelRecord, model_checkpoint_path


@dataclass(frozen=True)
class PseudoLabels:
    """What a pseudo-labelling run wrote: its run id, the model, and totals (sequences, tracks, boxes...)."""

    run_id: str
    model_id: str
    metrics: dict[str, float]


@dataclass(frozen=True)
class SemimRun:
    """A SEMIM run's results: the models it made, its pseudo-labelling run and (offline) labelling run."""

    run_id: str
    pretrained_model: str
    pseudo_run_id: str
    model_id: str
    label_run_id: str | None
    metrics: dict[str, float]


def _own_model(model: ModelRecord, run_id: str) -> ModelRecord:
    if model.run_id != run_id:
        raise InputError(None, f"model id {model.model_id!r} is already registered by run {model.run_id!r}")
    return model


@flow(name="pretrain")
def pretrain(
    labelled: str,
    preset: SemimPreset = "cpu",
    config: dict[str, Any] | None = None,
    sequences: list[str] | None = None,
    model_id: str | None = None,
    run_id: str | None = None,
    store_root: str | None = None,
) -> str:
    """Pre-train M²-Track on the ground truth of dataset ``labelled``; returns the registered model id."""
    run = begin_run("pretrain", run_id, store_root)
    model_id = model_id or run.run_id
    if run.completed:
        return model_id
    with run.recording():
        model = find_model(run.store, model_id)
        if model is None:
            semim = semim_config(preset, config)
            names = dataset_sequences(run.store, labelled, sequences)
            data = read_labelled(run.store, labelled, names)
            out = model_checkpoint_path(run.store, model_id)
            checkpoint, metrics = pretrain_model(data, semim, out, run.settings.progress)
            model = store_model(
                run.store, model_id, checkpoint, config_to_dict(semim), None, [labelled], metrics, run.run_id
            )
        _own_model(model, run.run_id)
        store_metrics(run.store, run.run_id, "pretrain", model.metrics)
        publish_report("pretrain", run.run_id, f"Pre-trained model {model_id} on {labelled}", model.metrics)
    return model_id


@flow(name="pseudo_label")
def pseudo_label(
    unlabelled: str,
    model_id: str,
    preset: SemimPreset = "cpu",
    config: dict[str, Any] | None = None,
    sequences: list[str] | None = None,
    init_run_id: str | None = None,
    to_end: bool = False,
    round: int = 1,
    run_id: str | None = None,
    store_root: str | None = None,
) -> PseudoLabels:
    """Follow every first box of dataset ``unlabelled`` by the config's ``pseudo_labeller``
    (default: the offline labeller with model ``model_id`` as its motion prior): pseudo labels.

    One task per sequence through the task runner (AUTOLABEL_TASK_RUNNER); each sequence's
    tracks are committed as soon as its task ends, so a re-run only labels the rest.
    to_end: follow each object to the sequence's last frame, not over its init track's span.
    """
    run = begin_run("pseudo_label", run_id, store_root)
    if not run.completed:
        with run.recording():
            semim = semim_config(preset, config)
            model = require_model(run.store, model_id)
            names = dataset_sequences(run.store, unlabelled, sequences)
            written = sequences_written(run.store, unlabelled, names, run.run_id)
            progress = Progress("pseudo_label", run.run_id, len(names), "pseudo-labelled")
            for name in written:
                progress.advance(f"{name} (committed by an earlier attempt)")
            common = dict(store=run.store, dataset=unlabelled, checkpoint=model.checkpoint, config=semim,
                          model_id=model_id, init_run_id=init_run_id, to_end=to_end, device=run.settings.device,
                          threads=run.settings.torch_threads)  # fmt: skip
            todo = {name: {**common, "sequence": name} for name in names if name not in written}
            for name, tracks in map_sequences(run.settings, pseudo_label_sequence, todo):
                store_tracks(run.store, unlabelled, name, tracks, run.run_id, "pseudo", model_id, round)
                progress.advance(name)
            statistics = run_statistics(run.store, run.run_id)
            if not statistics:
                raise InputError(None, f"no first box of {', '.join(semim.categories)} to pseudo-label in "
                                 f"{unlabelled} ({', '.join(names)})")  # fmt: skip
            metrics = store_metrics(run.store, run.run_id, "pseudo_label", summarize_statistics(statistics), round)
            rows = [vars(s) for s in statistics]
            title = f"Pseudo labels of {unlabelled} by {model_id} ({semim.pseudo_labeller} labeller)"
            publish_report("pseudo_label", run.run_id, title, metrics, rows)
    return PseudoLabels(run.run_id, model_id, summarize_statistics(run_statistics(run.store, run.run_id)))


@flow(name="mixed_train")
def mixed_train(
    labelled: str,
    unlabelled: str,
    pseudo_run_id: str,
    parent_model: str,
    preset: SemimPreset = "cpu",
    config: dict[str, Any] | None = None,
    labelled_sequences: list[str] | None = None,
    unlabelled_sequences: list[str] | None = None,
    model_id: str | None = None,
    corrections: bool = True,
    run_id: str | None = None,
    store_root: str | None = None,
) -> str:
    """Train a new model from scratch (or fine-tune the parent: config ``mixed_init``) on
    ``labelled``'s ground truth and run ``pseudo_run_id``'s pseudo labels of ``unlabelled``
    (SEMIM's loss); returns the registered model id. corrections: the corrected tracks of
    ``unlabelled`` (the review page's saves) replace their objects' pseudo tracks: labelled data
    where a person reviewed every box, else pseudo tracks whose reviewed boxes are certain
    (autolabel.semi.reviewed_labels); the model's metrics count them (``corrected_tracks``,
    ``reviewed_boxes``)."""
    run = begin_run("mixed_train", run_id, store_root)
    model_id = model_id or run.run_id
    if run.completed:
        return model_id
    with run.recording():
        model = find_model(run.store, model_id)
        if model is None:
            parent = require_model(run.store, parent_model)
            # The record names the network trained: the parent's when fine-tuning it.
            semim = semim_config(preset, config)
            semim = replace(semim, model=mixed_network(semim, parent.checkpoint))
            data = read_labelled(run.store, labelled, dataset_sequences(run.store, labelled, labelled_sequences))
            names = dataset_sequences(run.store, unlabelled, unlabelled_sequences)
            pseudo = read_labelled(run.store, unlabelled, names, run_id=pseudo_run_id, source="pseudo")
            reviewed = apply_corrections(pseudo, read_reviewed(run.store, unlabelled, names) if corrections else [])
            out = model_checkpoint_path(run.store, model_id)
            checkpoint, metrics = mixed_train_model(data + reviewed.labelled, reviewed.pseudo, semim, out,
                                                    parent.checkpoint, run.settings.progress)  # fmt: skip
            metrics = {**metrics, "corrected_tracks": float(reviewed.corrected_tracks),
                       "reviewed_boxes": float(reviewed.reviewed_boxes)}  # fmt: skip
            model = store_model(run.store, model_id, checkpoint, config_to_dict(semim), parent_model,
                                [labelled, unlabelled], metrics, run.run_id)  # fmt: skip
        _own_model(model, run.run_id)
        store_metrics(run.store, run.run_id, "mixed_train", model.metrics)
        publish_report("mixed_train", run.run_id, f"SEMIM model {model_id} (from {parent_model})", model.metrics)
    return model_id


def _prefixed(prefix: str, metrics: dict[str, float], names: tuple[str, ...]) -> dict[str, float]:
    return {f"{prefix}_{name}": metrics[name] for name in names if name in metrics}


def semim_step_run_ids(run_id: str) -> dict[str, str]:
    """The run ids of semim run ``run_id``'s subflows by step ("pretrain", "pseudo", "mixed" and, in
    mode "offline", "label"); also the ids of the models "pretrain" and "mixed" register."""
    return {step: child_run_id(run_id, step) for step in ("pretrain", "pseudo", "mixed", "label")}


@flow(name="semim")
def semim(
    labelled: str,
    unlabelled: str,
    preset: SemimPreset = "cpu",
    config: dict[str, Any] | None = None,
    labelled_sequences: list[str] | None = None,
    unlabelled_sequences: list[str] | None = None,
    init_run_id: str | None = None,
    to_end: bool = False,
    pretrained_model: str | None = None,
    keyframes: int | None = None,
    label_to_end: bool = False,
    corrections: bool = True,
    run_id: str | None = None,
    store_root: str | None = None,
) -> SemimRun:
    """SEMIM: pre-train on ``labelled`` (unless ``pretrained_model`` names a registered model),
    pseudo-label ``unlabelled``, mixed-train a new model; config mode "offline" then labels
    ``unlabelled`` with it (keyframes / label_to_end as auto_label's keyframes / to_end).
    corrections: the mixed stage also trains on the corrected tracks of ``unlabelled`` (a review
    round); False leaves them out (a control)."""
    offline = semim_config(preset, config).mode == "offline"  # also checks the config before the run starts
    run = begin_run("semim", run_id, store_root)
    root = run.store.location
    steps = semim_step_run_ids(run.run_id)
    if not run.completed:
        with run.recording():
            parent = pretrained_model or pretrain(labelled, preset, config, labelled_sequences,
                                                  run_id=steps["pretrain"], store_root=root)  # fmt: skip
            pseudo = pseudo_label(unlabelled, parent, preset, config, unlabelled_sequences, init_run_id, to_end,
                                  run_id=steps["pseudo"], store_root=root)  # fmt: skip
            model_id = mixed_train(labelled, unlabelled, pseudo.run_id, parent, preset, config, labelled_sequences,
                                   unlabelled_sequences, corrections=corrections, run_id=steps["mixed"],
                                   store_root=root)  # fmt: skip
            metrics = {
                **_prefixed("pretrain", require_model(run.store, parent).metrics, ("loss",)),
                **_prefixed("pseudo", pseudo.metrics, ("sequences", "tracks", "boxes", "mean_score")),
                **_prefixed("mixed", require_model(run.store, model_id).metrics,
                            ("loss", "corrected_tracks", "reviewed_boxes")),
            }
            if offline:
                labels = auto_label(unlabelled, model_id=model_id, sequences=unlabelled_sequences,
                                    keyframes=keyframes, to_end=label_to_end, init_run_id=init_run_id,
                                    run_id=steps["label"], store_root=root)  # fmt: skip
                metrics.update(_prefixed("label", labels.metrics, ("tracks", "boxes", "mean_score")))
            metrics = store_metrics(run.store, run.run_id, "semim", metrics)
            notes = [f"pre-trained model: {parent}", f"pseudo labels: run {pseudo.run_id}", f"model: {model_id}"]
            publish_report("semim", run.run_id, f"SEMIM {labelled} + {unlabelled}", metrics, notes=notes)
    # The steps' ids follow from the run id, so a completed run answers from the store alone.
    final = require_model(run.store, steps["mixed"])
    return SemimRun(
        run_id=run.run_id,
        pretrained_model=final.parent or steps["pretrain"],
        pseudo_run_id=steps["pseudo"],
        model_id=final.model_id,
        label_run_id=steps["label"] if offline else None,
        metrics=run_metrics(run.store, run.run_id),
    )
