"""Single point clouds as .pcd / .ply files, through open3d's tensor I/O.

The tensor API (``open3d.t.io``) keeps per-point attributes such as ``intensity`` that the
legacy API drops. Output: (N, C) float32, x y z in the file's frame (metres), then one
intensity channel when the file has one. Rows with a NaN or infinite value are dropped and
the count is logged (organised clouds mark "no return" with NaN).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np
import open3d as o3d

from autolabel.atomic_file import atomic_path
from autolabel.errors import InputError

logger = logging.getLogger(__name__)

POINT_FILE_SUFFIXES: tuple[str, ...] = (".pcd", ".ply")
INTENSITY_ATTRIBUTES: tuple[str, ...] = ("intensity", "reflectance", "reflectivity")
"""Attribute names taken as the intensity channel, in order of preference; the first present wins."""


def read_point_file(path: str | Path) -> np.ndarray:
    """Read a .pcd or .ply file -> (N, 3) or (N, 4) float32 (x, y, z[, intensity]).

    Raises InputError naming the file when it is missing, has another suffix, or open3d cannot
    parse it (it reports such failures as an empty cloud, so the header is checked too).
    """
    path = Path(path)
    suffix = _checked_suffix(path)
    if not path.is_file():
        raise InputError(path, "no such point file")
    declared = _declared_point_count(path, suffix)
    if declared == 0:
        return np.zeros((0, 3), dtype=np.float32)
    try:
        cloud = o3d.t.io.read_point_cloud(str(path))
    except (RuntimeError, UnicodeDecodeError) as error:  # a damaged header: open3d raises these too
        text = re.sub(r"\x1b\[[0-9;]*m", "", str(error)).strip()  # open3d colours its messages
        reason = text.splitlines()[0] if text else type(error).__name__
        raise InputError(path, f"open3d could not read this {suffix} file: {reason}") from error
    if "positions" not in cloud.point:
        raise InputError(path, f"open3d could not read this {suffix} file (see its warning above)")
    positions = cloud.point["positions"].numpy().astype(np.float32, copy=False)
    if len(positions) != declared:
        raise InputError(path, f"header declares {declared} points but {len(positions)} were read")
    columns = [positions.reshape(-1, 3)]
    name = next((n for n in INTENSITY_ATTRIBUTES if n in cloud.point), None)
    if name is not None:
        columns.append(cloud.point[name].numpy().astype(np.float32, copy=False).reshape(-1, 1)[:, :1])
    points = np.ascontiguousarray(np.hstack(columns), dtype=np.float32)
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        logger.warning("%s: dropped %d non-finite points", path, int((~finite).sum()))
        points = points[finite]
    return points


def write_point_file(path: str | Path, points: np.ndarray) -> None:
    """Write (N, 3) or (N, >=4) points as binary .pcd / .ply; column 3 becomes ``intensity``.

    Columns after the fourth are not stored. Written to a temporary file then renamed.
    Raises ValueError for an empty cloud (open3d cannot write one) or a wrong shape.
    """
    path = Path(path)
    _checked_suffix(path)  # refuses a format open3d cannot write, before any work
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, C>=3), got {points.shape}")
    if len(points) == 0:
        raise ValueError(f"{path}: cannot write an empty point cloud")
    cloud = o3d.t.geometry.PointCloud()
    cloud.point["positions"] = o3d.core.Tensor(np.ascontiguousarray(points[:, :3], dtype=np.float32))
    if points.shape[1] >= 4:
        cloud.point["intensity"] = o3d.core.Tensor(np.ascontiguousarray(points[:, 3:4], dtype=np.float32))
    # open3d picks the format from the suffix, so the temporary name keeps it.
    with atomic_path(path, keep_suffix=True) as temporary:
        if not o3d.t.io.write_point_cloud(str(temporary), cloud, write_ascii=False):
            raise OSError(f"open3d failed to write {path}")


def _checked_suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in POINT_FILE_SUFFIXES:
        raise InputError(path, f"unsupported point file type {path.suffix!r}; expected .pcd or .ply")
    return suffix


_PLY_TYPE_BYTES: dict[str, int] = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
    "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8,
}  # fmt: skip


class _Header(NamedTuple):
    points: int  # declared point count
    encoding: str  # "ascii", "binary" or "other" (compressed PCD, big-endian or list-bearing PLY)
    header_bytes: int
    header_lines: int
    record_bytes: int  # bytes per point in binary data
    columns: int  # numbers per point in ascii data


def _declared_point_count(path: Path, suffix: str) -> int:
    """Check the header, and that the data section holds every declared point.

    open3d does not reliably report a truncated or garbled data section (it can return a
    cloud padded with garbage), so this is checked here before open3d reads the file.
    """
    with path.open("rb") as f:
        head = f.read(65536)
    header = _parse_pcd_header(path, head) if suffix == ".pcd" else _parse_ply_header(path, head)
    if header.encoding == "binary":
        expected = header.header_bytes + header.points * header.record_bytes
        size = path.stat().st_size
        if size < expected:
            raise InputError(path, f"truncated: {size} bytes, the header needs {expected}")
    elif header.encoding == "ascii" and header.points:
        try:
            rows = np.loadtxt(path, skiprows=header.header_lines, max_rows=header.points, ndmin=2)
        except ValueError as exc:
            raise InputError(path, f"bad ascii point data: {exc}") from exc
        if rows.shape != (header.points, header.columns):
            raise InputError(path, f"expected {header.points} x {header.columns} numbers, got {rows.shape}")
    return header.points


def _header_lines(path: Path, head: bytes, last: bytes) -> list[str]:
    lines = []
    for raw in head.split(b"\n"):
        lines.append(raw.decode("ascii", errors="replace").strip())
        if raw.strip().startswith(last):
            return lines
    raise InputError(path, f"no end of header ({last.decode()!r} line) in the first {len(head)} bytes")


def _parse_pcd_header(path: Path, head: bytes) -> _Header:
    lines = _header_lines(path, head, b"DATA")
    entries = {line.split()[0]: line.split()[1:] for line in lines if line and not line.startswith("#")}
    try:
        sizes = [int(v) for v in entries["SIZE"]]
        counts = [int(v) for v in entries.get("COUNT", ["1"] * len(sizes))]
        points = int(entries["POINTS"][0])
        data = entries["DATA"][0]
    except (KeyError, IndexError, ValueError) as exc:
        raise InputError(path, f"malformed PCD header ({exc!r})") from exc
    encoding = data if data in ("ascii", "binary") else "other"
    header_bytes = sum(len(raw) + 1 for raw in head.split(b"\n")[: len(lines)])
    record = sum(s * c for s, c in zip(sizes, counts, strict=False))
    return _Header(points, encoding, header_bytes, len(lines), record, sum(counts))


def _parse_ply_header(path: Path, head: bytes) -> _Header:
    lines = _header_lines(path, head, b"end_header")
    if lines[0] != "ply":
        raise InputError(path, "not a PLY file (first line is not 'ply')")
    fmt = next((line.split()[1:2] for line in lines if line.startswith("format ")), [""])[0]
    elements: list[list[str]] = []  # [name, count, property types...]
    for line in lines:
        words = line.split()
        if words[:1] == ["element"] and len(words) == 3:
            elements.append(words[1:])
        elif words[:1] == ["property"] and elements:
            elements[-1].append("list" if words[1:2] == ["list"] else words[1] if len(words) > 1 else "?")
    if not elements or elements[0][0] != "vertex" or not elements[0][1].isdigit():
        raise InputError(path, "PLY header has no leading 'element vertex N'")
    kinds = elements[0][2:]
    simple = all(k in _PLY_TYPE_BYTES for k in kinds)
    encoding = {"ascii": "ascii", "binary_little_endian": "binary"}.get(fmt, "other") if simple else "other"
    header_bytes = sum(len(raw) + 1 for raw in head.split(b"\n")[: len(lines)])
    record = sum(_PLY_TYPE_BYTES.get(k, 0) for k in kinds)
    return _Header(int(elements[0][1]), encoding, header_bytes, len(lines), record, len(kinds))
