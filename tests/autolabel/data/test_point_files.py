"""PCD / PLY reading and writing through open3d: round trips, intensity, bad files."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from autolabel.data.point_files import read_point_file, write_point_file
from autolabel.errors import InputError


def _points(n: int, channels: int) -> np.ndarray:
    return np.random.default_rng(n).normal(scale=20, size=(n, channels)).astype(np.float32)


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
@pytest.mark.parametrize("channels", [3, 4])
def test_round_trip_keeps_xyz_and_intensity(tmp_path: Path, suffix: str, channels: int) -> None:
    points = _points(1000, channels)
    path = tmp_path / f"cloud{suffix}"
    write_point_file(path, points)
    again = read_point_file(path)
    assert again.dtype == np.float32
    np.testing.assert_array_equal(again, points)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # the temporary file was renamed


def test_columns_after_intensity_are_not_stored(tmp_path: Path) -> None:
    points = _points(10, 6)
    write_point_file(tmp_path / "c.pcd", points)
    np.testing.assert_array_equal(read_point_file(tmp_path / "c.pcd"), points[:, :4])


@pytest.mark.parametrize("ascii_data", [False, True])
def test_reads_files_written_by_open3d_itself(tmp_path: Path, ascii_data: bool) -> None:
    cloud = o3d.t.geometry.PointCloud()
    cloud.point["positions"] = o3d.core.Tensor(_points(20, 3))
    cloud.point["intensity"] = o3d.core.Tensor(np.arange(20, dtype=np.float32)[:, None])
    for suffix in (".pcd", ".ply"):
        path = tmp_path / f"o3d{suffix}"
        assert o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=ascii_data)
        points = read_point_file(path)
        assert points.shape == (20, 4)
        np.testing.assert_allclose(points[:, 3], np.arange(20), atol=1e-4)


def test_non_finite_points_dropped_and_logged(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    points = _points(8, 4)
    points[1, 0], points[4, 3] = np.nan, np.inf
    write_point_file(tmp_path / "n.pcd", points)
    with caplog.at_level(logging.WARNING):
        again = read_point_file(tmp_path / "n.pcd")
    np.testing.assert_array_equal(again, points[[0, 2, 3, 5, 6, 7]])
    assert "dropped 2 non-finite points" in caplog.text


def test_header_with_no_points_reads_as_empty(tmp_path: Path) -> None:
    path = tmp_path / "empty.pcd"
    path.write_text(
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
        "WIDTH 0\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 0\nDATA ascii\n"
    )
    assert read_point_file(path).shape == (0, 3)
    with pytest.raises(ValueError, match="empty point cloud"):
        write_point_file(tmp_path / "e.pcd", np.zeros((0, 4), np.float32))


def _truncated(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:-50])


def _garbled_ascii(path: Path) -> None:
    lines = path.read_text().splitlines()
    lines[-2] = "1.0 2.0 abc 4.0"
    path.write_text("\n".join(lines) + "\n")


def _short_ascii(path: Path) -> None:
    path.write_text("\n".join(path.read_text().splitlines()[:-3]) + "\n")


@pytest.mark.parametrize("suffix", [".pcd", ".ply"])
@pytest.mark.parametrize(
    ("damage", "ascii_data", "reason"),
    [
        (_truncated, False, "truncated"),
        (_garbled_ascii, True, "bad ascii point data"),
        (_short_ascii, True, "expected 30 x 4 numbers"),
    ],
)
def test_damaged_files_raise_input_error(
    tmp_path: Path, suffix: str, damage: Callable[[Path], None], ascii_data: bool, reason: str
) -> None:
    """open3d itself returns garbage-padded clouds for some of these; the header check catches them."""
    cloud = o3d.t.geometry.PointCloud()
    cloud.point["positions"] = o3d.core.Tensor(_points(30, 3))
    cloud.point["intensity"] = o3d.core.Tensor(_points(30, 1))
    path = tmp_path / f"damaged{suffix}"
    assert o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=ascii_data)
    damage(path)
    with pytest.raises(InputError, match=reason) as caught:
        read_point_file(path)
    assert caught.value.path == str(path)


@pytest.mark.parametrize(
    ("name", "content", "reason"),
    [
        ("junk.pcd", b"this is not a point cloud\n", "no end of header"),
        ("junk.ply", b"not ply\nend_header\n", "not a PLY file"),
        ("nohead.ply", b"ply\nformat ascii 1.0\nend_header\n", "no leading 'element vertex N'"),
        ("count.pcd", b"FIELDS x y z\nSIZE 4 4 4\nPOINTS many\nDATA ascii\n", "malformed PCD header"),
        ("cloud.xyz", b"1 2 3\n", "unsupported point file type"),
    ],
)
def test_bad_files_raise_input_error_naming_them(
    tmp_path: Path, name: str, content: bytes, reason: str
) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(InputError, match=reason) as caught:
        read_point_file(path)
    assert str(caught.value).startswith(str(path))


def test_missing_file_raises_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"gone\.pcd: no such point file"):
        read_point_file(tmp_path / "gone.pcd")
