"""Argoverse 2 sensor-dataset logs: LiDAR sweeps and 3D cuboids as Frames and Tracks.

Layout of one log folder (named by its log id)::

    sensors/lidar/<timestamp_ns>.feather   Arrow IPC (feather v2): x y z (float16, metres, ego-vehicle
                                           frame: x forward, y left, z up), intensity (uint8), ...
    annotations.feather                    one cuboid per (timestamp_ns, track_uuid): category,
                                           length_m width_m height_m, qw qx qy qz, tx_m ty_m tz_m
                                           (centre, ego frame at that timestamp), num_interior_pts
    city_SE3_egovehicle.feather            optional: ego pose per timestamp_ns (qw.. tz_m), ego -> city

Frame i is the i-th sweep in timestamp order, read lazily: points (N, 4) float32 x y z intensity in
the ego frame of that sweep (which is the product's LiDAR frame convention), timestamp in seconds,
pose the (4, 4) ego-to-city transform. Annotations at timestamps without a sweep are ignored; a
sweep without annotations is an InputError. Cuboids are yaw-only rotations: the box is
``(tx, ty, tz, width, length, height, yaw)`` with yaw = atan2(2(qw qz + qx qy), 1 - 2(qy² + qz²)).

Tracks: ``track_id`` is the rank of the track_uuid among the sorted distinct uuids of the whole
annotations.feather (so it does not depend on which sweeps are present); ``Av2Log.track_uuids``
maps it back. Categories map onto KITTI's spelling (AV2_TO_KITTI); every cuboid is kept, so an
object outside Car/Van/Pedestrian/Cyclist becomes Truck, Tram or Misc, which the trackers skip.
BICYCLE and MOTORCYCLE are the vehicle without its rider (AV2 labels the rider separately as
BICYCLIST / MOTORCYCLIST, usually a parked bike), so they are Misc and the riders are Cyclist.
The original category survives in ``Av2Log.av2_categories`` and, per box, as
``extras["av2_category"]`` (its index in AV2_CATEGORIES), which the store keeps; the annotation's
``extras["num_interior_pts"]`` is kept too.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.feather as feather

from autolabel.data.types import Frame, LabelledSequence, Sequence, Track
from autolabel.errors import InputError

logger = logging.getLogger(__name__)

AV2_CATEGORIES: tuple[str, ...] = (
    "ANIMAL", "ARTICULATED_BUS", "BICYCLE", "BICYCLIST", "BOLLARD", "BOX_TRUCK", "BUS",
    "CONSTRUCTION_BARREL", "CONSTRUCTION_CONE", "DOG", "LARGE_VEHICLE", "MESSAGE_BOARD_TRAILER",
    "MOBILE_PEDESTRIAN_CROSSING_SIGN", "MOTORCYCLE", "MOTORCYCLIST", "OFFICIAL_SIGNALER", "PEDESTRIAN",
    "RAILED_VEHICLE", "REGULAR_VEHICLE", "SCHOOL_BUS", "SIGN", "STOP_SIGN", "STROLLER",
    "TRAFFIC_LIGHT_TRAILER", "TRUCK", "TRUCK_CAB", "VEHICULAR_TRAILER", "WHEELCHAIR", "WHEELED_DEVICE",
    "WHEELED_RIDER",
)  # fmt: skip
"""The 30 annotation categories of the AV2 sensor dataset, sorted (``extras["av2_category"]`` indexes it)."""
AV2_TO_KITTI: dict[str, str] = {
    "REGULAR_VEHICLE": "Car",
    **dict.fromkeys(("LARGE_VEHICLE", "BOX_TRUCK"), "Van"),
    **dict.fromkeys(
        ("TRUCK", "TRUCK_CAB", "VEHICULAR_TRAILER", "BUS", "SCHOOL_BUS", "ARTICULATED_BUS"), "Truck"
    ),
    **dict.fromkeys(("PEDESTRIAN", "OFFICIAL_SIGNALER"), "Pedestrian"),
    **dict.fromkeys(("BICYCLIST", "MOTORCYCLIST", "WHEELED_RIDER"), "Cyclist"),
    "RAILED_VEHICLE": "Tram",
}
"""AV2 category -> the product's (KITTI) category; every other AV2 category is ``MISC``."""
MISC = "Misc"
AV2_CHANNELS: tuple[str, ...] = ("x", "y", "z", "intensity")
LIDAR_DIR = Path("sensors") / "lidar"
ANNOTATIONS_FILE = "annotations.feather"
POSES_FILE = "city_SE3_egovehicle.feather"
_POSE_COLUMNS = ("qw", "qx", "qy", "qz", "tx_m", "ty_m", "tz_m")
_ANNOTATION_COLUMNS = (
    "timestamp_ns", "track_uuid", "category", "length_m", "width_m", "height_m", *_POSE_COLUMNS,
    "num_interior_pts",
)  # fmt: skip


