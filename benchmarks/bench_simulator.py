"""Simulator speed (sweeps per second) and realism (sim vs real KITTI), as printed tables.

Usage: python benchmarks/bench_simulator.py [--runs 5] [--frames 50] [--realism-sequences 60]
                                            [--kitti-root ../shared/data/kitti-tracking-mini/training]

Speed: each run simulates one default-config sequence of ``--frames`` sweeps end to end (scenario,
static BVH, every sweep); sweeps/s = frames / wall time, median over runs, with the per-sweep
render time alone beside it. Realism: the medians of points per box by category and distance
band, sweep size and ground fraction, over two frames (0 and the last) of each of
``--realism-sequences`` default-config sequences, next to KITTI sequence 0000's published figures
and the same statistics measured on the real sweeps under --kitti-root (when present).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from autolabel.data.kitti import read_kitti_sequence
from autolabel.sim.config import SimConfig
from autolabel.sim.motion import APPARENT_DISPLACEMENT_QUANTILES, STATIC_FRACTION
from autolabel.sim.realism import (
    DISTANCE_BANDS_M,
    REAL_KITTI_POINTS_IN_BOX,
    TOLERANCE_FACTOR,
    RealismStats,
    measure_realism,
    realism_table,
    within_factor,
)
from autolabel.sim.scenario import build_scenario
from autolabel.sim.simulate import SweepRenderer, sequence_seed, simulate_sequence

DEFAULT_KITTI = Path(__file__).resolve().parents[1].parent / "shared/data/kitti-tracking-mini/training"


def bench_speed(runs: int, frames: int) -> None:
    totals, renders = [], []
    for run in range(runs):
        start = time.perf_counter()
        scenario = build_scenario(SimConfig(n_frames=frames), sequence_seed(123, run))
        renderer = SweepRenderer(scenario)
        render_start = time.perf_counter()
        points = sum(len(frame.points) for frame in renderer.frames())
        end = time.perf_counter()
        totals.append(frames / (end - start))
        renders.append((end - render_start) / frames)
        print(f"run {run}: {totals[-1]:.1f} sweeps/s end to end, {renders[-1] * 1000:.0f} ms per sweep rendered, "
              f"{points / frames:.0f} points per sweep, {scenario.static_mesh.n_triangles} static triangles, "
              f"{len(scenario.actors)} objects")
    print(f"median over {runs} runs: {np.median(totals):.1f} sweeps/s end to end "
          f"({np.median(renders) * 1000:.0f} ms per sweep, scenario building included in the former)")


def bench_realism(n_sequences: int, kitti_root: Path) -> None:
    sim = RealismStats()
    steps: dict[str, list[float]] = {}
    for i in range(n_sequences):
        labelled = simulate_sequence(SimConfig(n_frames=50), sequence_seed(2025, i), lazy=True)
        measured = measure_realism([labelled], frames=(0, 49))
        for category, pairs in measured.box_points.items():
            sim.box_points.setdefault(category, []).extend(pairs)
        sim.sweep_points += measured.sweep_points
        sim.ground_fraction += measured.ground_fraction
        for track in labelled.tracks:
            consecutive = np.diff(track.frames) == 1
            steps.setdefault(track.category, []).extend(np.hypot(*np.diff(track.boxes[:, :2], axis=0).T)[consecutive])
    real = measure_realism([read_kitti_sequence(kitti_root, "0000")]) if (kitti_root / "velodyne").is_dir() else None
    rows = realism_table(sim, real)
    header = ("figure", "simulated", "KITTI 0000", "real sweeps 0-9", "sim boxes")
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(5)]
    print(f"\nrealism over {len(sim.sweep_points)} simulated sweeps ({n_sequences} sequences):")
    for row in [header, *rows]:
        print("  " + "  ".join(str(v).rjust(w) for v, w in zip(row, widths, strict=True)))
    for (category, band), published in REAL_KITTI_POINTS_IN_BOX.items():
        value = sim.median_points(category, band)
        ok = value is not None and within_factor(value, published, TOLERANCE_FACTOR[category])
        print(f"  {category} {band[0]:.0f}-{band[1]:.0f} m: {value / published if value else float('nan'):.2f}x "
              f"the published figure ({'within' if ok else 'OUTSIDE'} x{TOLERANCE_FACTOR[category]})")
    if real is not None:
        print("  cross-check, simulated counts brought to the real boxes' median distance (1/d^2):")
        for category in real.box_points:
            for band in DISTANCE_BANDS_M:
                distances = real.distances(category, band)
                if len(distances) >= 3:
                    reference = float(np.median(distances))
                    print(f"    {category} {band[0]:.0f}-{band[1]:.0f} m at {reference:.1f} m: "
                          f"sim {sim.median_points_at(category, band, reference):.0f} vs real "
                          f"{real.median_points(category, band):.0f}")
    print("\nmotion: median centre displacement per frame in the sensor frame (m), sim vs KITTI 0001-0020")
    for category, quantiles in APPARENT_DISPLACEMENT_QUANTILES.items():
        print(f"  {category:10s} {np.median(steps.get(category, [np.nan])):.3f} vs {quantiles[2]:.3f}"
              f"   (KITTI static fraction {STATIC_FRACTION[category]:.2f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--realism-sequences", type=int, default=60)
    parser.add_argument("--kitti-root", type=Path, default=DEFAULT_KITTI)
    args = parser.parse_args()
    bench_speed(args.runs, args.frames)
    bench_realism(args.realism_sequences, args.kitti_root)


if __name__ == "__main__":
    main()
