"""SEMIM's three steps (the ``semim`` flow chains them) on two tiny simulated sequences, with the tiny preset."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from autolabel.data.types import LabelledSequence
from autolabel.semi import pseudo_label as labelling
from autolabel.semi.config import semim_preset
from autolabel.semi.pipeline import mixed_train, pretrain, pseudo_label, semim_round_of
from autolabel.semi.pseudo_label import first_boxes_of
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


@dataclass(frozen=True)
class SemiSteps:
    """The three steps' outputs: the pre-trained checkpoint, its pseudo labels, the mixed-trained one."""

    pretrained: Path
    pseudo: list[LabelledSequence]
    final: Path


@pytest.fixture(scope="module")
def data() -> tuple[LabelledSequence, LabelledSequence]:
    return _simulated(1, "labelled"), _simulated(2, "unlabelled")


@pytest.fixture(scope="module")
def semi_run(data, tmp_path_factory) -> SemiSteps:
    labelled, unlabelled = data
    out = tmp_path_factory.mktemp("semi")
    pretrained = pretrain([labelled], CONFIG, out / "pretrained.pt", progress=False)
    pseudo = pseudo_label(pretrained, [first_boxes_of(unlabelled)], CONFIG, progress=False)
    final = mixed_train([labelled], pseudo, CONFIG, out / "semim.pt", pretrained, progress=False)
    return SemiSteps(pretrained, pseudo, final)


def test_the_steps_pretrain_pseudo_label_and_mixed_train(data, semi_run: SemiSteps) -> None:
    labelled, unlabelled = data
    pretrained, final = load_checkpoint(semi_run.pretrained), load_checkpoint(semi_run.final)
    assert pretrained.meta.data.sequences == ("labelled",) and pretrained.meta.provenance == {}
    assert pretrained.meta.epoch == CONFIG.pretrain_epochs
    assert semim_round_of(semi_run.pretrained) == 0 and semim_round_of(semi_run.final) == 1
    provenance = final.meta.provenance
    assert provenance["parent"] == str(semi_run.pretrained) and provenance["mode"] == "semi"
    assert final.meta.data.sequences == ("labelled", "pseudo:unlabelled")
    assert provenance["pseudo"]["model_ids"] == [str(semi_run.pretrained)]
    assert final.meta.metrics["unlabelled_samples"] > 0

    (pseudo,) = semi_run.pseudo
    assert pseudo.sequence is unlabelled.sequence
    assert [t.track_id for t in pseudo.tracks] == [t.track_id for t in unlabelled.tracks]
    for made, truth in zip(pseudo.tracks, unlabelled.tracks, strict=True):
        assert made.source == "pseudo" and len(made) == len(truth) == len(made.scores)
        assert (made.frames == truth.frames).all() and made.scores[0] == 1.0
        assert made.model_id == str(semi_run.pretrained)


def test_a_second_round_from_the_mixed_model_counts_its_rounds(data, semi_run: SemiSteps, tmp_path: Path) -> None:
    labelled, unlabelled = data
    unlabelled_boxes = [first_boxes_of(unlabelled)]
    pseudo = pseudo_label(semi_run.final, unlabelled_boxes, CONFIG, progress=False)
    second = mixed_train([labelled], pseudo, CONFIG, tmp_path / "round2.pt", semi_run.final, progress=False)
    assert semim_round_of(second) == 2  # a second SEMIM round on top of the first
    (labels,) = pseudo
    assert {t.model_id for t in labels.tracks} == {str(semi_run.final)}
    assert [len(t) for t in labels.tracks] == [len(t) for t in unlabelled.tracks]


def test_the_pseudo_label_step_uses_the_configured_labeller(data, semi_run: SemiSteps) -> None:
    _, unlabelled = data
    loaded, starts = load_checkpoint(semi_run.pretrained), [first_boxes_of(unlabelled)]
    boxes = {}
    for labeller in ("offline", "forward"):
        config = replace(CONFIG, pseudo_labeller=labeller)
        (step,) = pseudo_label(semi_run.pretrained, starts, config, progress=False)
        (direct,) = labelling.pseudo_label(loaded.model, loaded.search_config, starts, progress=False,
                                           tracking_config=config.tracking, labeller=labeller,
                                           offline_config=config.offline_labeller)  # fmt: skip
        for a, b in zip(step.tracks, direct.tracks, strict=True):
            np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-6)
            np.testing.assert_allclose(a.scores, b.scores, atol=1e-6)
        boxes[labeller] = np.concatenate([t.boxes for t in step.tracks])
    assert not np.allclose(boxes["offline"], boxes["forward"], atol=1e-3)
    # The default step is the offline labeller's (the config's default).
    np.testing.assert_allclose(np.concatenate([t.boxes for t in semi_run.pseudo[0].tracks]), boxes["offline"])
