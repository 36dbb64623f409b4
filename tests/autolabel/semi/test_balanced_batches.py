"""Mixed-training batches with a fixed labelled share."""

from __future__ import annotations

import numpy as np
import pytest

from autolabel.semi.balanced_batches import BalancedBatchSampler


def test_every_batch_has_its_labelled_share_and_an_epoch_covers_the_pseudo_pairs_once() -> None:
    sampler = BalancedBatchSampler(n_labelled=5, n_pseudo=95, batch_size=32, labelled_fraction=0.5, seed=3)
    batches = list(sampler)
    assert len(batches) == len(sampler) == 6  # ceil(95 / 16)
    assert all(len(b) == 32 and sum(i < 5 for i in b) == 16 for b in batches)
    pseudo = np.concatenate([[i for i in b if i >= 5] for b in batches])
    assert set(pseudo) == set(range(5, 100))  # every pseudo-labelled pair, topped up from a second pass
    labelled = np.concatenate([[i for i in b if i < 5] for b in batches])
    assert np.bincount(labelled, minlength=5).min() >= len(labelled) // 5  # cycled through shuffled passes


def test_batches_repeat_per_epoch_and_change_between_epochs() -> None:
    sampler = BalancedBatchSampler(10, 40, 8, 0.25, seed=0)
    first = list(sampler)
    assert list(sampler) == first and all(sum(i < 10 for i in b) == 2 for b in first)
    sampler.set_epoch(1)
    assert list(sampler) != first


@pytest.mark.parametrize(("labelled", "pseudo", "fraction"), [(0, 5, 0.5), (5, 0, 0.5), (5, 5, 0.0), (5, 5, 1.0)])
def test_bad_sizes_are_refused(labelled: int, pseudo: int, fraction: float) -> None:
    with pytest.raises(ValueError):
        BalancedBatchSampler(labelled, pseudo, 8, fraction)


def test_ranks_share_one_draw_batch_by_batch() -> None:
    """Two ranks take alternate batches of the single-process draw, as many each, with the same share."""
    alone = list(BalancedBatchSampler(5, 95, 8, 0.5, seed=3))
    ranks = [BalancedBatchSampler(5, 95, 8, 0.5, seed=3, rank=r, world_size=2) for r in range(2)]
    for sampler in ranks:
        sampler.set_epoch(0)
    first, second = (list(sampler) for sampler in ranks)
    assert len(alone) == 24 and len(first) == len(second) == len(ranks[0]) == 12
    assert first == alone[0::2] and second == alone[1::2]
    odd = [list(BalancedBatchSampler(5, 20, 8, 0.5, seed=3, rank=r, world_size=2)) for r in range(2)]
    assert [len(batches) for batches in odd] == [3, 3]  # 5 batches: the last rank wraps round to the first
    assert odd[1][-1] == odd[0][0]
    with pytest.raises(ValueError, match="rank 2 outside a world of 2"):
        BalancedBatchSampler(5, 20, 8, 0.5, rank=2, world_size=2)
