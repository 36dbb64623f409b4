"""Simulated data shared by the simulator's tests (built once per session: a sweep costs ~0.1 s)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from autolabel.data.types import LabelledSequence
from autolabel.sim.config import SimConfig, TrafficConfig
from autolabel.sim.realism import RealismStats, measure_realism
from autolabel.sim.simulate import sequence_seed, simulate_sequence

REALISM_SEED = 0
REALISM_SEQUENCES = 20
REALISM_FRAMES = (0, 13, 26, 39)
REALISM_CONFIG = SimConfig(n_frames=40, traffic=replace(TrafficConfig(), van_fraction=0.6, cyclists_per_100m=2.0))
"""The default scene with more vans and cyclists (rare on KITTI's streets, as here by default), so
that 80 sweeps hold enough of them for a median; how each object looks does not change."""


@pytest.fixture(scope="session")
def short_sequence() -> LabelledSequence:
    """A fully rendered 20-frame sequence with the default configuration."""
    return simulate_sequence(SimConfig(n_frames=20), seed=11, name="short")


@pytest.fixture(scope="session")
def realism_sample() -> RealismStats:
    """Realism measurements pooled over 80 sweeps: frames 0, 13, 26, 39 of 20 sequences whose seeds
    derive from REALISM_SEED as simulate_dataset derives them."""
    sequences = [simulate_sequence(REALISM_CONFIG, sequence_seed(REALISM_SEED, i), lazy=True)
                 for i in range(REALISM_SEQUENCES)]
    return measure_realism(sequences, frames=REALISM_FRAMES)
