"""The ``auto_label_kitti`` flow: label one sequence of a KITTI-layout root from a label file.

    auto_label_kitti(data="kitti/training", sequence="0000", init="first_boxes.txt", out="pred",
                     model_id="R.mixed", keyframes=10)

1. The sequence is ingested into the store as dataset ``kitti-SEQ-<content hash>`` (the same
   content is ingested once, whatever the run), and the tracks of ``init`` (KITTI label_02
   lines) are stored as the human-reviewed tracks of run ``<run id>.init``.
2. Without ``adapt``: ``auto_label`` follows them with the model (``model_id`` or
   ``checkpoint``; neither: the shipped model, flows.pretrained): from each first box over
   its labelled span (``to_end``: to the last frame), or, with keyframes K, keeping every
   K-th labelled box and the last and filling between.
3. With ``adapt``: ``semim`` in offline mode first, the sequence as the unlabelled set (only the
   first box of each init track, followed to the sequence's end) and ``labelled`` (a stored
   dataset) or a simulated dataset as the labelled set, starting from model ``model_id`` (by
   default the shipped model; ``pretrain``: pre-trained on the labelled set); its final model
   then labels the sequence as in 2. With ``select`` (the default) the starting model labels it
   too (with ``to_end`` its labels are the pseudo labels already made: the offline labeller's, of
   every object, to the end; they are not made twice), both labellings are scored from the
   sequence alone (flows.tasks_select: forward/backward agreement, registration fit, box
   occupancy) and the adapted model's labels are kept only when they score more than the margin
   higher: adaptation must not make the labels worse. The run records both scores, the choice
   (``selected_adapted``) and whether the pseudo labels were scored (``starting_labels_reused``);
   ``selection`` says which model labelled the data and why.
   With ``keyframes`` there is no selection: the keyframe fills are model-free and keep no
   forward/backward agreement to score.
4. The labels are written to OUT/SEQ.txt (label_02 lines with a score column, atomically).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger, task

from autolabel.data.kitti import read_calib, read_labels, write_labels
from autolabel.data.types import CATEGORIES
from autolabel.errors import InputError
from autolabel.refine.model_selection import SelectionConfig, selection_from_metrics, selection_metrics
from autolabel.refine.sequence_labeller import Labeller
from autolabel.semi.config import SemimPreset, semim_config
from autolabel.sim.simulate import simulate_dataset
from flows.auto_label import auto_label
from flows.io_retries import IO_RETRIES
from flows.pretrained import default_model
from flows.run_records import begin_run, child_run_id
from flows.semim import semim, semim_step_run_ids
from flows.tasks_select import Candidate, chosen, score_label_runs, selection_line
from flows.tasks_store import read_init_tracks, run_metrics, store_metrics
from storage.ingest import ingest_kitti, kitti_fingerprint
from storage.layout import Store
from storage.tracks import write_tracks

SIMULATION_DONE = ".complete"
ADAPT_MIXED_EPOCHS = 6
"""Epochs of ``--adapt``'s mixed stage when it fine-tunes a model (``mixed_init="parent"``); the
paper's 30 epochs from scratch took 36 minutes alone on a 154-frame, 15-track sequence."""
ADAPT_STEPS_PER_EPOCH = 120
"""At most this many optimiser steps per fine-tuning epoch, so that ``--adapt``'s time does not grow
with the sequence. A 154-frame, 15-track sequence has 193 batches of pseudo pairs per epoch; with
the shipped cpu-wide model on 2 cores a step takes 0.87 s, so 6 full epochs alone would be 17
minutes. Capped, the whole run took 13.8 minutes (6 epochs of 102-107 s)."""


STARTING_LABELS_REUSED = "starting_labels_reused"
"""The run-record metric saying (1.0) that the starting model's labels scored by the selection are
SEMIM's pseudo labels: the offline labeller's, of every object, to the sequence's end, they are that
model's labels, and labelling again would repeat them (5-8 minutes of a 154-frame sequence)."""


def starting_candidate(model_id: str, run_id: str, reused: bool) -> Candidate:
    """The starting model's labelling of an --adapt run ``run_id``: its SEMIM pseudo labels when
    ``reused``, else the run's own "start-label" run."""
    pseudo_run = semim_step_run_ids(child_run_id(run_id, "semim"))["pseudo"]
    return Candidate(model_id, pseudo_run if reused else child_run_id(run_id, "start-label"))


