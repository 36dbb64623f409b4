"""Label-free model selection as a task: score two labelling runs of one sequence, say which to keep.

``--adapt`` labels the target sequence with the adapted model (SEMIM's label step) and with the
model it started from; ``score_label_runs`` scores both runs' tracks on the sequence's sweeps
(autolabel.refine.model_selection) and the flow keeps the better one. What is kept and why is
one line (``selection_line``), printed by the CLI and written to the flow's log.
"""

from __future__ import annotations

from dataclasses import dataclass

from prefect import task
from prefect.cache_policies import NO_CACHE

from autolabel.refine.model_selection import Selection, SelectionConfig, label_quality, select_model
from storage.connection import connect
from storage.frames import read_sequence
from storage.layout import Store
from storage.tracks import read_tracks


@dataclass(frozen=True)
class Candidate:
    """One model's labelling of the target: the model and the run holding its tracks."""

    model_id: str
    label_run_id: str


@task(cache_policy=NO_CACHE)
def score_label_runs(
    store: Store, dataset: str, sequence: str, starting: Candidate, adapted: Candidate, config: SelectionConfig
) -> Selection:
    """Score the two runs' tracks of ``sequence`` label-free and choose (a tie keeps ``starting``)."""
    sweeps = read_sequence(store, dataset, sequence)
    conn = connect(store)
    qualities = [
        label_quality(sweeps, read_tracks(conn, dataset, sequence, run_id=c.label_run_id), config)
        for c in (starting, adapted)
    ]
    return select_model(qualities[0], qualities[1], config)


def chosen(selection: Selection | None, starting: Candidate, adapted: Candidate) -> Candidate:
    """The candidate whose labels are kept: the adapted one when no selection was made."""
    return starting if selection is not None and selection.choice == "starting" else adapted


def selection_line(selection: Selection | None, starting: Candidate, adapted: Candidate) -> str:
    """One line: which model labelled the data and why."""
    if selection is None:
        return f"labelled by the adapted model {adapted.model_id} (model selection off)"
    kept = chosen(selection, starting, adapted)
    return f"labelled by the {selection.choice} model {kept.model_id}: {selection.reason}"
