"""The ``evaluate`` flow: One Pass Evaluation (Success / Precision) on a stored dataset's ground truth.

    evaluate(dataset="kitti", model_id="R.mixed")              # track each object, then score
    evaluate(dataset="kitti", predictions_run_id="R.label")    # score tracks a run stored
    evaluate(dataset="kitti", model_free="icp")                # a labeller without a network

With a model, or a model-free labeller (zero motion, yaw ICP, registration alone), every
ground-truth track is followed from its first box over its labelled span (the standard
protocol), one task per sequence through the task runner; nothing is written
but the run's metrics: success, precision, frames, tracks, and ``success_<Category>`` /
``precision_<Category>`` per category.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from prefect import flow

from autolabel.data.types import CATEGORIES
from autolabel.errors import InputError
from flows.auto_label import resolve_target
from flows.fan_out import map_sequences
from flows.run_records import begin_run
from flows.tasks_report import publish_report
from flows.tasks_store import dataset_sequences, read_labelled, require_model, run_metrics, store_metrics
from flows.tasks_track import ModelFree, auto_label_sequence, score_predictions


@dataclass(frozen=True)
class Evaluation:
    """An evaluation run: its id, what it scored and the metrics it recorded."""

    run_id: str
    dataset: str
    metrics: dict[str, float]


def report_metrics(report: dict) -> dict[str, float]:
    """Flat metrics of a report_to_dict summary: the mean's, then each category's."""
    mean = report["mean"]
    metrics = {name: float(mean[name]) for name in ("success", "precision", "frames", "tracks")}
    for category, group in report["per_category"].items():
        metrics[f"success_{category}"] = float(group["success"])
        metrics[f"precision_{category}"] = float(group["precision"])
    return metrics


@flow(name="evaluate")
def evaluate(
    dataset: str | None = None,
    sequences: list[str] | None = None,
    sequence_id: str | None = None,
    predictions_run_id: str | None = None,
    model_id: str | None = None,
    checkpoint: str | None = None,
    category: str = "all",
    ensemble: bool = True,
    model_free: ModelFree | None = None,
    run_id: str | None = None,
    store_root: str | None = None,
) -> Evaluation:
    """Score run ``predictions_run_id``'s tracks, a model's (``model_id`` / ``checkpoint``) or a
    model-free labeller's (``model_free``) on the ground truth of ``dataset`` (``category``: one
    of CATEGORIES or "all")."""
    dataset, sequences = resolve_target(dataset, sequences, sequence_id)
    if sum(x is not None for x in (predictions_run_id, model_id, checkpoint, model_free)) != 1:
        raise InputError(None, "give exactly one of predictions_run_id, model_id, checkpoint or model_free")
    if category != "all" and category not in CATEGORIES:
        raise InputError(None, f"unknown category {category!r}; expected one of {', '.join(CATEGORIES)} or all")
    categories = list(CATEGORIES) if category == "all" else [category]
    run = begin_run("evaluate", run_id, store_root)
    if not run.completed:
        with run.recording():
            names = dataset_sequences(run.store, dataset, sequences)
            truth = read_labelled(run.store, dataset, names)
            if predictions_run_id is not None:
                stored = read_labelled(run.store, dataset, names, run_id=predictions_run_id)
                predicted = {s.sequence.name: list(s.tracks) for s in stored}
            else:
                weights = None  # model_free
                if model_id is not None:
                    weights = require_model(run.store, model_id).checkpoint
                elif checkpoint is not None:
                    weights = Path(checkpoint)
                common = dict(store=run.store, dataset=dataset, checkpoint=weights, ensemble=ensemble,
                              device=run.settings.device, threads=run.settings.torch_threads,
                              model_free=model_free)  # fmt: skip
                predicted = dict(map_sequences(run.settings, auto_label_sequence,
                                               {name: {**common, "sequence": name} for name in names}))  # fmt: skip
            report = score_predictions(truth, predicted, categories)
            metrics = store_metrics(run.store, run.run_id, "evaluate", report_metrics(report))
            rows = [{"category": name, **group} for name, group in report["per_category"].items()]
            scored = predictions_run_id or model_id or checkpoint or f"the {model_free} labeller"
            publish_report("evaluate", run.run_id, f"OPE of {scored} on {dataset}", metrics, rows)
    return Evaluation(run.run_id, dataset, run_metrics(run.store, run.run_id))