def fine_tuning(preset: SemimPreset, overrides: dict[str, Any]) -> dict[str, Any]:
    """``overrides`` with --adapt's fine-tuning stage beneath them: what they set wins, and a
    preset's own smaller step limit (the tests' "tiny") is kept."""
    train = dict(overrides.get("train", {}))
    if "max_steps_per_epoch" not in train:
        limit = semim_config(preset, overrides).train.max_steps_per_epoch
        train["max_steps_per_epoch"] = min(ADAPT_STEPS_PER_EPOCH, limit or ADAPT_STEPS_PER_EPOCH)
    return {"mixed_init": "parent", "mixed_epochs": ADAPT_MIXED_EPOCHS, **overrides, "train": train}


@dataclass(frozen=True)
class KittiLabels:
    """A KITTI labelling run: the stored dataset, the run holding the labels, the file written."""

    run_id: str
    dataset: str
    label_run_id: str
    model_id: str | None
    path: Path
    metrics: dict[str, float]
    selection: str | None = None
    """With ``adapt``: which model labelled the data and why (flows.tasks_select.selection_line)."""
    starting_run_id: str | None = None
    """With ``adapt`` and a selection: the run holding the starting model's labels (its own, or SEMIM's
    pseudo labels); None when the starting model labelled nothing (``select`` off, or ``keyframes``)."""


def kitti_dataset_name(root: Path, sequence: str) -> str:
    """The store dataset of a KITTI sequence: named by its content, so the same data is one dataset."""
    return f"kitti-{sequence}-{kitti_fingerprint(root, sequence).removeprefix('kitti:')[:12]}"


@task(**IO_RETRIES)
def ingest_kitti_sequence(store: Store, root: Path, sequence: str, dataset: str) -> str:
    """Ingest ``sequence`` of ``root`` as ``dataset`` (nothing is added when it is there); -> its summary."""
    return ingest_kitti(store, root, dataset, sequences=[sequence], progress=False).describe()


@task(**IO_RETRIES)
def store_init_labels(
    store: Store, dataset: str, root: Path, sequence: str, init: Path, run_id: str
) -> tuple[str, ...]:
    """Store the tracks of label file ``init`` as run ``run_id``'s human-reviewed tracks; -> their categories."""
    tracks = read_labels(init, read_calib(root / "calib" / f"{sequence}.txt"))
    if not tracks:
        raise InputError(init, "no labelled box to start a track from")
    try:
        write_tracks(store, dataset, sequence, tracks, run_id, source="human_reviewed")
    except ValueError as error:
        raise InputError(init, str(error)) from error
    return tuple(sorted({t.category for t in tracks}))


@task(**IO_RETRIES)
def simulated_dataset(store: Store, work_dir: Path, sequences: int, frames: int, seed: int) -> str:
    """A simulated labelled dataset (written and ingested once per size and seed); -> its name."""
    name = f"sim-s{seed}-{sequences}x{frames}"
    root = work_dir / name
    if not (root / SIMULATION_DONE).is_file():
        simulate_dataset(root, sequences, frames, seed)  # deterministic: an interrupted one is rewritten
        (root / SIMULATION_DONE).touch()
    ingest_kitti(store, root, name, progress=False)
    return name