def av2_category(category: str) -> str:
    """The product's category for an AV2 one (see AV2_TO_KITTI)."""
    return AV2_TO_KITTI.get(category, MISC)


def quaternion_yaw(qw: np.ndarray, qx: np.ndarray, qy: np.ndarray, qz: np.ndarray) -> np.ndarray:
    """Yaw about z (radians, in [-pi, pi]) of quaternions (w, x, y, z), elementwise.

    atan2(2(qw qz + qx qy), 1 - 2(qy² + qz²)) for unit quaternions; the 1 is |q|², so any non-zero
    scale gives the same yaw. For a yaw-only rotation (qx = qy = 0) it is the rotation angle.
    """
    norm2 = qw * qw + qx * qx + qy * qy + qz * qz
    return np.arctan2(2.0 * (qw * qz + qx * qy), norm2 - 2.0 * (qy * qy + qz * qz))


def quaternion_matrix(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """(3, 3) rotation matrix of the quaternion (w, x, y, z), normalised first."""
    qw, qx, qy, qz = np.array([qw, qx, qy, qz], dtype=np.float64) / np.linalg.norm([qw, qx, qy, qz])
    return np.array(
        [
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ]
    )


def is_av2_log(folder: Path) -> bool:
    """Whether ``folder`` looks like one AV2 log (sensors/lidar/ or annotations.feather)."""
    return (folder / LIDAR_DIR).is_dir() or (folder / ANNOTATIONS_FILE).is_file()


def list_av2_logs(src: str | Path) -> list[Path]:
    """``src`` itself when it is a log, else its sub-folders that are logs, sorted by log id."""
    src = Path(src)
    if is_av2_log(src):
        return [src]
    return sorted(p for p in src.iterdir() if p.is_dir() and is_av2_log(p)) if src.is_dir() else []


def _feather_columns(path: Path, what: str) -> list[str]:
    """Column names of a feather (Arrow IPC) file, read from its footer only."""
    if not path.is_file():
        raise InputError(path, f"missing {what} file")
    try:
        with pa.memory_map(str(path)) as source:
            return pa.ipc.open_file(source).schema.names
    except (pa.ArrowException, OSError, UnicodeDecodeError) as exc:  # a damaged footer's names are not text
        raise InputError(path, f"cannot read {what} as a feather (Arrow IPC) file: {_first_line(exc)}") from exc


def _check_columns(path: Path, columns: tuple[str, ...], what: str) -> None:
    names = _feather_columns(path, what)
    missing = [c for c in columns if c not in names]
    if missing:
        raise InputError(path, f"{what} lacks column(s) {', '.join(missing)} (has {', '.join(names)})")


def _read_table(path: Path, columns: tuple[str, ...], what: str) -> pa.Table:
    """The ``columns`` of a feather file; InputError naming it when unreadable or a column is missing."""
    _check_columns(path, columns, what)
    try:
        table = feather.read_table(path, columns=list(columns), memory_map=False)
        # Arrow does not check the data it reads (a damaged string column's offsets crash the
        # process when its values are read): check every buffer here, while it is an error.
        table.validate(full=True)
        return table
    except (pa.ArrowException, OSError) as exc:
        raise InputError(path, f"cannot read {what} as a feather (Arrow IPC) file: {_first_line(exc)}") from exc


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _numbers(table: pa.Table, path: Path, names: tuple[str, ...]) -> np.ndarray:
    try:
        values = np.column_stack([table.column(n).to_numpy(zero_copy_only=False) for n in names])
        values = values.astype(np.float64)
    except (pa.ArrowException, TypeError, ValueError) as exc:
        raise InputError(path, f"columns {', '.join(names)} must be numeric ({exc})") from exc
    if not np.isfinite(values).all():
        row = int(np.flatnonzero(~np.isfinite(values).all(axis=1))[0])
        raise InputError(path, f"non-finite value in row {row} of {', '.join(names)}")
    return values


def read_sweep(path: str | Path) -> tuple[np.ndarray, int]:
    """One sweep file: ((N, 4) float32 finite x y z intensity in the ego frame, non-finite rows dropped)."""
    path = Path(path)
    table = _read_table(path, AV2_CHANNELS, "LiDAR sweep")
    try:
        points = np.column_stack([table.column(c).to_numpy(zero_copy_only=False) for c in AV2_CHANNELS])
    except (pa.ArrowException, TypeError, ValueError) as exc:
        raise InputError(path, f"sweep columns must be numeric ({exc})") from exc
    points = points.astype(np.float32).reshape(-1, len(AV2_CHANNELS))
    finite = np.isfinite(points).all(axis=1)
    dropped = int(len(points) - finite.sum())
    return (points[finite] if dropped else points), dropped


class Av2Frames:
    """Lazy FrameSource over a log's sweeps (timestamp order); ``[i]`` reads sweep i from disk.

    Every file's schema is checked when the log is opened (a truncated file or a missing column
    fails then, not half-way through an ingest). ``dropped_points``: frame -> non-finite points dropped.
    """

    def __init__(self, paths: list[Path], timestamps_ns: np.ndarray, poses: np.ndarray | None) -> None:
        self.paths = paths
        self.timestamps_ns = timestamps_ns
        self.poses = poses
        self.dropped_points: dict[int, int] = {}
        for path in paths:
            _check_columns(path, AV2_CHANNELS, "LiDAR sweep")

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, index: int) -> Frame:
        if not -len(self) <= index < len(self):
            raise IndexError(f"frame {index} out of range for {len(self)} frames")
        index = int(index) % len(self)
        points, dropped = read_sweep(self.paths[index])
        if dropped:
            self.dropped_points[index] = dropped
            logger.warning("%s: dropped %d non-finite points", self.paths[index], dropped)
        pose = None if self.poses is None else self.poses[index].copy()
        return Frame(index, points, int(self.timestamps_ns[index]) * 1e-9, pose=pose)


