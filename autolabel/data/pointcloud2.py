"""Decode packed point buffers (sensor_msgs/PointCloud2, foxglove.PointCloud) into (N, C) float32.

Both formats describe each point as named fields at byte offsets inside a fixed-size record.
The whole buffer is read at once through a numpy structured dtype with explicit offsets, so
padding, mixed types and FLOAT64 fields that are not 8-byte aligned cost nothing special,
and no Python code runs per point.

Output channels: x, y, z, then ``intensity`` (or ``reflectivity`` where a cloud has no
intensity field) when present, in the sensor frame the message names, metres.
Rows with a NaN or infinite value, and rows at exactly (0, 0, 0) (Ouster and Velodyne
drivers write those for "no return"), are dropped and counted separately.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from autolabel.errors import InputError

# sensor_msgs/PointField datatype constants -> numpy kind (byte order added later).
ROS_POINTFIELD_TYPES: dict[int, str] = {
    1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"
}
# foxglove.NumericType: a different numbering from ROS (UINT8 = 1, INT8 = 2, ...).
FOXGLOVE_NUMERIC_TYPES: dict[int, str] = {
    1: "u1", 2: "i1", 3: "u2", 4: "i2", 5: "u4", 6: "i4", 7: "f4", 8: "f8"
}
NUMERIC_TYPE_NAMES: dict[str, int] = {
    "UINT8": 1, "INT8": 2, "UINT16": 3, "INT16": 4, "UINT32": 5, "INT32": 6, "FLOAT32": 7, "FLOAT64": 8
}
"""foxglove.NumericType by name: some JSON writers spell enums as strings."""
INTENSITY_FIELDS: tuple[str, ...] = ("intensity", "reflectivity")
"""Extra channel names looked for, in order of preference; the first present is kept."""


class RosPointField(Protocol):
    """What ROS 1 and ROS 2 decoders both give for a sensor_msgs/PointField."""

    name: str
    offset: int
    datatype: int
    count: int


@dataclass(frozen=True)
class FieldLayout:
    """One named field of a packed point: numpy kind ('f4', 'u2', ...), byte offset, element count."""

    name: str
    offset: int
    kind: str
    count: int = 1


@dataclass(frozen=True)
class DecodedCloud:
    """A decoded cloud: points (N, C) float32 with ``channels`` naming its columns.

    raw_points: points in the message (height * width); dropped_nonfinite / dropped_zero:
    rows removed for a NaN/inf value and for lying at exactly (0, 0, 0).
    """

    points: np.ndarray
    channels: tuple[str, ...]
    raw_points: int
    dropped_nonfinite: int
    dropped_zero: int


def ros_field_layouts(fields: Iterable[RosPointField]) -> list[FieldLayout]:
    """Field layouts of a PointCloud2's ``fields``; unknown datatypes are an InputError."""
    layouts = []
    for field in fields:
        kind = ROS_POINTFIELD_TYPES.get(int(field.datatype))
        if kind is None:
            raise InputError(None, f"PointField {field.name!r} has unknown datatype {field.datatype}")
        # count 0 appears in some drivers' output and means 1 in practice.
        layouts.append(FieldLayout(field.name, int(field.offset), kind, max(int(field.count), 1)))
    return layouts


def foxglove_field_layouts(fields: Iterable[tuple[str, int, int | str]]) -> list[FieldLayout]:
    """Field layouts of a foxglove.PointCloud's ``fields`` given as (name, offset, NumericType)."""
    layouts = []
    for name, offset, numeric_type in fields:
        number = NUMERIC_TYPE_NAMES.get(numeric_type, 0) if isinstance(numeric_type, str) else numeric_type
        kind = FOXGLOVE_NUMERIC_TYPES.get(int(number))
        if kind is None:
            raise InputError(None, f"PackedElementField {name!r} has unknown NumericType {numeric_type}")
        layouts.append(FieldLayout(name, int(offset), kind))
    return layouts


def point_dtype(layouts: list[FieldLayout], point_step: int, big_endian: bool) -> np.dtype:
    """Structured dtype of one point record: explicit offsets, itemsize = ``point_step`` bytes."""
    order = ">" if big_endian else "<"
    names: list[str] = []
    formats: list[object] = []
    offsets: list[int] = []
    for layout in layouts:
        if layout.name in names:
            raise InputError(None, f"field {layout.name!r} appears twice")
        element = np.dtype(order + layout.kind)
        end = layout.offset + element.itemsize * layout.count
        if layout.offset < 0 or end > point_step:
            raise InputError(
                None,
                f"field {layout.name!r} spans bytes {layout.offset}..{end} but a point is {point_step} bytes",
            )
        names.append(layout.name)
        formats.append(element if layout.count == 1 else (element, (layout.count,)))
        offsets.append(layout.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step})