@task(**IO_RETRIES)
def export_labels(store: Store, dataset: str, sequence: str, run_id: str, calib: Path, out: Path) -> Path:
    """Write run ``run_id``'s tracks of the sequence to OUT/SEQ.txt as KITTI labels; -> the file."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{sequence}.txt"
    write_labels(path, read_init_tracks.fn(store, dataset, sequence, run_id), read_calib(calib))
    return path


@flow(name="auto_label_kitti")
def auto_label_kitti(
    data: str,
    sequence: str,
    init: str,
    out: str,
    adapt: bool = False,
    keyframes: int | None = None,
    to_end: bool = False,
    model_id: str | None = None,
    checkpoint: str | None = None,
    labelled: str | None = None,
    preset: SemimPreset = "cpu",
    config: dict[str, Any] | None = None,
    sim_sequences: int = 3,
    sim_frames: int = 60,
    seed: int = 0,
    pretrain: bool = False,
    labeller: Labeller = "offline",
    select: bool = True,
    run_id: str | None = None,
    store_root: str | None = None,
) -> KittiLabels:
    """Label sequence ``sequence`` of KITTI root ``data`` from label file ``init`` into ``out``/SEQ.txt."""
    root, init_path = Path(data), Path(init)
    if not (root / "velodyne" / sequence).is_dir():
        raise InputError(root / "velodyne" / sequence, "no sweeps for this sequence")
    if not init_path.is_file():
        raise InputError(init_path, "no such label file")
    if adapt and checkpoint is not None:
        raise InputError(None, "--adapt starts from a registered model (--model), not a checkpoint file")
    if model_id is not None and checkpoint is not None:
        raise InputError(None, "give at most one of a registered model (--model) or --checkpoint "
                         "(neither: the shipped model)")  # fmt: skip
    if pretrain and (not adapt or model_id is not None):
        raise InputError(None, "--pretrain goes with --adapt and without --model (it replaces the model to start from)")
    # The shipped model, unless a model or checkpoint is given (or none is needed); before the run records anything.
    if not pretrain and (adapt or labeller != "registration"):
        model_id = default_model(model_id, checkpoint, store_root)
    run = begin_run("auto_label_kitti", run_id, store_root)
    store_root = run.store.location
    dataset = kitti_dataset_name(root, sequence)
    init_run, semim_run = child_run_id(run.run_id, "init"), child_run_id(run.run_id, "semim")
    semim_steps = semim_step_run_ids(semim_run)  # its models and its labelling run, by step
    label_run = semim_steps["label"] if adapt else child_run_id(run.run_id, "label")
    final_model = semim_steps["mixed"] if adapt else model_id
    # --adapt: the model it started from labels the sequence too (the offline labeller's tracks are scored).
    selecting = adapt and select and keyframes is None
    adapted = Candidate(semim_steps["mixed"], semim_steps["label"])
    starting_model = model_id or semim_steps["pretrain"]
    if not run.completed:
        with run.recording():
            ingest_kitti_sequence(run.store, root, sequence, dataset)
            categories = store_init_labels(run.store, dataset, root, sequence, init_path, init_run)
            if adapt:
                work_dir = run.settings.scratch_dir
                source = labelled or simulated_dataset(run.store, work_dir, sim_sequences, sim_frames, seed)
                # Adapt to the objects the sequence has, unless the config names the categories.
                trained = [c for c in categories if c in CATEGORIES]
                if not trained and "categories" not in (config or {}):
                    raise InputError(init_path, f"no object of {', '.join(CATEGORIES)} to adapt to")
                # From a model: fine-tune it for a few epochs (the paper's 30 from scratch take 36 minutes here).
                overrides = {"categories": trained, **(config or {}), "mode": "offline"}
                if model_id is not None:
                    overrides = fine_tuning(preset, overrides)
                semim(source, dataset, preset, overrides,
                      unlabelled_sequences=[sequence], init_run_id=init_run, to_end=True,
                      pretrained_model=model_id, keyframes=keyframes, label_to_end=to_end,
                      run_id=semim_run, store_root=store_root)  # fmt: skip
                if selecting:
                    # The pseudo labels may already be the starting model's labels (its offline
                    # labels of every object, to the end): then they are scored, not made again.
                    reused = to_end and semim_config(preset, overrides).pseudo_labels_are_auto_labels(categories)
                    starting = starting_candidate(starting_model, run.run_id, reused)
                    if not reused:
                        auto_label(dataset, model_id=starting.model_id, sequences=[sequence], keyframes=keyframes,
                                   to_end=to_end, init_run_id=init_run, run_id=starting.label_run_id,
                                   store_root=store_root)  # fmt: skip
                    choice = score_label_runs(run.store, dataset, sequence, starting, adapted, SelectionConfig())
                    store_metrics(run.store, run.run_id, "selection",
                                  {**selection_metrics(choice), STARTING_LABELS_REUSED: float(reused)})  # fmt: skip
                    label_run = chosen(choice, starting, adapted).label_run_id
            else:
                auto_label(dataset, model_id=model_id, checkpoint=checkpoint, sequences=[sequence],
                           keyframes=keyframes, to_end=to_end, init_run_id=init_run, labeller=labeller,
                           run_id=label_run, store_root=store_root)  # fmt: skip
            export_labels(run.store, dataset, sequence, label_run, root / "calib" / f"{sequence}.txt", Path(out))
    line = starting_run_id = None
    if adapt:  # from the run record, so a completed run answers the same
        recorded = run_metrics(run.store, run.run_id)
        selection = selection_from_metrics(recorded)
        starting = starting_candidate(starting_model, run.run_id, recorded.get(STARTING_LABELS_REUSED) == 1.0)
        kept = chosen(selection, starting, adapted)
        label_run, final_model, line = kept.label_run_id, kept.model_id, selection_line(selection, starting, adapted)
        starting_run_id = starting.label_run_id if selection is not None else None  # no selection: never labelled
        get_run_logger().info(line)
    metrics = run_metrics(run.store, label_run)
    return KittiLabels(run.run_id, dataset, label_run, final_model, Path(out) / f"{sequence}.txt", metrics, line,
                       starting_run_id)  # fmt: skip
