"""KITTI calibration: both key spellings, the box conversion, default_calib, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.data.kitti_calib import (
    Calib,
    camera_to_lidar_boxes,
    default_calib,
    lidar_to_camera_boxes,
    read_calib,
    write_calib,
)
from autolabel.errors import InputError


def _write_lines(path: Path, lines: list[str]) -> Path:
    path.write_text("".join(line + "\n" for line in lines))
    return path


def test_both_calib_spellings_give_the_same_calib(kitti_root: Path, tmp_path: Path) -> None:
    text = (kitti_root / "calib" / "0000.txt").read_text()
    tracking = text.replace("R0_rect:", "R_rect").replace("Tr_velo_to_cam:", "Tr_velo_cam")
    tracking = tracking.replace("Tr_imu_to_velo:", "Tr_imu_velo")
    assert "R_rect " in tracking and "Tr_velo_cam " in tracking
    (tmp_path / "tracking.txt").write_text(tracking)
    a = read_calib(kitti_root / "calib" / "0000.txt")
    b = read_calib(tmp_path / "tracking.txt")
    np.testing.assert_array_equal(a.R_rect, b.R_rect)
    np.testing.assert_array_equal(a.Tr_velo_to_cam, b.Tr_velo_to_cam)
    np.testing.assert_array_equal(a.P2, b.P2)
    assert a.R_rect[0, 0] == pytest.approx(0.9999239)
    assert a.Tr_velo_to_cam[2, 3] == pytest.approx(-0.2717806)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-50, 50), min_size=3, max_size=3),
    st.lists(st.floats(0.2, 10), min_size=3, max_size=3),
    st.floats(-np.pi, np.pi - 1e-9),
)
def test_box_conversion_is_invertible(centre: list[float], wlh: list[float], yaw: float) -> None:
    box = np.array([[*centre, *wlh, yaw]])
    for calib in (default_calib(), _kitti_like_calib()):
        hwl, location, rotation_y = lidar_to_camera_boxes(box, calib)
        np.testing.assert_allclose(camera_to_lidar_boxes(hwl, location, rotation_y, calib), box, atol=1e-9)


def _kitti_like_calib() -> Calib:
    """default_calib with a small rectifying rotation and tilt, like KITTI's."""
    base = default_calib()
    a, b = 0.01, 0.015
    rect = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    tilt = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    tr = np.hstack([tilt @ base.Tr_velo_to_cam[:, :3], base.Tr_velo_to_cam[:, 3:]])
    return Calib(rect, tr, base.P2)


def test_default_calib_looks_forward(tmp_path: Path) -> None:
    calib = default_calib()
    camera = calib.lidar_to_camera(np.array([[10.0, 0.0, 0.0]]))
    # The camera sits 0.27 m ahead of and 0.08 m below the LiDAR (y points down).
    np.testing.assert_allclose(camera, [[0.0, -0.08, 9.73]])
    np.testing.assert_allclose(calib.camera_to_lidar(camera), [[10.0, 0.0, 0.0]])
    write_calib(tmp_path / "c.txt", calib)
    again = read_calib(tmp_path / "c.txt")
    np.testing.assert_array_equal(again.Tr_velo_to_cam, calib.Tr_velo_to_cam)
    np.testing.assert_array_equal(again.P2, calib.P2)


CALIB_OK = [
    "P2: " + " ".join(["1"] * 12),
    "R0_rect: 1 0 0 0 1 0 0 0 1",
    "Tr_velo_to_cam: 0 -1 0 0 0 0 -1 -0.08 1 0 0 -0.27",
]


@pytest.mark.parametrize(
    ("lines", "reason", "line"),
    [
        ([CALIB_OK[0], "R0_rect: 1 0 0 0 1 0 0 0", CALIB_OK[2]], "R0_rect: expected 9 numbers, got 8", 2),
        ([CALIB_OK[0], CALIB_OK[1], CALIB_OK[2].replace("-0.27", "x")], "non-numeric value", 3),
        ([CALIB_OK[0], CALIB_OK[1]], "missing Tr_velo_to_cam", None),
        ([CALIB_OK[1], CALIB_OK[2], "R_rect 1 0 0 0 1 0 0 0 1"], "R_rect given twice", 3),
        ([CALIB_OK[1].replace("1 0 0 0 1", "0 0 0 0 0"), CALIB_OK[2]], "singular", None),
    ],
)
def test_bad_calib_names_file_and_line(
    tmp_path: Path, lines: list[str], reason: str, line: int | None
) -> None:
    path = _write_lines(tmp_path / "calib.txt", lines)
    with pytest.raises(InputError) as caught:
        read_calib(path)
    where = f"{path}:{line}: " if line is not None else f"{path}: "
    assert str(caught.value).startswith(where) and reason in str(caught.value)


def test_missing_calib_file_names_it(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="nothere.txt: cannot read calibration"):
        read_calib(tmp_path / "nothere.txt")
