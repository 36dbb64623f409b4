"""Delete-cut-paste: SEMIM's pseudo-label-based motion augmentation (M²-Track Alg. 1).

A destination frame pair keeps its boxes' *motion* (pseudo labels approximate the RTMs well)
but its target points are replaced by a labelled object's, so points and boxes agree exactly:

1. delete: drop the destination points inside each destination box scaled by gamma (1.25:
   a pseudo box does not fit its target, the larger box removes more of it);
2. cut and centre: take the source object's points inside each source box, in that box's
   canonical frame (centre at the origin, heading +x, z up);
3. paste: move them into the destination box's pose, and give the box the source's size.

The source pair has the same frame interval as the destination pair, so the object changes
appearance between its two frames as a real one would. With ground-truth destination boxes
this is the paper's GT-based motion augmentation (Sec. 5.4.4); the operation is the same.

Points: (N, C) float32 sweeps in the LiDAR frame (x, y, z first, extra channels carried along);
boxes: (7,) float64 ``(x, y, z, w, l, h, yaw)`` in the same frame, metres, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from autolabel.errors import ConfigError
from autolabel.geometry import box_to_world, points_in_box, world_to_box

Anchor = Literal["center", "bottom"]


@dataclass(frozen=True)
class MotionAugmentConfig:
    """The pseudo-label-based (or GT-based) motion augmentation.

    gamma: scale of the destination box whose points are deleted (paper: 1.25).
    probability: chance p that a pair is augmented, so the network also sees the original
        pseudo-labelled pairs (paper: 0.5).
    anchor: where the resized box sits: "center" keeps the destination box's centre (the
        paper's reading), "bottom" keeps its bottom face so a taller object is not sunk into
        the ground.
    source_candidates: how many source pairs are drawn for one destination; the one the sensor
        sees most alike (``viewing_mismatch``: range and the face it looks at) is pasted. 1 is
        the paper's uniform draw. A pasted object keeps its source's points, so a random source
        shows the wrong density and the wrong faces: with one labelled sequence of 20, 85 % of
        random sources had over 2x or under 0.5x the true object's points and the median turned
        the seen face by 99 degrees (benchmarks/results/semim_gradients.md).
    """

    gamma: float = 1.25
    probability: float = 0.5
    anchor: Anchor = "center"
    source_candidates: int = 1

    def __post_init__(self) -> None:
        if self.gamma < 1.0:
            raise ConfigError(f"MotionAugmentConfig.gamma must be >= 1, got {self.gamma}")
        if not 0.0 <= self.probability <= 1.0:
            raise ConfigError(f"MotionAugmentConfig.probability must be in [0, 1], got {self.probability}")
        if self.anchor not in ("center", "bottom"):
            raise ConfigError(f"MotionAugmentConfig.anchor must be 'center' or 'bottom', got {self.anchor!r}")
        if self.source_candidates < 1:
            raise ConfigError(f"MotionAugmentConfig.source_candidates must be >= 1, got {self.source_candidates}")


@dataclass(frozen=True)
class BoxedPair:
    """Two sweeps and the target's box in each: (P_t1, P_t2, B_t1, B_t2) of Alg. 1.

    points_1 / points_2: (N, C) / (M, C) float32, LiDAR frame; box_1 / box_2: (7,) float64.
    """

    points_1: np.ndarray
    points_2: np.ndarray
    box_1: np.ndarray
    box_2: np.ndarray


def viewing_mismatch(box_a: np.ndarray, box_b: np.ndarray) -> float:
    """How differently a sensor at the origin sees two (7,) boxes: |turn of the seen face| / pi +
    |log2 of the range ratio| (0: alike; a face turned half-way round, or twice the range, is 1).

    The seen face is the sensor's bearing in the box's frame; LiDAR point density falls with the
    range squared, so twice the range is about a quarter of the points.
    """
    ranges = [max(math.hypot(b[0], b[1]), 0.1) for b in (box_a, box_b)]
    return seen_face_turn(box_a, box_b) / math.pi + abs(math.log2(ranges[0] / ranges[1]))


def seen_face_turn(box_a: np.ndarray, box_b: np.ndarray) -> float:
    """|difference| in [0, pi] radians of the sensor's bearing in each (7,) box's frame: how far the
    face of the object that a sensor at the origin sees turns from one box to the other."""
    bearing = [math.atan2(b[1], b[0]) - b[6] for b in (box_a, box_b)]
    return abs(math.atan2(math.sin(bearing[0] - bearing[1]), math.cos(bearing[0] - bearing[1])))


def delete_points(points: np.ndarray, box: np.ndarray, gamma: float = 1.25) -> np.ndarray:
    """(N, C) points -> (M, C) the points outside ``box`` scaled by ``gamma`` (order kept)."""
    inside = points_in_box(points[:, :3], np.asarray(box, np.float64), scale=gamma)
    return points[~inside]


def cut_and_center(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """(N, C) points -> (K, C) float64 points inside ``box``, x, y, z in its canonical frame.

    The canonical frame has the box centre at the origin and its heading along +x, so the
    result can be placed into any other pose with ``box_to_world``.
    """
    box = np.asarray(box, np.float64)
    inside = points[points_in_box(points[:, :3], box)].astype(np.float64)
    inside[:, :3] = world_to_box(inside[:, :3], box)
    return inside


def resize_box(dest_box: np.ndarray, src_box: np.ndarray, anchor: Anchor = "center") -> np.ndarray:
    """(7,) destination pose with the source box's (w, l, h): the box that fits the pasted object.

    anchor "center" keeps the destination centre; "bottom" keeps the destination's bottom face
    height (the centre's z moves by half the height difference).
    """
    dest_box = np.asarray(dest_box, np.float64)
    src_box = np.asarray(src_box, np.float64)
    resized = dest_box.copy()
    resized[3:6] = src_box[3:6]
    if anchor == "bottom":
        resized[2] = dest_box[2] + (src_box[5] - dest_box[5]) / 2
    return resized


def paste(object_canonical: np.ndarray, points: np.ndarray, dest_box: np.ndarray) -> np.ndarray:
    """(K, C) object points in a box's canonical frame into (M, C) ``points`` at ``dest_box``'s pose.

    Returns (M + K, C) in the dtype of ``points``: ``points`` first, then the object moved by
    ``box_to_world(., dest_box)`` (only the box's centre and yaw matter). Extra channels of the
    object are kept; a narrower side is padded with zeros up to the wider one's channels.
    """
    channels = max(points.shape[1], object_canonical.shape[1])
    placed = np.zeros((len(object_canonical), channels), dtype=points.dtype)
    placed[:, :3] = box_to_world(object_canonical[:, :3], np.asarray(dest_box, np.float64))
    placed[:, 3 : object_canonical.shape[1]] = object_canonical[:, 3:]
    background = points
    if points.shape[1] < channels:
        background = np.zeros((len(points), channels), dtype=points.dtype)
        background[:, : points.shape[1]] = points
    return np.concatenate([background, placed], axis=0)


def delete_cut_paste(
    dest_points: np.ndarray,
    dest_box: np.ndarray,
    src_points: np.ndarray,
    src_box: np.ndarray,
    gamma: float = 1.25,
    anchor: Anchor = "center",
) -> tuple[np.ndarray, np.ndarray]:
    """One frame: the source object replaces the target of the destination frame.

    -> ((M + K, C) points: the background outside the gamma-scaled destination box, then the K
    source object points in the resized box's pose; (7,) resized box).
    """
    background = delete_points(dest_points, dest_box, gamma)
    resized = resize_box(dest_box, src_box, anchor)
    return paste(cut_and_center(src_points, src_box), background, resized), resized


def delete_cut_paste_pair(
    dest: BoxedPair, source: BoxedPair, gamma: float = 1.25, anchor: Anchor = "center"
) -> BoxedPair:
    """Alg. 1 lines 6-13: each destination frame gets the source object of the same position.

    dest: the unlabelled pair with its pseudo boxes (or a labelled pair with its ground truth
    for the GT-based variant); source: a labelled pair with the same frame interval.
    The boxes' RTM is the destination's (up to the z shift of anchor "bottom", the same in
    both frames when the source keeps one size).
    """
    points_1, box_1 = delete_cut_paste(
        dest.points_1, dest.box_1, source.points_1, source.box_1, gamma, anchor
    )
    points_2, box_2 = delete_cut_paste(
        dest.points_2, dest.box_2, source.points_2, source.box_2, gamma, anchor
    )
    return BoxedPair(points_1, points_2, box_1, box_2)
