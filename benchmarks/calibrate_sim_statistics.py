"""Derive the simulator's motion and size statistics from real KITTI tracking labels.

Usage: python benchmarks/calibrate_sim_statistics.py ../shared/data/kitti-tracking-mini/training [SEQ ...]

Labels are in the sensor frame of each frame, so an object's apparent motion includes the ego's.
Per pair of consecutive frames the ego motion is estimated as the rigid 2-D transform that best
maps the objects' centres at t+1 onto those at t, trimmed to the half that fits best (parked cars
dominate KITTI's streets); each object's world motion is what remains. Prints the tables that
autolabel/sim/motion.py and autolabel/sim/actors.py hold as constants.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from autolabel.data.kitti import read_calib, read_labels
from autolabel.data.types import CATEGORIES

FRAME_PERIOD_S = 0.1
GAP = 5
"""World speeds are measured over 5 frames (0.5 s): over one frame the labels' own jitter
(a few centimetres) would read as walking speed."""


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2-D rotation R and translation t minimising |R src + t - dst| (Kabsch), src/dst (N, 2)."""
    cs, cd = src.mean(0), dst.mean(0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, d]) @ u.T
    return rot, cd - rot @ cs


def trimmed_rigid_fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rot, t = rigid_fit(src, dst)
    for _ in range(3):
        residual = np.linalg.norm(src @ rot.T + t - dst, axis=1)
        keep = residual <= np.quantile(residual, 0.5)
        if keep.sum() < 2:
            break
        rot, t = rigid_fit(src[keep], dst[keep])
    return rot, t


def main(root: Path, sequences: list[str]) -> None:
    world_speed = defaultdict(list)
    apparent = defaultdict(list)
    yaw_rate = defaultdict(list)
    sizes = defaultdict(list)
    ego_speed, ego_yaw_rate = [], []
    for seq in sequences:
        tracks = [t for t in read_labels(root / "label_02" / f"{seq}.txt", read_calib(root / "calib" / f"{seq}.txt"))
                  if t.category in CATEGORIES]
        for t in tracks:
            sizes[t.category].append(t.boxes[:, [5, 3, 4]])
        last = max((int(t.frames[-1]) for t in tracks), default=0)
        for f in range(last):
            pairs = [(t.category, t.box_at(f), t.box_at(f + GAP)) for t in tracks]
            pairs = [(c, a, b) for c, a, b in pairs if a is not None and b is not None]
            steps = [(t.box_at(f), t.box_at(f + 1)) for t in tracks]
            for t, (a1, b1) in zip(tracks, steps, strict=True):
                if a1 is not None and b1 is not None:
                    apparent[t.category].append(np.linalg.norm(b1[:2] - a1[:2]))
            if len(pairs) < 4:
                continue
            a = np.array([p[1] for p in pairs])
            b = np.array([p[2] for p in pairs])
            rot, t = trimmed_rigid_fit(b[:, :2], a[:, :2])  # frame t+1 sensor -> frame t sensor
            period = GAP * FRAME_PERIOD_S
            ego_speed.append(np.linalg.norm(t) / period)
            ego_yaw_rate.append(abs(np.arctan2(rot[1, 0], rot[0, 0])) / period)
            moved = b[:, :2] @ rot.T + t - a[:, :2]
            dyaw = np.abs((b[:, 6] + np.arctan2(rot[1, 0], rot[0, 0]) - a[:, 6] + np.pi) % (2 * np.pi) - np.pi)
            for (category, _, _), step, turn in zip(pairs, moved, dyaw, strict=True):
                world_speed[category].append(np.linalg.norm(step) / period)
                yaw_rate[category].append(min(turn, np.pi - turn) / period)
    quantiles = (0.1, 0.25, 0.5, 0.75, 0.9)
    print(f"ego speed m/s q{quantiles}: {np.round(np.quantile(ego_speed, quantiles), 2).tolist()}"
          f"  stationary (<0.5 m/s): {np.mean(np.array(ego_speed) < 0.5):.2f}")
    print(f"ego yaw rate rad/s q{quantiles}: {np.round(np.quantile(ego_yaw_rate, quantiles), 3).tolist()}")
    for c in CATEGORIES:
        v = np.array(world_speed[c])
        moving = v[v >= 0.5]
        s = np.concatenate(sizes[c])
        print(f"{c}: pairs {len(v)}  static (<0.5 m/s) {np.mean(v < 0.5):.2f}  moving speed m/s q{quantiles} "
              f"{np.round(np.quantile(moving, quantiles), 2).tolist()}")
        shift = np.round(np.quantile(apparent[c], quantiles), 3).tolist()
        print(f"    apparent displacement m/frame q{quantiles} {shift}")
        turn = np.round(np.quantile(yaw_rate[c], (0.5, 0.9, 0.99)), 3).tolist()
        print(f"    yaw rate rad/s q(0.5, 0.9, 0.99) {turn}")
        print(f"    size h w l mean {np.round(s.mean(0), 2).tolist()} std {np.round(s.std(0), 2).tolist()}")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    data_root = Path(sys.argv[1])
    seqs = sys.argv[2:] or [f"{i:04d}" for i in range(1, 21)]
    main(data_root, seqs)
