"""Mixed-training batches with a fixed share of labelled pairs.

Eq. (loss_forward) averages the labelled and the pseudo-labelled pairs separately; drawn
uniformly from the union, a batch at a 5 % label ratio holds one or two labelled pairs, and
their mean is a noisy estimate that pseudo labels drown. ``BalancedBatchSampler`` instead fills
``labelled_fraction`` of every batch from the labelled pairs (cycled through one shuffled pass
after another) and the rest from the pseudo-labelled ones; an epoch is one pass over the
pseudo-labelled pairs. Indices follow MixedPairDataset: labelled first, then pseudo-labelled.
In a distributed run each rank takes every ``world_size``-th batch of one shared draw (the
last ones wrapped round so that every rank steps as often), as DistributedSampler does with samples.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np


class BalancedBatchSampler:
    """Batches of ``batch_size`` indices, ``round(labelled_fraction * batch_size)`` of them labelled.

    n_labelled / n_pseudo: the dataset's pairs of each kind (indices 0 .. n_labelled - 1 are
    labelled). Reproducible from (seed, epoch); ``set_epoch`` reshuffles. rank / world_size:
    this process's share of the batches; batch_size is then the per-rank batch.
    """

    def __init__(
        self,
        n_labelled: int,
        n_pseudo: int,
        batch_size: int,
        labelled_fraction: float,
        seed: int = 0,
        rank: int = 0,
        world_size: int = 1,
    ):
        if n_labelled < 1 or n_pseudo < 1:
            raise ValueError(f"need labelled and pseudo-labelled pairs, got {n_labelled} and {n_pseudo}")
        if not 0 < labelled_fraction < 1:
            raise ValueError(f"labelled_fraction must be in (0, 1), got {labelled_fraction}")
        self.n_labelled, self.n_pseudo = n_labelled, n_pseudo
        self.batch_size = batch_size
        self.per_batch_labelled = min(batch_size - 1, max(1, round(labelled_fraction * batch_size)))
        self.per_batch_pseudo = batch_size - self.per_batch_labelled
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} outside a world of {world_size}")
        self.seed = seed
        self.rank, self.world_size = rank, world_size
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def _all_batches(self) -> int:
        """Batches of one epoch over every rank: one pass over the pseudo-labelled pairs."""
        return max(1, math.ceil(self.n_pseudo / self.per_batch_pseudo))

    def __len__(self) -> int:
        return math.ceil(self._all_batches() / self.world_size)

    def _cycled(self, rng: np.random.Generator, n: int, count: int) -> np.ndarray:
        """``count`` indices of 0 .. n - 1: shuffled passes, one after another."""
        passes = math.ceil(count / n)
        return np.concatenate([rng.permutation(n) for _ in range(passes)])[:count]

    def __iter__(self) -> Iterator[list[int]]:
        rng = np.random.default_rng([self.seed, self.epoch])
        batches = self._all_batches()
        labelled = self._cycled(rng, self.n_labelled, batches * self.per_batch_labelled)
        pseudo = self.n_labelled + self._cycled(rng, self.n_pseudo, batches * self.per_batch_pseudo)
        for k in range(len(self)):
            b = (self.rank + k * self.world_size) % batches
            own_l = labelled[b * self.per_batch_labelled : (b + 1) * self.per_batch_labelled]
            own_p = pseudo[b * self.per_batch_pseudo : (b + 1) * self.per_batch_pseudo]
            yield [int(i) for i in np.concatenate([own_l, own_p])]
