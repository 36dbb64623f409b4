"""KITTI tracking layout: read and write sweeps, labels and calibrations.

Layout under ``root`` (the devkit's ``training/`` folder)::

    velodyne/SEQ/FFFFFF.bin   float32 x y z reflectance, LiDAR frame, metres
    label_02/SEQ.txt          frame track_id type truncated occluded alpha left top right bottom
                              height width length x y z rotation_y [score]  (rectified camera frame)
    calib/SEQ.txt             see autolabel.data.kitti_calib
    times/SEQ.txt             optional, ours: one timestamp (s) per frame; else frame * 0.1 s

Labels come back as LiDAR-frame Tracks (centre, w l h, yaw). A sweep file missing inside the
frame range (KITTI sequence 0001 lacks sweeps 177-180) is a Frame with no points and
``missing=True``; non-finite points are dropped, counted and logged.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from pathlib import Path
from typing import NamedTuple

import numpy as np

from autolabel.data.kitti_calib import (
    Calib,
    camera_to_lidar_boxes,
    image_boxes,
    lidar_to_camera_boxes,
    observation_angle,
    read_calib,
    write_bytes_atomic,
    write_calib,
    write_text_atomic,
)
from autolabel.data.types import Frame, LabelledSequence, Sequence, Track
from autolabel.errors import InputError

logger = logging.getLogger(__name__)

KITTI_TYPES: tuple[str, ...] = (
    "Car", "Van", "Truck", "Pedestrian", "Person", "Person_sitting", "Cyclist", "Tram", "Misc",
)  # fmt: skip
"""Object types of KITTI labels ("Person" is the tracking benchmark's "Person_sitting")."""
DONT_CARE = "DontCare"
FRAME_PERIOD_S = 0.1
"""KITTI's Velodyne spins at 10 Hz."""
_POINT_BYTES = 16  # 4 float32 per point


class SweepReadResult(NamedTuple):
    """One .bin sweep: points (N, 4) float32 (x, y, z, reflectance), finite only, and how
    many non-finite rows were dropped."""

    points: np.ndarray
    dropped: int


def read_velodyne(path: str | Path) -> SweepReadResult:
    """Read a KITTI .bin sweep; InputError when it is missing or its size is not N * 16 bytes."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise InputError(path, f"cannot read sweep: {exc}") from exc
    if size % _POINT_BYTES:
        raise InputError(path, f"size {size} bytes is not a multiple of 16 (4 float32 per point); truncated?")
    points = np.fromfile(path, dtype="<f4").astype(np.float32, copy=False).reshape(-1, 4)
    finite = np.isfinite(points).all(axis=1)
    dropped = int(len(points) - finite.sum())
    if dropped:
        points = points[finite]
    return SweepReadResult(points, dropped)


class KittiFrames:
    """Lazy FrameSource over ``velodyne/SEQ``: each ``[i]`` reads sweep i from disk.

    Length: max(last sweep + 1, number of timestamps, ``min_frames``); sweeps missing in that
    range read as ``missing`` frames. ``dropped_points`` maps frame index -> non-finite points
    dropped, filled as frames are read.
    """

    def __init__(self, root: str | Path, seq: str, min_frames: int = 0) -> None:
        self.folder = Path(root) / "velodyne" / seq
        self.present = frozenset(_sweep_indices(self.folder))
        times_path = Path(root) / "times" / f"{seq}.txt"
        self.times = _read_times(times_path)
        n_times = len(self.times) if self.times is not None else 0
        self.n_frames = max(max(self.present, default=-1) + 1, n_times, min_frames)
        if self.times is not None and n_times < self.n_frames:
            raise InputError(times_path, f"{n_times} timestamps for {self.n_frames} frames")
        self.dropped_points: dict[int, int] = {}

    def __len__(self) -> int:
        return self.n_frames

    def __getitem__(self, index: int) -> Frame:
        if not -self.n_frames <= index < self.n_frames:
            raise IndexError(f"frame {index} out of range for {self.n_frames} frames")
        index = int(index) % self.n_frames
        timestamp = float(self.times[index]) if self.times is not None else index * FRAME_PERIOD_S
        if index not in self.present:
            return Frame(index, np.zeros((0, 4), np.float32), timestamp, missing=True)
        points, dropped = read_velodyne(self.folder / f"{index:06d}.bin")
        if dropped:
            self.dropped_points[index] = dropped
            logger.warning("%s: dropped %d non-finite points", self.folder / f"{index:06d}.bin", dropped)
        return Frame(index, points, timestamp)

    @property
    def missing_frames(self) -> tuple[int, ...]:
        """Frame indices in range whose sweep file does not exist."""
        return tuple(i for i in range(self.n_frames) if i not in self.present)


def list_kitti_sequences(root: str | Path) -> list[str]:
    """Sorted names of the sequences under root that have sweeps or labels."""
    root = Path(root)
    names = {p.name for p in (root / "velodyne").glob("*") if p.is_dir()}
    names |= {p.stem for p in (root / "label_02").glob("*.txt")}
    return sorted(names)


def read_kitti_sequence(root: str | Path, seq: str) -> LabelledSequence:
    """Sequence ``seq`` under root with its ground-truth tracks (none without a label file).

    Frames: max(last sweep, last labelled frame, timestamps) + 1, read lazily (KittiFrames).
    The calib is read only when there are labels to convert.
    """
    root = Path(root)
    label_path = root / "label_02" / f"{seq}.txt"
    if not (root / "velodyne" / seq).is_dir() and not label_path.is_file():
        raise InputError(root, f"no KITTI sequence {seq!r} (neither velodyne/{seq}/ nor label_02/{seq}.txt)")
    tracks: list[Track] = []
    if label_path.is_file():
        tracks = read_labels(label_path, read_calib(root / "calib" / f"{seq}.txt"))
    last_label = max((int(t.frames[-1]) for t in tracks), default=-1)
    frames = KittiFrames(root, seq, min_frames=last_label + 1)
    return LabelledSequence(Sequence(seq, frames), tuple(tracks))


class _Row(NamedTuple):
    frame: int
    track_id: int
    kind: str
    truncated: float
    occluded: int
    camera_box: tuple[float, ...]  # h w l x y z rotation_y
    score: float | None
    line: int


def read_labels(path: str | Path, calib: Calib) -> list[Track]:
    """Read a label_02 file into LiDAR-frame Tracks, sorted by track id, DontCare skipped.

    Each Track keeps ``extras["truncated"]`` (float64) and ``extras["occluded"]`` (int64) per frame;
    an 18th column fills ``scores``. Raises InputError naming file:line for a wrong column count,
    a non-numeric field, an unknown type, a repeated (frame, track) or a track changing type.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read labels: {exc}") from exc
    by_track: dict[int, list[_Row]] = {}
    for line_no, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        row = _parse_row(path, line, line_no)
        if row is None:
            continue
        rows = by_track.setdefault(row.track_id, [])
        if rows and rows[0].kind != row.kind:
            raise InputError(
                path,
                f"track {row.track_id} is {rows[0].kind} on line {rows[0].line}, {row.kind} here",
                line=line_no,
            )
        rows.append(row)
    return [_track_from_rows(path, track_id, rows, calib) for track_id, rows in sorted(by_track.items())]


def _parse_row(path: Path, line: str, line_no: int) -> _Row | None:
    fields = line.split()
    if len(fields) not in (17, 18):
        raise InputError(path, f"expected 17 or 18 columns, got {len(fields)}", line=line_no)
    kind = fields[2]
    if kind == DONT_CARE:
        return None
    if kind not in KITTI_TYPES:
        raise InputError(
            path, f"unknown type {kind!r}; expected one of {', '.join(KITTI_TYPES)}", line=line_no
        )
    try:
        frame, track_id, occluded = int(fields[0]), int(fields[1]), int(fields[4])
        # truncated, alpha, left top right bottom, h w l, x y z, rotation_y [, score]
        numbers = [float(v) for v in (fields[3], *fields[5:])]
    except ValueError as exc:
        raise InputError(path, f"non-numeric field ({exc})", line=line_no) from exc
    if not np.all(np.isfinite(numbers)):
        raise InputError(path, "non-finite value", line=line_no)
    if frame < 0 or track_id < 0:
        raise InputError(path, f"negative frame {frame} or track id {track_id}", line=line_no)
    if min(numbers[6:9]) <= 0:
        raise InputError(path, f"box size h w l must be positive, got {numbers[6:9]}", line=line_no)
    score = numbers[13] if len(numbers) == 14 else None
    return _Row(frame, track_id, kind, numbers[0], occluded, tuple(numbers[6:13]), score, line_no)


def _track_from_rows(path: Path, track_id: int, rows: list[_Row], calib: Calib) -> Track:
    rows = sorted(rows, key=lambda r: r.frame)
    for before, after in zip(rows, rows[1:], strict=False):
        if before.frame == after.frame:
            raise InputError(
                path,
                f"track {track_id} appears twice in frame {after.frame} (also line {before.line})",
                line=after.line,
            )
    with_score = [r.score is not None for r in rows]
    if any(with_score) and not all(with_score):
        bad = rows[with_score.index(not with_score[0])]
        raise InputError(path, f"track {track_id} has a score on some lines only", line=bad.line)
    camera = np.array([r.camera_box for r in rows], dtype=np.float64)
    return Track(
        track_id=track_id,
        category=rows[0].kind,
        frames=np.array([r.frame for r in rows], dtype=np.int64),
        boxes=camera_to_lidar_boxes(camera[:, 0:3], camera[:, 3:6], camera[:, 6], calib),
        scores=np.array([r.score for r in rows], dtype=np.float64) if all(with_score) else None,
        extras={
            "truncated": np.array([r.truncated for r in rows], dtype=np.float64),
            "occluded": np.array([r.occluded for r in rows], dtype=np.int64),
        },
    )


def format_labels(tracks: Iterable[Track], calib: Calib) -> str:
    """KITTI label text for ``tracks``: lines sorted by frame then track id.

    17 columns, plus the score for tracks that have scores. alpha and the image-2 box are
    computed from the 3D box (-1s without P2); truncated/occluded come from ``extras`` (else 0).
    """
    keyed: list[tuple[int, int, str]] = []
    for track in tracks:
        if track.category not in KITTI_TYPES:
            raise ValueError(f"track {track.track_id}: category {track.category!r} is not a KITTI type")
        if track.track_id < 0:
            raise ValueError(f"track id {track.track_id} is negative (KITTI reserves -1 for DontCare)")
        n = len(track)
        hwl, location, rotation_y = lidar_to_camera_boxes(track.boxes, calib)
        alpha = observation_angle(location, rotation_y)
        image = image_boxes(track.boxes, calib)
        truncated = _extra(track, "truncated", n)
        occluded = _extra(track, "occluded", n).astype(np.int64)
        for i in range(n):
            numbers = (alpha[i], *image[i], *hwl[i], *location[i], rotation_y[i])
            text = (
                f"{track.frames[i]} {track.track_id} {track.category} {truncated[i]:g} {occluded[i]} "
                + " ".join(f"{v:.6f}" for v in numbers)
            )
            if track.scores is not None:
                text += f" {track.scores[i]:.6f}"
            keyed.append((int(track.frames[i]), track.track_id, text))
    keyed.sort(key=lambda k: (k[0], k[1]))
    return "".join(text + "\n" for _, _, text in keyed)


def write_labels(path: str | Path, tracks: Iterable[Track], calib: Calib) -> None:
    """Write ``tracks`` as a label_02 file (see format_labels), atomically."""
    write_text_atomic(Path(path), format_labels(tracks, calib))


def write_kitti_sequence(
    root: str | Path, name: str, frames: Iterable[Frame], tracks: Iterable[Track], calib: Calib
) -> None:
    """Write a sequence as velodyne/NAME/*.bin, label_02/NAME.txt, calib/NAME.txt, times/NAME.txt.

    Sweeps are written as x y z reflectance (a 3-channel frame gets reflectance 0, channels after
    the fourth are not stored); a ``missing`` frame gets no file, so it reads back as missing.
    Stale .bin files left in velodyne/NAME by an earlier write are removed. Every file is written
    through a temporary file and os.replace.
    """
    root = Path(root)
    folder = root / "velodyne" / name
    folder.mkdir(parents=True, exist_ok=True)
    times: dict[int, float] = {}
    written: set[int] = set()
    for frame in frames:
        times[frame.index] = frame.timestamp
        if frame.missing:
            continue
        points = np.zeros((len(frame.points), 4), dtype="<f4")
        channels = min(frame.points.shape[1], 4)
        points[:, :channels] = frame.points[:, :channels]
        write_bytes_atomic(folder / f"{frame.index:06d}.bin", points.tobytes())
        written.add(frame.index)
    for stale in set(_sweep_indices(folder)) - written:
        (folder / f"{stale:06d}.bin").unlink()
    n_frames = max(times, default=-1) + 1
    lines = [f"{times.get(i, i * FRAME_PERIOD_S):.9f}\n" for i in range(n_frames)]
    write_text_atomic(root / "times" / f"{name}.txt", "".join(lines))
    write_calib(root / "calib" / f"{name}.txt", calib)
    write_labels(root / "label_02" / f"{name}.txt", tracks, calib)


def _extra(track: Track, key: str, n: int) -> np.ndarray:
    values = track.extras.get(key)
    if values is None or len(values) != n:
        return np.zeros(n)
    return np.asarray(values)


def _sweep_indices(folder: Path) -> list[int]:
    return sorted(int(p.stem) for p in folder.glob("*.bin") if p.stem.isdigit())


def _read_times(path: Path) -> np.ndarray | None:
    if not path.is_file():
        return None
    values = []
    for line_no, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values.append(float(line))
        except ValueError as exc:
            raise InputError(path, f"timestamp is not a number: {line.strip()!r}", line=line_no) from exc
    return np.array(values, dtype=np.float64)
