"""How much a sweep looks like KITTI: the figures the simulator is held to, and how to measure them.

Measured the same way on real and simulated sequences: per labelled box, the number of sweep
points inside it (autolabel.geometry.points_in_box), pooled per category and distance band
(the box centre's horizontal distance from the sensor); per sweep, the number of points and the
fraction below z = -1.4 m (the ground, seen from a sensor 1.73 m above it).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from autolabel.data.types import LabelledSequence
from autolabel.geometry import points_in_box

GROUND_Z_M = -1.4
DISTANCE_BANDS_M: tuple[tuple[float, float], ...] = ((10.0, 20.0), (20.0, 30.0))
REAL_KITTI_POINTS_IN_BOX: dict[tuple[str, tuple[float, float]], float] = {
    ("Car", (10.0, 20.0)): 487.0,
    ("Car", (20.0, 30.0)): 94.0,
    ("Van", (10.0, 20.0)): 710.0,
    ("Van", (20.0, 30.0)): 368.0,
    ("Cyclist", (10.0, 20.0)): 219.0,
    ("Pedestrian", (10.0, 20.0)): 150.0,
}
"""Median LiDAR points inside a labelled box on the whole of real KITTI tracking sequence 0000."""
REAL_KITTI_SWEEP_POINTS = 122_000
REAL_KITTI_GROUND_FRACTION = 0.58
TOLERANCE_FACTOR: dict[str, float] = {"Car": 1.5, "Van": 1.5, "Pedestrian": 2.0, "Cyclist": 2.0, "sweep": 1.5}
"""A simulated figure passes when it lies within this factor of the real one."""


@dataclass
class RealismStats:
    """Raw measurements. box_points: category -> (distance m, points inside) for every box."""

    box_points: dict[str, list[tuple[float, int]]] = field(default_factory=dict)
    sweep_points: list[int] = field(default_factory=list)
    ground_fraction: list[float] = field(default_factory=list)

    def counts(self, category: str, band: tuple[float, float]) -> np.ndarray:
        """Points per box of ``category`` whose distance lies in [band[0], band[1])."""
        pairs = np.array(self.box_points.get(category, []), np.float64).reshape(-1, 2)
        inside = (pairs[:, 0] >= band[0]) & (pairs[:, 0] < band[1])
        return pairs[inside, 1]

    def distances(self, category: str, band: tuple[float, float]) -> np.ndarray:
        pairs = np.array(self.box_points.get(category, []), np.float64).reshape(-1, 2)
        return pairs[(pairs[:, 0] >= band[0]) & (pairs[:, 0] < band[1]), 0]

    def median_points(self, category: str, band: tuple[float, float]) -> float | None:
        """Median points per box of ``category`` in ``band``, None when no box fell in it."""
        counts = self.counts(category, band)
        return float(np.median(counts)) if len(counts) else None

    def box_count(self, category: str, band: tuple[float, float]) -> int:
        return len(self.counts(category, band))

    def median_points_at(self, category: str, band: tuple[float, float], reference_m: float) -> float | None:
        """Median points per box in ``band``, each count first brought to ``reference_m`` by the
        solid-angle law (points ~ 1 / distance^2): compares samples spread differently over a band."""
        counts = self.counts(category, band)
        if not len(counts):
            return None
        return float(np.median(counts * (self.distances(category, band) / reference_m) ** 2))

    @property
    def median_sweep_points(self) -> float:
        return float(np.median(self.sweep_points))

    @property
    def mean_ground_fraction(self) -> float:
        return float(np.mean(self.ground_fraction))


def measure_realism(sequences: Iterable[LabelledSequence], frames: Iterable[int] | None = None,
                    max_distance_m: float = 40.0) -> RealismStats:
    """Measure every sweep of ``sequences`` (or only frame indices ``frames``) and its boxes
    closer than ``max_distance_m``."""
    stats = RealismStats()
    wanted = None if frames is None else sorted(set(frames))
    for labelled in sequences:
        n = len(labelled.sequence)
        indices = range(n) if wanted is None else [i for i in wanted if i < n]
        for index in indices:  # only the wanted frames are read (lazy sources render on demand)
            frame = labelled.sequence.frames[index]
            if frame.missing:
                continue
            xyz = frame.xyz.astype(np.float64)
            stats.sweep_points.append(len(xyz))
            stats.ground_fraction.append(float(np.mean(xyz[:, 2] < GROUND_Z_M)) if len(xyz) else 0.0)
            for track in labelled.tracks:
                box = track.box_at(frame.index)
                if box is None:
                    continue
                distance = float(np.hypot(box[0], box[1]))
                if distance < max_distance_m:
                    stats.box_points.setdefault(track.category, []).append((distance, count_points_in_box(xyz, box)))
    return stats


def count_points_in_box(xyz: np.ndarray, box: np.ndarray) -> int:
    """Points of (N, 3) ``xyz`` inside ``box`` (7,); a cheap radius test first keeps it fast."""
    radius = 0.5 * float(np.sqrt(box[3] ** 2 + box[4] ** 2 + box[5] ** 2))
    near = np.flatnonzero(np.abs(xyz[:, 0] - box[0]) <= radius)
    near = near[np.abs(xyz[near, 1] - box[1]) <= radius]
    return int(points_in_box(xyz[near], box).sum())


def realism_table(simulated: RealismStats, real: RealismStats | None = None) -> list[tuple[str, str, str, str, str]]:
    """Rows (figure, simulated, KITTI 0000 published, real sweeps measured, boxes simulated) as text."""
    rows = []
    for (category, band), published in REAL_KITTI_POINTS_IN_BOX.items():
        sim = simulated.median_points(category, band)
        measured = real.median_points(category, band) if real is not None else None
        rows.append((f"{category} points in box {band[0]:.0f}-{band[1]:.0f} m", _fmt(sim), f"{published:.0f}",
                     _fmt(measured), str(simulated.box_count(category, band))))
    rows.append(("points per sweep", _fmt(simulated.median_sweep_points), f"{REAL_KITTI_SWEEP_POINTS}",
                 _fmt(real.median_sweep_points if real else None), str(len(simulated.sweep_points))))
    rows.append((f"fraction below z={GROUND_Z_M} m", f"{simulated.mean_ground_fraction:.3f}",
                 f"{REAL_KITTI_GROUND_FRACTION:.2f}", f"{real.mean_ground_fraction:.3f}" if real else "-",
                 str(len(simulated.ground_fraction))))
    return rows


def within_factor(value: float, reference: float, factor: float) -> bool:
    """True when value lies in [reference / factor, reference * factor]."""
    return reference / factor <= value <= reference * factor


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"
