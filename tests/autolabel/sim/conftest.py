"""Simulated data shared by the simulator's tests (built once per session: a sweep costs ~0.1 s)."""

from __future__ import annotations

import numpy as np
import pytest

from autolabel.data.types import LabelledSequence
from autolabel.sim.config import SimConfig
from autolabel.sim.realism import RealismStats, measure_realism
from autolabel.sim.simulate import sequence_seed, simulate_sequence

REALISM_SEED = 0
REALISM_SEQUENCES = 32
REALISM_CANDIDATE_FRAMES = (0, 13, 26, 39)
REALISM_FRAMES_PER_SEQUENCE = 2
RARE = ("Van", "Cyclist")


@pytest.fixture(scope="session")
def short_sequence() -> LabelledSequence:
    """A fully rendered 20-frame sequence with the default configuration."""
    return simulate_sequence(SimConfig(n_frames=20), seed=0, name="short")


@pytest.fixture(scope="session")
def realism_sample() -> RealismStats:
    """Realism measurements pooled over 64 default-config sweeps: two frames of each of 32
    sequences (seeds derived from REALISM_SEED as simulate_dataset derives them).

    Of each sequence's candidate frames the two with most vans and cyclists within 10-30 m are
    rendered (the ground truth is known before rendering): both are rare on KITTI's streets and so
    here, and a median needs a few of them. How any object looks does not depend on the choice.
    """
    stats = RealismStats()
    for i in range(REALISM_SEQUENCES):
        sequence = simulate_sequence(SimConfig(n_frames=40), sequence_seed(REALISM_SEED, i), lazy=True)
        frames = sorted(REALISM_CANDIDATE_FRAMES, key=lambda f: -_rare_boxes(sequence, f))
        measured = measure_realism([sequence], frames=frames[:REALISM_FRAMES_PER_SEQUENCE])
        for category, pairs in measured.box_points.items():
            stats.box_points.setdefault(category, []).extend(pairs)
        stats.sweep_points += measured.sweep_points
        stats.ground_fraction += measured.ground_fraction
    return stats


def _rare_boxes(sequence: LabelledSequence, frame: int) -> int:
    boxes = [t.box_at(frame) for t in sequence.tracks if t.category in RARE]
    return sum(1 for b in boxes if b is not None and 10.0 <= np.hypot(b[0], b[1]) < 30.0)
