"""Decoding packed point buffers: layouts real drivers write, checked value for value."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.data.pointcloud2 import (
    FieldLayout,
    decode_foxglove_points,
    decode_points,
    foxglove_field_layouts,
    point_dtype,
)
from autolabel.errors import InputError

KIND_BY_ROS_TYPE = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def pack(
    values: dict[str, np.ndarray], layouts: list[FieldLayout], point_step: int, big_endian: bool
) -> bytes:
    """The bytes a driver would write: each field at its offset, zeros in the gaps."""
    order = ">" if big_endian else "<"
    dtype = np.dtype(
        {
            "names": [f.name for f in layouts],
            "formats": [order + f.kind for f in layouts],
            "offsets": [f.offset for f in layouts],
            "itemsize": point_step,
        }
    )
    records = np.zeros(len(next(iter(values.values()))), dtype=dtype)
    for name, column in values.items():
        records[name] = column
    return records.tobytes()


def float32_values(rng: np.random.Generator, n: int, scale: float = 50.0) -> np.ndarray:
    """Values exactly representable in float32 (so a FLOAT64 field must decode to them exactly)."""
    return (rng.uniform(-scale, scale, n)).astype(np.float32)


def test_padding_and_mixed_types_decode_exactly() -> None:
    # The Ouster OS1 layout: a 4-byte gap after z, integer fields after intensity, 48-byte points.
    layouts = [
        FieldLayout("x", 0, "f4"),
        FieldLayout("y", 4, "f4"),
        FieldLayout("z", 8, "f4"),
        FieldLayout("intensity", 16, "f4"),
        FieldLayout("t", 20, "u4"),
        FieldLayout("reflectivity", 24, "u2"),
        FieldLayout("ring", 26, "u1"),
        FieldLayout("noise", 28, "u2"),
        FieldLayout("range", 32, "u4"),
    ]
    rng = np.random.default_rng(0)
    n = 300
    values = {axis: float32_values(rng, n) for axis in "xyz"}
    values["intensity"] = float32_values(rng, n, 1000.0)
    values["t"] = rng.integers(0, 2**32 - 1, n, dtype=np.uint32)
    values["reflectivity"] = rng.integers(0, 2**16 - 1, n, dtype=np.uint16)
    data = pack(values, layouts, 48, big_endian=False)

    cloud = decode_points(data, layouts, height=1, width=n, point_step=48)

    assert cloud.channels == ("x", "y", "z", "intensity")
    expected = np.stack([values["x"], values["y"], values["z"], values["intensity"]], axis=1)
    np.testing.assert_array_equal(cloud.points, expected)
    assert cloud.points.dtype == np.float32
    assert (cloud.raw_points, cloud.dropped_nonfinite, cloud.dropped_zero) == (n, 0, 0)


def test_unaligned_float64_and_big_endian() -> None:
    # Packed 29-byte points: FLOAT64 coordinates at odd offsets 1, 9, 17 (no 8-byte alignment).
    layouts = [
        FieldLayout("flag", 0, "u1"),
        FieldLayout("x", 1, "f8"),
        FieldLayout("y", 9, "f8"),
        FieldLayout("z", 17, "f8"),
        FieldLayout("intensity", 25, "i4"),
    ]
    rng = np.random.default_rng(1)
    n = 257
    values = {axis: float32_values(rng, n).astype(np.float64) for axis in "xyz"}
    values["intensity"] = rng.integers(-1000, 1000, n).astype(np.int32)
    for big_endian in (False, True):
        data = pack(values, layouts, 29, big_endian)
        cloud = decode_points(data, layouts, 1, n, 29, big_endian=big_endian)
        np.testing.assert_array_equal(cloud.points[:, 0], values["x"].astype(np.float32))
        np.testing.assert_array_equal(cloud.points[:, 2], values["z"].astype(np.float32))
        np.testing.assert_array_equal(cloud.points[:, 3], values["intensity"].astype(np.float32))


def test_organised_cloud_with_row_padding_nan_and_zero_points() -> None:
    # 3 rows of 5 points, 16-byte points, each row padded to 96 bytes; NaN marks missing returns.
    layouts = [FieldLayout("x", 0, "f4"), FieldLayout("y", 4, "f4"), FieldLayout("z", 8, "f4")]
    height, width, point_step, row_step = 3, 5, 16, 96
    grid = np.arange(height * width * 3, dtype=np.float32).reshape(height, width, 3) + 1.0
    grid[0, 1] = np.nan
    grid[2, 4, 1] = np.inf
    grid[1, 2] = 0.0
    grid[1, 3] = (0.0, 0.0, 7.0)  # a real point on an axis is not "no return"
    data = bytearray(row_step * height)
    for row in range(height):
        packed = pack({axis: grid[row, :, i] for i, axis in enumerate("xyz")}, layouts, point_step, False)
        data[row * row_step : row * row_step + len(packed)] = packed
        data[row * row_step + len(packed) : (row + 1) * row_step] = b"\xff" * (row_step - len(packed))

    cloud = decode_points(bytes(data), layouts, height, width, point_step, row_step)

    flat = grid.reshape(-1, 3)
    keep = np.isfinite(flat).all(axis=1) & flat.any(axis=1)
    np.testing.assert_array_equal(cloud.points, flat[keep])
    assert (cloud.raw_points, cloud.dropped_nonfinite, cloud.dropped_zero) == (15, 2, 1)
    assert len(cloud.points) == 12


def test_last_row_without_trailing_padding_is_accepted() -> None:
    layouts = [FieldLayout("x", 0, "f4"), FieldLayout("y", 4, "f4"), FieldLayout("z", 8, "f4")]
    values = {axis: np.array([1.0, 2.0], dtype=np.float32) for axis in "xyz"}
    row = pack(values, layouts, 12, False)
    data = row + b"\x00" * 8 + row  # row_step 32, second row not padded
    cloud = decode_points(data, layouts, height=2, width=2, point_step=12, row_step=32)
    np.testing.assert_array_equal(cloud.points[:, 0], [1.0, 2.0, 1.0, 2.0])


def test_reflectivity_used_when_no_intensity_and_xyz_only_otherwise() -> None:
    layouts = [
        FieldLayout("x", 0, "f4"),
        FieldLayout("y", 4, "f4"),
        FieldLayout("z", 8, "f4"),
        FieldLayout("reflectivity", 12, "u2"),
    ]
    values = {axis: np.array([1.5], dtype=np.float32) for axis in "xyz"}
    values["reflectivity"] = np.array([812], dtype=np.uint16)
    cloud = decode_points(pack(values, layouts, 14, False), layouts, 1, 1, 14)
    assert cloud.channels == ("x", "y", "z", "reflectivity")
    np.testing.assert_array_equal(cloud.points, [[1.5, 1.5, 1.5, 812.0]])
    xyz_only = decode_points(pack(values, layouts, 14, False), layouts[:3], 1, 1, 14)
    assert xyz_only.channels == ("x", "y", "z")
    assert xyz_only.points.shape == (1, 3)


def test_missing_z_field_is_an_input_error_listing_fields() -> None:
    layouts = [FieldLayout("x", 0, "f4"), FieldLayout("y", 4, "f4"), FieldLayout("intensity", 8, "f4")]
    with pytest.raises(InputError, match=r"lacks field\(s\) z \(its fields: x, y, intensity\)"):
        decode_points(bytes(12), layouts, 1, 1, 12)


def test_short_buffer_and_field_outside_point_are_input_errors() -> None:
    layouts = [FieldLayout("x", 0, "f4"), FieldLayout("y", 4, "f4"), FieldLayout("z", 8, "f4")]
    with pytest.raises(InputError, match="has 20 bytes, the layout .* needs 24"):
        decode_points(bytes(20), layouts, 1, 2, 12)
    with pytest.raises(InputError, match="spans bytes 8..16 but a point is 12 bytes"):
        point_dtype([FieldLayout("z", 8, "f8")], 12, False)
    with pytest.raises(InputError, match="row_step 20 is shorter"):
        decode_points(bytes(48), layouts, 2, 2, 12, row_step=20)


def test_foxglove_pose_moves_points_and_numeric_types_differ_from_ros() -> None:
    # foxglove.NumericType: UINT8 = 1, FLOAT32 = 7 (ROS: INT8 = 1).
    layouts = foxglove_field_layouts([("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 1)])
    assert layouts[3].kind == "u1"
    assert foxglove_field_layouts([("x", 0, "FLOAT64")])[0].kind == "f8"
    values = {"x": np.array([1.0, 0.0], np.float32), "y": np.array([0.0, 0.0], np.float32)}
    values["z"] = np.array([0.0, 0.0], np.float32)
    values["intensity"] = np.array([200, 3], np.uint8)
    data = pack(values, layouts, 13, False)
    # 90 degrees about z, then +10 m in x: (1, 0, 0) -> (10, 1, 0); (0, 0, 0) is dropped first.
    pose = [10.0, 0.0, 0.0, 0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    cloud = decode_foxglove_points(data, layouts, 13, pose)
    np.testing.assert_allclose(cloud.points, [[10.0, 1.0, 0.0, 200.0]], atol=1e-6)
    assert cloud.dropped_zero == 1
    unmoved = decode_foxglove_points(data, layouts, 13, [0.0] * 7)  # unset protobuf pose
    np.testing.assert_array_equal(unmoved.points, [[1.0, 0.0, 0.0, 200.0]])


@st.composite
def layouts_and_points(draw: st.DrawFn) -> tuple[list[FieldLayout], int, dict[str, np.ndarray]]:
    """Random field orders, types, gaps (including unaligned offsets) and point counts."""
    names = draw(st.permutations(["x", "y", "z", "intensity", "ring"]))
    offset = 0
    layouts = []
    for name in names:
        offset += draw(st.integers(0, 3))
        kind = draw(st.sampled_from(["f4", "f8"] if name in "xyz" else list(KIND_BY_ROS_TYPE.values())))
        layouts.append(FieldLayout(name, offset, kind))
        offset += np.dtype(kind).itemsize
    point_step = offset + draw(st.integers(0, 5))
    n = draw(st.integers(0, 40))
    seed = draw(st.integers(0, 2**31))
    rng = np.random.default_rng(seed)
    values = {}
    for layout in layouts:
        if layout.kind.startswith("f"):
            values[layout.name] = float32_values(rng, n).astype(layout.kind)
        else:
            info = np.iinfo(layout.kind)
            values[layout.name] = rng.integers(info.min, info.max, n, endpoint=True).astype(layout.kind)
    return layouts, point_step, values


@settings(max_examples=60, deadline=None)
@given(layouts_and_points(), st.booleans())
def test_any_layout_decodes_to_the_packed_values(
    case: tuple[list[FieldLayout], int, dict[str, np.ndarray]], big_endian: bool
) -> None:
    layouts, point_step, values = case
    data = pack(values, layouts, point_step, big_endian)
    cloud = decode_points(data, layouts, 1, len(values["x"]), point_step, big_endian=big_endian)
    expected = np.stack([values[c].astype(np.float32) for c in ("x", "y", "z", "intensity")], axis=1)
    valid = expected[:, :3].any(axis=1)
    np.testing.assert_array_equal(cloud.points, expected[valid])
    assert cloud.dropped_zero == int((~valid).sum())