def decode_points(
    data: bytes | bytearray | memoryview,
    layouts: list[FieldLayout],
    height: int,
    width: int,
    point_step: int,
    row_step: int | None = None,
    big_endian: bool = False,
) -> DecodedCloud:
    """Decode ``height`` rows of ``width`` points, each row ``row_step`` bytes (padding skipped).

    Raises InputError (without a path; the caller adds it) for a cloud lacking x, y or z,
    fields outside the point, or a buffer shorter than the layout needs.
    """
    names = [layout.name for layout in layouts]
    missing = [axis for axis in ("x", "y", "z") if axis not in names]
    if missing:
        present = ", ".join(names) or "none"
        raise InputError(None, f"point cloud lacks field(s) {', '.join(missing)} (its fields: {present})")
    if point_step <= 0:
        raise InputError(None, f"point_step must be positive, got {point_step}")
    row_step = width * point_step if row_step is None else row_step
    if row_step < width * point_step:
        raise InputError(None, f"row_step {row_step} is shorter than width {width} x point_step {point_step}")
    dtype = point_dtype(layouts, point_step, big_endian)
    buffer = memoryview(data).cast("B")
    # The last row needs only width * point_step bytes: some writers drop its trailing padding.
    needed = 0 if height * width == 0 else (height - 1) * row_step + width * point_step
    if len(buffer) < needed:
        raise InputError(
            None, f"point data has {len(buffer)} bytes, the layout ({height} x {width} points) needs {needed}"
        )
    records = np.ndarray((height, width), dtype=dtype, buffer=buffer, strides=(row_step, point_step))
    records = records.reshape(-1)

    channels = ["x", "y", "z"]
    channels += [name for name in INTENSITY_FIELDS if name in names][:1]
    columns = np.empty((len(records), len(channels)), dtype=np.float32)
    for column, name in enumerate(channels):
        values = records[name]
        # A field with count > 1 keeps its first element (x/y/z/intensity are scalars in practice).
        columns[:, column] = values if values.ndim == 1 else values[:, 0]
    return drop_invalid(columns, tuple(channels))


def drop_invalid(points: np.ndarray, channels: tuple[str, ...]) -> DecodedCloud:
    """Drop rows with a non-finite value, then rows at exactly (0, 0, 0); count each."""
    finite = np.isfinite(points).all(axis=1)
    zero = finite & ~points[:, :3].any(axis=1)
    keep = finite & ~zero
    return DecodedCloud(
        points=np.ascontiguousarray(points[keep]),
        channels=channels,
        raw_points=len(points),
        dropped_nonfinite=int(len(points) - finite.sum()),
        dropped_zero=int(zero.sum()),
    )


def decode_foxglove_points(
    data: bytes | bytearray | memoryview, layouts: list[FieldLayout], point_stride: int, pose: Sequence[float]
) -> DecodedCloud:
    """Decode a foxglove.PointCloud's packed ``data`` and move it by its ``pose``.

    Foxglove packs one row of len(data) // point_stride little-endian records. pose is
    (px, py, pz, qx, qy, qz, qw), the cloud's origin in its frame_id: p' = R(q) p + t. The pose is
    applied after dropping invalid points, since (0, 0, 0) means "no return" in sensor
    coordinates; an all-zero quaternion (a protobuf message that never set it) counts as identity.
    """
    if point_stride <= 0:
        raise InputError(None, f"foxglove.PointCloud point_stride must be positive, got {point_stride}")
    cloud = decode_points(data, layouts, 1, len(memoryview(data).cast("B")) // point_stride, point_stride)
    translation = np.asarray(pose[:3], dtype=np.float64)
    quaternion = np.asarray(pose[3:7], dtype=np.float64)
    norm = float(np.linalg.norm(quaternion))
    quaternion = np.array([0.0, 0.0, 0.0, 1.0]) if norm == 0.0 else quaternion / norm
    if np.allclose(np.abs(quaternion), (0.0, 0.0, 0.0, 1.0)) and not translation.any():
        return cloud
    x, y, z, w = quaternion
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    points = cloud.points.copy()
    points[:, :3] = (points[:, :3].astype(np.float64) @ rotation.T + translation).astype(np.float32)
    return DecodedCloud(points, cloud.channels, cloud.raw_points, cloud.dropped_nonfinite, cloud.dropped_zero)