@dataclass(frozen=True)
class Av2Log(LabelledSequence):
    """One AV2 log as a LabelledSequence, with what maps it back to the source.

    track_uuids / av2_categories: track_id -> the AV2 track_uuid / the original AV2 category.
    sweep_timestamps_ns: (T,) int64, frame i's sweep file stem.
    """

    track_uuids: dict[int, str] = field(default_factory=dict)
    av2_categories: dict[int, str] = field(default_factory=dict)
    sweep_timestamps_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def read_av2_log(log_dir: str | Path) -> Av2Log:
    """The log at ``log_dir`` (named by its folder): sweeps read lazily, every cuboid on a sweep.

    Raises InputError naming the file for a missing or unreadable feather file, a missing column,
    a non-numeric sweep name, a sweep without annotations, an unknown category, a repeated
    (timestamp, track) or a track changing category.
    """
    log_dir = Path(log_dir)
    lidar = log_dir / LIDAR_DIR
    if not lidar.is_dir():
        raise InputError(log_dir, f"not an Argoverse 2 log: no {LIDAR_DIR}/ folder")
    paths = sorted(lidar.glob("*.feather"))
    for path in paths:
        if not path.stem.isdigit():
            raise InputError(path, "sweep file name is not a timestamp in nanoseconds")
    paths.sort(key=lambda p: int(p.stem))
    if not paths:
        raise InputError(lidar, "no .feather sweeps in this folder")
    stamps = np.array([int(p.stem) for p in paths], dtype=np.int64)
    tracks, uuids, categories = _read_annotations(log_dir / ANNOTATIONS_FILE, stamps, lidar)
    frames = Av2Frames(paths, stamps, _read_poses(log_dir / POSES_FILE, stamps))
    return Av2Log(Sequence(log_dir.name, frames), tracks, uuids, categories, stamps)


