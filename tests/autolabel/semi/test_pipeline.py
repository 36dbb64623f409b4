"""run_semim end to end on two tiny simulated sequences, with the tiny preset, and its three steps."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from autolabel.data.types import LabelledSequence
from autolabel.errors import InputError
from autolabel.semi.config import semim_preset
from autolabel.semi.pipeline import FINAL_NAME, PRETRAINED_NAME, SemimResult, run_semim, semim_round_of
from autolabel.semi.pseudo_label import FirstBoxes, first_boxes_of
from autolabel.sim.config import EgoConfig, SensorConfig, SimConfig, TrafficConfig
from autolabel.sim.simulate import simulate_sequence
from autolabel.train.checkpoint import load_checkpoint

CONFIG = replace(semim_preset("tiny"), train=replace(semim_preset("tiny").train, batch_size=16))


def _simulated(seed: int, name: str) -> LabelledSequence:
    """6 sweeps at a quarter of the azimuth resolution (~27k points), cars within 30 m labelled."""
    ego = replace(EgoConfig(), cruise_speed=(8.0, 8.5), stationary_probability=0.0, stop_probability=0.0,
                  turn_probability=0.0)  # fmt: skip
    config = replace(
        SimConfig(), n_frames=6, ego=ego,
        traffic=replace(TrafficConfig(), categories=("Car",), label_range_m=30.0),
        sensor=replace(SensorConfig(), azimuth_step_deg=4 * SensorConfig().azimuth_step_deg),
    )  # fmt: skip
    return simulate_sequence(config, seed=seed, name=name)


@pytest.fixture(scope="module")
def data() -> tuple[LabelledSequence, LabelledSequence]:
    return _simulated(1, "labelled"), _simulated(2, "unlabelled")


@pytest.fixture(scope="module")
def semi_run(data, tmp_path_factory) -> SemimResult:
    labelled, unlabelled = data
    return run_semim([labelled], [first_boxes_of(unlabelled)], CONFIG, tmp_path_factory.mktemp("semi"), progress=False)


def test_run_semim_pretrains_pseudo_labels_and_mixed_trains(data, semi_run: SemimResult) -> None:
    labelled, unlabelled = data
    assert semi_run.pretrained_checkpoint.name == PRETRAINED_NAME and semi_run.final_checkpoint.name == FINAL_NAME
    pretrained, final = load_checkpoint(semi_run.pretrained_checkpoint), load_checkpoint(semi_run.final_checkpoint)
    assert pretrained.meta.data.sequences == ("labelled",) and pretrained.meta.provenance == {}
    assert semim_round_of(semi_run.pretrained_checkpoint) == 0 and semim_round_of(semi_run.final_checkpoint) == 1
    provenance = final.meta.provenance
    assert provenance["parent"] == str(semi_run.pretrained_checkpoint) and provenance["mode"] == "semi"
    assert final.meta.data.sequences == ("labelled", "pseudo:unlabelled")
    assert provenance["pseudo"]["model_ids"] == [str(semi_run.pretrained_checkpoint)]

    (pseudo,) = semi_run.pseudo_labels
    assert pseudo.sequence is unlabelled.sequence
    assert [t.track_id for t in pseudo.tracks] == [t.track_id for t in unlabelled.tracks]
    for made, truth in zip(pseudo.tracks, unlabelled.tracks, strict=True):
        assert made.source == "pseudo" and len(made) == len(truth) == len(made.scores)
        assert (made.frames == truth.frames).all() and made.scores[0] == 1.0
    assert semi_run.labels is None
    assert set(semi_run.reports) == {"pretrain", "pseudo_labels", "mixed"}
    assert semi_run.reports["pseudo_labels"]["tracks"] == len(unlabelled.tracks)
    assert semi_run.reports["mixed"]["unlabelled_samples"] > 0


def test_offline_run_from_a_given_model_relabels_the_unlabelled_sequences(data, semi_run, tmp_path: Path) -> None:
    labelled, unlabelled = data
    config = replace(CONFIG, mode="offline")
    result = run_semim([labelled], [first_boxes_of(unlabelled)], config, tmp_path, pretrained=semi_run.final_checkpoint,
                       progress=False)  # fmt: skip
    assert not (tmp_path / PRETRAINED_NAME).exists() and "pretrain" not in result.reports
    assert result.pretrained_checkpoint == semi_run.final_checkpoint
    assert semim_round_of(result.final_checkpoint) == 2  # a second SEMIM round on top of the first
    (labels,) = result.labels
    assert {t.model_id for t in labels.tracks} == {str(result.final_checkpoint)}
    assert [len(t) for t in labels.tracks] == [len(t) for t in unlabelled.tracks]
    assert result.reports["labels"]["boxes"] == sum(len(t) for t in unlabelled.tracks)


def test_run_semim_needs_first_boxes(data, tmp_path: Path) -> None:
    labelled, unlabelled = data
    with pytest.raises(InputError, match="at least one first box"):
        run_semim([labelled], [FirstBoxes(unlabelled.sequence, ())], CONFIG, tmp_path)
    assert not any(tmp_path.iterdir())
