"""The ``auto_label`` flow: label the sequences of a stored dataset with a registered model.

    auto_label(dataset="kitti", model_id="R.mixed", keyframes=10)

Each object is followed from its init track: the sequence's ground truth, or the tracks of run
``init_run_id`` (e.g. a person's first boxes or keyframes). Without keyframes only each init
track's first box is used, followed over its labelled span (``to_end``: to the last frame);
with keyframes K, every K-th box of it and its last are kept and the frames between filled
(flows.tasks_track). ``labeller`` picks how objects are followed: "offline" (the default:
forward and backward registration passes with the model's proposals as one motion prior, fused
and smoothed), "registration" (the same without a network: no model is loaded at all) or
"online" (the model alone, frame by frame). Keyframe filling needs no model either, unless
``to_end`` follows the objects past their last keyframe. One task per sequence through the task
runner; each sequence's boxes are committed as ``source="auto"`` tracks of this run (with the
model id) as soon as its task ends. The API may name the model by a checkpoint path and one
sequence as ``sequence_id`` "DATASET:SEQUENCE" instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from prefect import flow

from autolabel.errors import InputError
from autolabel.refine.sequence_labeller import LABELLERS, Labeller
from flows.fan_out import map_sequences
from flows.pretrained import default_model
from flows.run_records import begin_run
from flows.tasks_report import Progress, publish_report
from flows.tasks_store import (
    dataset_sequences,
    require_model,
    run_statistics,
    sequences_written,
    store_metrics,
    store_tracks,
    summarize_statistics,
)
from flows.tasks_track import auto_label_sequence
from storage.sequence_id import parse_sequence_id


@dataclass(frozen=True)
class AutoLabels:
    """What an auto-labelling run wrote: its run id, dataset, sequences, model and totals."""

    run_id: str
    dataset: str
    sequences: tuple[str, ...]
    model_id: str | None
    metrics: dict[str, float]


def resolve_target(
    dataset: str | None, sequences: list[str] | None, sequence_id: str | None
) -> tuple[str, list[str] | None]:
    """(dataset, sequences or None for all) from either ``dataset`` (+ ``sequences``) or ``sequence_id``."""
    if sequence_id is not None:
        if dataset is not None or sequences:
            raise InputError(None, "give either sequence_id or dataset (and sequences), not both")
        try:
            name, sequence = parse_sequence_id(sequence_id)
        except ValueError as error:
            raise InputError(None, str(error)) from None
        return name, [sequence]
    if dataset is None:
        raise InputError(None, "name the data to label: dataset (and optionally sequences) or sequence_id")
    return dataset, sequences


@flow(name="auto_label")
def auto_label(
    dataset: str | None = None,
    model_id: str | None = None,
    checkpoint: str | None = None,
    sequences: list[str] | None = None,
    sequence_id: str | None = None,
    keyframes: int | None = None,
    to_end: bool = False,
    init_run_id: str | None = None,
    ensemble: bool = True,
    labeller: Labeller = "offline",
    run_id: str | None = None,
    store_root: str | None = None,
) -> AutoLabels:
    """Auto-label the sequences of ``dataset`` with registered model ``model_id`` (or a ``checkpoint``;
    neither: the shipped model, flows.pretrained.shipped_model)."""
    dataset, sequences = resolve_target(dataset, sequences, sequence_id)
    if model_id is not None and checkpoint is not None:
        raise InputError(None, "give at most one of model_id (a registered model) or checkpoint (a path); "
                         "neither: the shipped model")  # fmt: skip
    if keyframes is not None and keyframes < 1:
        raise InputError(None, f"keyframes must be >= 1, got {keyframes}")
    if labeller not in LABELLERS:
        raise InputError(None, f"labeller must be one of {', '.join(LABELLERS)}, got {labeller!r}")
    if labeller == "registration" and (model_id is not None or checkpoint is not None):
        raise InputError(None, "the registration labeller uses no model: give no model_id or checkpoint")
    # Keyframes filled by registration need no model unless a tracker continues past the last one.
    model_free = labeller == "registration" or (keyframes is not None and not to_end)
    if not model_free:  # before the run: a missing file records none
        model_id = default_model(model_id, checkpoint, store_root)
    run = begin_run("auto_label", run_id, store_root)
    if not run.completed:
        with run.recording():
            names = dataset_sequences(run.store, dataset, sequences)
            weights = require_model(run.store, model_id).checkpoint if model_id else None
            weights = Path(checkpoint) if checkpoint is not None else weights
            written = sequences_written(run.store, dataset, names, run.run_id)
            progress = Progress("auto_label", run.run_id, len(names), "auto-labelled")
            for name in written:
                progress.advance(f"{name} (committed by an earlier attempt)")
            common = dict(store=run.store, dataset=dataset, checkpoint=weights, init_run_id=init_run_id,
                          keyframes=keyframes, to_end=to_end, ensemble=ensemble, device=run.settings.device,
                          threads=run.settings.torch_threads, labeller=labeller)  # fmt: skip
            todo = {name: {**common, "sequence": name} for name in names if name not in written}
            for name, tracks in map_sequences(run.settings, auto_label_sequence, todo):
                store_tracks(run.store, dataset, name, tracks, run.run_id, "auto", model_id)
                progress.advance(f"{name}: {len(tracks)} tracks")
            statistics = run_statistics(run.store, run.run_id)
            if not statistics:
                raise InputError(None, f"no track to start from in {dataset} ({', '.join(names)}): "
                                 "the sequences hold no init boxes")  # fmt: skip
            metrics = store_metrics(run.store, run.run_id, "auto_label", summarize_statistics(statistics))
            rows = [vars(s) for s in statistics]
            title = f"Auto-labels of {dataset} by {model_id or checkpoint or 'registration'}"
            notes = [f"keyframes: every {keyframes}" if keyframes else "from each track's first box",
                     f"labeller: {labeller}"]  # fmt: skip
            publish_report("auto_label", run.run_id, title, metrics, rows, notes)
    statistics = run_statistics(run.store, run.run_id)
    labelled = tuple(s.sequence for s in statistics)
    return AutoLabels(run.run_id, dataset, labelled, model_id, summarize_statistics(statistics))
