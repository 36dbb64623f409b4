"""The model-selection task on stored labelling runs: the better run is kept, in either order."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from autolabel.network_tracker import NetworkTracker
from autolabel.pretrained import shipped_checkpoint
from autolabel.refine.model_selection import SelectionConfig
from autolabel.refine.offline_labeller import label_offline
from autolabel.tracking import request_from_first_box
from autolabel.train.checkpoint import load_checkpoint
from flows.tasks_select import Candidate, chosen, score_label_runs, selection_line
from storage.connection import connect
from storage.frames import read_sequence
from storage.layout import Store
from storage.tracks import read_tracks, write_tracks
from tests.autolabel.refine.test_model_selection import perturbed
from tests.flows.conftest import UNLABELLED, make_flow_store

TRAINED, WORSE = Candidate("shipped", "run-trained"), Candidate("shipped-perturbed", "run-worse")


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory, sim_root: Path) -> Store:
    """Sequence 0001 of "unl" labelled from each first box by the shipped model and by a perturbed copy."""
    store = make_flow_store(tmp_path_factory.mktemp("select"), sim_root)
    sequence = read_sequence(store, UNLABELLED, "0001")
    truth = read_tracks(connect(store), UNLABELLED, "0001", source="ground_truth")
    requests = [request_from_first_box(sequence, t, True) for t in truth if t.category == "Car"]
    loaded = load_checkpoint(shipped_checkpoint())
    torch.set_num_threads(1)
    for candidate, model in ((TRAINED, loaded.model), (WORSE, perturbed(loaded.model))):
        tracks = label_offline(requests, NetworkTracker(model, loaded.search_config))
        write_tracks(store, UNLABELLED, "0001", tracks, candidate.label_run_id, source="auto",
                     model_id=candidate.model_id)  # fmt: skip
    return store


def test_the_better_run_is_kept_whichever_is_the_starting_one(store: Store) -> None:
    # No margin: any gain of the adapted run counts, so the order alone must not decide.
    config = SelectionConfig(margin=0.0)
    kept = score_label_runs.fn(store, UNLABELLED, "0001", TRAINED, WORSE, config)
    swapped = score_label_runs.fn(store, UNLABELLED, "0001", WORSE, TRAINED, config)
    assert (kept.choice, swapped.choice) == ("starting", "adapted")
    assert kept.starting == swapped.adapted and kept.starting.score > kept.adapted.score
    assert chosen(kept, TRAINED, WORSE) == chosen(swapped, WORSE, TRAINED) == TRAINED
    line = selection_line(swapped, WORSE, TRAINED)
    assert line.startswith(f"labelled by the adapted model shipped: label-free score {kept.starting.score:.3f} adapted")
    # With the default margin a small gain is not enough: the starting model stays.
    small = SelectionConfig(margin=kept.starting.score - kept.adapted.score + 1e-6)
    assert score_label_runs.fn(store, UNLABELLED, "0001", WORSE, TRAINED, small).choice == "starting"


def test_without_a_selection_the_adapted_model_labels() -> None:
    assert chosen(None, WORSE, TRAINED) == TRAINED
    assert selection_line(None, WORSE, TRAINED) == "labelled by the adapted model shipped (model selection off)"
