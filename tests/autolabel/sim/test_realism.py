"""Simulated sweeps against real KITTI: points per box by category and distance, sweep size, ground.

The published figures are medians over the whole of real KITTI tracking sequence 0000; the
cross-check measures the same statistics on the real sweeps in ../shared (its frames 0-9).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autolabel.data.kitti import read_kitti_sequence
from autolabel.sim.realism import (
    DISTANCE_BANDS_M,
    REAL_KITTI_GROUND_FRACTION,
    REAL_KITTI_POINTS_IN_BOX,
    REAL_KITTI_SWEEP_POINTS,
    TOLERANCE_FACTOR,
    RealismStats,
    measure_realism,
    within_factor,
)

MIN_BOXES = 8
"""A median over fewer simulated boxes would not be a measurement."""


@pytest.mark.parametrize(("category", "band"), list(REAL_KITTI_POINTS_IN_BOX))
def test_points_per_box_match_kitti_sequence_0000(realism_sample: RealismStats, category: str,
                                                  band: tuple[float, float]) -> None:
    real = REAL_KITTI_POINTS_IN_BOX[(category, band)]
    assert realism_sample.box_count(category, band) >= MIN_BOXES
    simulated = realism_sample.median_points(category, band)
    assert within_factor(simulated, real, TOLERANCE_FACTOR[category]), (category, band, simulated, real)


@pytest.mark.parametrize("category", ["Car", "Pedestrian"])
def test_objects_hide_one_another(realism_sample: RealismStats, category: str) -> None:
    """Amodal boxes of objects (nearly) hidden behind others are labelled too, as in KITTI."""
    counts = realism_sample.counts(category, (10.0, 20.0))
    assert counts.min() < 0.1 * np.median(counts)


def test_sweep_size_and_ground_fraction_match_kitti(realism_sample: RealismStats) -> None:
    assert within_factor(realism_sample.median_sweep_points, REAL_KITTI_SWEEP_POINTS, TOLERANCE_FACTOR["sweep"])
    assert within_factor(realism_sample.mean_ground_fraction, REAL_KITTI_GROUND_FRACTION, TOLERANCE_FACTOR["sweep"])
    # Every sweep, not only the median one, is KITTI-sized.
    assert all(within_factor(n, REAL_KITTI_SWEEP_POINTS, 2.0) for n in realism_sample.sweep_points)


def test_matches_the_real_sweeps_where_they_hold_such_objects(kitti_root: Path, realism_sample: RealismStats) -> None:
    """The same statistics on the real frames 0-9 of sequence 0000.

    Those ten sweeps see each object over a metre or two only (the van at 14-16 m, the pedestrian
    at 10-11 m), while the simulated boxes spread over the whole band; so each simulated count is
    brought to the real boxes' median distance by the solid-angle law (points ~ 1 / distance^2)
    before the medians are compared.
    """
    real = measure_realism([read_kitti_sequence(kitti_root, "0000")])
    checked = []
    for category in real.box_points:
        for band in DISTANCE_BANDS_M:
            real_distances = real.distances(category, band)
            if len(real_distances) < 3:
                continue  # the real sweeps hold no such objects here
            assert realism_sample.box_count(category, band) >= MIN_BOXES, (category, band)
            sim_median = realism_sample.median_points_at(category, band, float(np.median(real_distances)))
            real_median = float(np.median(real.counts(category, band)))
            assert within_factor(sim_median, real_median, TOLERANCE_FACTOR[category]), (
                category, band, sim_median, real_median)
            checked.append(category)
    assert sorted(checked) == ["Pedestrian", "Van"]  # what frames 0-9 of sequence 0000 hold within 10-30 m
    assert within_factor(realism_sample.median_sweep_points, real.median_sweep_points, TOLERANCE_FACTOR["sweep"])
    assert within_factor(realism_sample.mean_ground_fraction, real.mean_ground_fraction, TOLERANCE_FACTOR["sweep"])
