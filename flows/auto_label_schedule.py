"""The scheduled ``auto_label_new`` flow: auto-label the sequences ingested since the last run.

prefect.yaml runs it hourly. Each run labels the sequences with ground-truth (init) tracks that
no earlier completed run with the same parameters labelled since their latest ingest
(flows.tasks_store.sequences_to_label), one ``auto_label`` subflow per dataset (run
``<run id>.<dataset>``): a new or re-ingested sequence is labelled by the next completed run,
and what a failed run missed by the one after it. The model is ``model_id`` or, when None, the
most recently registered model (no model yet: nothing to do).
"""

from __future__ import annotations

from dataclasses import dataclass

from prefect import flow, get_run_logger

from flows.auto_label import auto_label
from flows.run_records import begin_run, child_run_id
from flows.tasks_report import publish_report
from flows.tasks_store import latest_model, run_metrics, sequences_to_label, store_metrics

FLOW_NAME = "auto_label_new"


@dataclass(frozen=True)
class NewSequencesLabelled:
    """A scheduled run: the subflow runs per dataset it started and its totals."""

    run_id: str
    model_id: str | None
    runs: dict[str, str]
    metrics: dict[str, float]


@flow(name=FLOW_NAME)
def auto_label_new(
    model_id: str | None = None,
    dataset: str | None = None,
    keyframes: int | None = None,
    to_end: bool = False,
    run_id: str | None = None,
    store_root: str | None = None,
) -> NewSequencesLabelled:
    """Auto-label every sequence (of ``dataset``, or of all datasets) ingested since the last run."""
    run = begin_run(FLOW_NAME, run_id, store_root)
    runs: dict[str, str] = {}
    model = model_id
    if not run.completed:
        with run.recording():
            model = model_id or getattr(latest_model(run.store), "model_id", None)
            new = sequences_to_label(run.store, run.run_id, FLOW_NAME, dataset) if model else {}
            if model is None:
                get_run_logger().warning("no model is registered yet: nothing to label")
            totals = {"datasets": float(len(new)), "sequences": float(sum(map(len, new.values()))), "boxes": 0.0}
            for name, sequences in new.items():
                labels = auto_label(name, model_id=model, sequences=sequences, keyframes=keyframes, to_end=to_end,
                                    run_id=child_run_id(run.run_id, name), store_root=run.store.location)  # fmt: skip
                runs[name] = labels.run_id
                totals["boxes"] += labels.metrics.get("boxes", 0.0)
            metrics = store_metrics(run.store, run.run_id, FLOW_NAME, totals)
            notes = [f"model {model}"] + [f"{name}: {', '.join(seqs)} (run {runs[name]})" for name, seqs in new.items()]
            publish_report(FLOW_NAME, run.run_id, "Auto-labels of newly ingested sequences", metrics, notes=notes)
    return NewSequencesLabelled(run.run_id, model, runs, run_metrics(run.store, run.run_id))
