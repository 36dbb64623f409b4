"""The data model: frames, sequences and tracks.

Frame: LiDAR frame (x forward, y left, z up), metres. Points are float32 (N, C) with
C >= 3: x, y, z, then extra channels (reflectance for KITTI and the simulator).
Box: float64 (7,) ``(x, y, z, w, l, h, yaw)``: centre, width (across), length (along the
heading), height, yaw about z in radians, all in the frame's LiDAR frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np

CATEGORIES: tuple[str, ...] = ("Car", "Van", "Pedestrian", "Cyclist")
"""Object categories that autolabel tracks (KITTI spelling)."""

BoxSource = Literal["ground_truth", "pseudo", "auto", "human_reviewed"]


@dataclass(frozen=True)
class Frame:
    """One LiDAR sweep.

    points: (N, C) float32, N may be 0 (a missing or empty sweep).
    timestamp: seconds.
    index: frame number within its sequence.
    pose: optional (4, 4) float64 LiDAR-to-world transform of the ego vehicle.
    """

    index: int
    points: np.ndarray
    timestamp: float
    pose: np.ndarray | None = None
    missing: bool = False

    def __post_init__(self) -> None:
        if self.points.ndim != 2 or self.points.shape[1] < 3:
            raise ValueError(f"frame {self.index}: points must be (N, C>=3), got {self.points.shape}")
        if self.points.dtype != np.float32:
            raise ValueError(f"frame {self.index}: points must be float32, got {self.points.dtype}")

    @property
    def xyz(self) -> np.ndarray:
        """(N, 3) float32 view of the coordinates."""
        return self.points[:, :3]


class FrameSource(Protocol):
    """Random access to a sequence's frames (lazy readers implement this)."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int) -> Frame: ...


@dataclass(frozen=True)
class Sequence:
    """A LiDAR sequence: a name and its frames in time order (frame i has index i).

    ``frames`` is any FrameSource, so a reader can load sweeps lazily.
    """

    name: str
    frames: FrameSource | SequenceABC[Frame]

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self) -> Iterator[Frame]:
        for i in range(len(self.frames)):
            yield self.frames[i]


@dataclass(frozen=True)
class Track:
    """One object's boxes over frames of a sequence.

    frames: (T,) int64 frame indices, strictly increasing.
    boxes: (T, 7) float64 boxes in each frame's LiDAR frame.
    scores: optional (T,) float64 per-frame confidence in [0, 1].
    source: where the boxes came from; run_id / model_id: provenance, when known.
    """

    track_id: int
    category: str
    frames: np.ndarray
    boxes: np.ndarray
    scores: np.ndarray | None = None
    source: BoxSource = "ground_truth"
    run_id: str | None = None
    model_id: str | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        n = len(self.frames)
        if self.boxes.shape != (n, 7):
            raise ValueError(f"track {self.track_id}: boxes must be ({n}, 7), got {self.boxes.shape}")
        if self.scores is not None and self.scores.shape != (n,):
            raise ValueError(f"track {self.track_id}: scores must be ({n},), got {self.scores.shape}")
        if n > 1 and np.any(np.diff(self.frames) <= 0):
            raise ValueError(f"track {self.track_id}: frames must be strictly increasing")

    def __len__(self) -> int:
        return len(self.frames)

    def box_at(self, frame: int) -> np.ndarray | None:
        """The (7,) box in ``frame``, or None when the track has no box there."""
        pos = np.searchsorted(self.frames, frame)
        if pos < len(self.frames) and self.frames[pos] == frame:
            return self.boxes[pos]
        return None


@dataclass(frozen=True)
class LabelledSequence:
    """A sequence with its tracks (ground truth, pseudo labels or predictions)."""

    sequence: Sequence
    tracks: tuple[Track, ...]
