"""Pseudo-label quality against the hidden truth, and the offline labeller's pseudo labels against the forward ones."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import LabelledSequence
from autolabel.errors import InputError
from autolabel.pretrained import shipped_checkpoint
from autolabel.semi.config import semim_preset
from autolabel.semi.pseudo_label import first_boxes_of, keep_categories, pseudo_label
from autolabel.semi.pseudo_quality import pseudo_label_quality, rank_correlation, score_pseudo_boxes
from autolabel.sim.simulate import simulate_dataset
from autolabel.train.checkpoint import load_checkpoint
from tests.autolabel.train.scenes import synthetic_sequence


def test_rank_correlation_uses_mean_ranks_for_ties() -> None:
    assert rank_correlation(np.array([1.0, 2.0, 3.0, 4.0]), np.array([1.0, 10.0, 100.0, 1000.0])) == pytest.approx(1)
    assert rank_correlation(np.array([1.0, 2.0, 3.0]), np.array([3.0, 2.0, 1.0])) == pytest.approx(-1)
    # Ranks (0, 1.5, 1.5, 3) against (0, 1, 2, 3): 4.5 / sqrt(4.5 * 5).
    assert rank_correlation(np.array([1.0, 2.0, 2.0, 3.0]), np.arange(4.0)) == pytest.approx(4.5 / np.sqrt(22.5))
    assert np.isnan(rank_correlation(np.ones(5), np.arange(5.0))) and np.isnan(rank_correlation(np.ones(2), np.ones(2)))


def test_each_estimated_box_is_scored_against_its_truth() -> None:
    truth = synthetic_sequence(6, name="q")
    exact, far, _ = truth.tracks
    shifted = far.boxes.copy()
    shifted[:, 0] += 10.0
    pseudo = LabelledSequence(truth.sequence, (
        replace(exact, scores=np.array([1.0, 0.9, 0.9, 0.1, 0.9, 0.9]), source="pseudo"),
        replace(far, boxes=shifted, scores=np.full(6, 0.3), source="pseudo"),
    ))  # fmt: skip
    boxes = score_pseudo_boxes([truth], [pseudo], min_confidence=0.2)
    np.testing.assert_allclose(boxes.ious, [1, 1, 1, 1, 1, 0, 0, 0, 0, 0], atol=1e-6)  # first boxes left out
    np.testing.assert_array_equal(boxes.kept, [True, True, False, False, False] + [True] * 5)
    quality = pseudo_label_quality(boxes)
    assert quality["boxes"] == 10 and quality["mean_iou"] == pytest.approx(0.5) and quality["share_good"] == 0.5
    assert quality["weighted_iou"] == pytest.approx(3.7 / 5.2)
    assert quality["kept_share"] == pytest.approx(0.7) and quality["kept_mean_iou"] == pytest.approx(2 / 7)
    assert quality["spearman"] > 0.5
    assert pseudo_label_quality(score_pseudo_boxes([truth], [pseudo]))["kept_share"] == 1.0
    stranger = LabelledSequence(truth.sequence, (replace(exact, track_id=99),))
    with pytest.raises(InputError, match="no ground truth for pseudo track 99"):
        score_pseudo_boxes([truth], [stranger])


def _simulated(root: Path) -> list[LabelledSequence]:
    simulate_dataset(root, 1, 40, seed=2)
    return [read_kitti_sequence(root, name) for name in list_kitti_sequences(root)]


@pytest.mark.slow  # 40 s on a shared 2-core machine
def test_offline_pseudo_labels_rank_their_boxes_better_than_the_forward_ones(tmp_path: Path, one_thread) -> None:
    """The shipped network on the 18 Cars of a 40-frame simulated sequence, from their first boxes only.

    Measured with the shipped cpu-wide checkpoint (538 estimated boxes), forward / offline: mean IoU
    0.552 / 0.555, IoU > 0.5 66.7 % / 62.5 %, Spearman (confidence, IoU) 0.71 / 0.75,
    confidence-weighted mean IoU 0.770 / 0.824. With the earlier, weaker cpu checkpoint the offline
    labeller was also closer on average (mean IoU 0.452 / 0.560): the stronger network's own forward
    tracking caught up, and what the offline labeller still adds is a confidence that ranks its
    boxes, which is what confidence-weighted L_forward trains on.
    """
    truth = _simulated(tmp_path / "sim")
    unlabelled = keep_categories([first_boxes_of(s) for s in truth], ["Car"])
    assert sum(len(u.tracks) for u in unlabelled) == 18
    loaded, config = load_checkpoint(shipped_checkpoint()), semim_preset("cpu")
    quality = {}
    for labeller in ("forward", "offline"):
        pseudo = pseudo_label(loaded.model, loaded.search_config, unlabelled, progress=False, labeller=labeller,
                              tracking_config=config.tracking, offline_config=config.offline_labeller)  # fmt: skip
        quality[labeller] = pseudo_label_quality(score_pseudo_boxes(truth, pseudo))
    forward, offline = quality["forward"], quality["offline"]
    assert offline["boxes"] == forward["boxes"] > 500
    assert offline["mean_iou"] > forward["mean_iou"] - 0.01, quality  # no worse on average
    # What confidence-weighted L_forward trains on, and whether the confidence ranks the boxes.
    assert offline["weighted_iou"] > forward["weighted_iou"] + 0.03, quality
    assert offline["spearman"] > max(0.5, forward["spearman"]), quality