def _read_annotations(
    path: Path, stamps: np.ndarray, lidar: Path
) -> tuple[tuple[Track, ...], dict[int, str], dict[int, str]]:
    table = _read_table(path, _ANNOTATION_COLUMNS, "annotations")
    numbers = _numbers(table, path, ("length_m", "width_m", "height_m", *_POSE_COLUMNS, "num_interior_pts"))
    if table.column("timestamp_ns").null_count:
        raise InputError(path, "timestamp_ns is empty in some rows")
    times = table.column("timestamp_ns").to_numpy(zero_copy_only=False).astype(np.int64)
    uuids = np.asarray(table.column("track_uuid").to_pylist(), dtype=object)
    kinds = np.asarray(table.column("category").to_pylist(), dtype=object)
    if any(not isinstance(u, str) for u in uuids):
        raise InputError(path, "track_uuid must be a string in every row")
    all_uuids = sorted(set(uuids.tolist()))
    rows = np.flatnonzero(np.isin(times, stamps))
    unlabelled = sorted(set(stamps.tolist()) - set(times[rows].tolist()))
    if unlabelled:
        raise InputError(path, f"no cuboid at the timestamp of sweep {lidar / f'{unlabelled[0]}.feather'}")
    unknown = sorted({str(k) for k in kinds[rows]} - set(AV2_CATEGORIES))
    if unknown:
        raise InputError(path, f"unknown category {unknown[0]!r}; expected one of {', '.join(AV2_CATEGORIES)}")
    length, width, height, qw, qx, qy, qz, tx, ty, tz, interior = numbers[rows].T
    if min(length.min(), width.min(), height.min()) <= 0:
        raise InputError(path, "cuboid sizes length_m width_m height_m must be positive")
    if np.any(qw * qw + qx * qx + qy * qy + qz * qz < 1e-12):
        raise InputError(path, "a cuboid rotation qw qx qy qz is the zero quaternion")
    boxes = np.column_stack([tx, ty, tz, width, length, height, quaternion_yaw(qw, qx, qy, qz)])
    frame_of = np.searchsorted(stamps, times[rows])
    rank = {u: i for i, u in enumerate(all_uuids)}
    by_track: dict[str, list[int]] = {}
    for k, uuid in enumerate(uuids[rows].tolist()):
        by_track.setdefault(uuid, []).append(k)
    tracks: list[Track] = []
    names: dict[int, str] = {}
    originals: dict[int, str] = {}
    for uuid in sorted(by_track, key=rank.__getitem__):
        ks = np.array(sorted(by_track[uuid], key=lambda k: frame_of[k]))
        frames = frame_of[ks].astype(np.int64)
        if len(frames) > 1 and np.any(np.diff(frames) == 0):
            raise InputError(path, f"track {uuid} has two cuboids at one timestamp")
        kind = {str(k) for k in kinds[rows][ks]}
        if len(kind) > 1:
            raise InputError(path, f"track {uuid} changes category: {', '.join(sorted(kind))}")
        original = kind.pop()
        track_id = rank[uuid]
        names[track_id], originals[track_id] = uuid, original
        code = float(AV2_CATEGORIES.index(original))
        tracks.append(
            Track(
                track_id=track_id,
                category=av2_category(original),
                frames=frames,
                boxes=boxes[ks],
                extras={"av2_category": np.full(len(ks), code), "num_interior_pts": interior[ks].copy()},
            )
        )
    return tuple(tracks), names, originals


def _read_poses(path: Path, stamps: np.ndarray) -> np.ndarray | None:
    """(T, 4, 4) ego-to-city transforms at the sweep timestamps; None without a pose file."""
    if not path.is_file():
        return None
    table = _read_table(path, ("timestamp_ns", *_POSE_COLUMNS), "ego poses")
    values = _numbers(table, path, _POSE_COLUMNS)
    times = table.column("timestamp_ns").to_numpy(zero_copy_only=False).astype(np.int64)
    row_of = {int(t): i for i, t in enumerate(times)}
    poses = np.tile(np.eye(4), (len(stamps), 1, 1))
    for i, stamp in enumerate(stamps.tolist()):
        if stamp not in row_of:
            raise InputError(path, f"no ego pose at sweep timestamp {stamp}")
        qw, qx, qy, qz, tx, ty, tz = values[row_of[stamp]]
        poses[i, :3, :3] = quaternion_matrix(qw, qx, qy, qz)
        poses[i, :3, 3] = (tx, ty, tz)
    return poses
