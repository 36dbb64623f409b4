"""Benchmark: how fast can one whole LiDAR frame be read back into a numpy array?

Candidate point layouts (each written for the same sequence of frames):

- ``frame_file_blob``: one Parquet file per frame, one row, the points as one binary value.
- ``frame_file_columns``: one Parquet file per frame, one row per point (x, y, z, r columns).
- ``npy_files``: one raw ``.npy`` file per frame beside a Parquet index.
- ``sequence_rowgroup_columns``: one Parquet file per sequence, one row per point, one row group
  per frame, read with ``ParquetFile.read_row_group`` (zstd + byte-stream-split and uncompressed).
- ``sequence_rowgroup_blob``: one Parquet file per sequence, one row per frame holding the points
  as a binary value, one row group per frame (uncompressed and zstd).
  ``..._cold_footer`` parses the footer on every read, as a fresh process would.
- ``sequence_raw_offsets``: one raw float32 file per sequence, byte offsets in a Parquet index.
- ``store_read_frame``: the chosen layout through the real ``storage.frames.read_frame``.

"Warm" means the file is in the page cache and, for the per-sequence files, the immutable footer
is cached in the process (the store does the same). Prints the median and p90 over many reads of
random frames, in milliseconds. The bound to hold: under 5 ms for a 120k-point frame.

Run: ``.venv/bin/python benchmarks/bench_frame_read.py [--frames 100] [--points 120000] [--kitti DIR]``
"""

from __future__ import annotations

import argparse
import random
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from autolabel.data.types import Frame
from storage.frames import read_frame
from storage.ingest import SourceSequence, ingest_sources
from storage.layout import open_store

Reader = Callable[[int], np.ndarray]
CHANNELS = ("x", "y", "z", "r")


def synthetic_frames(n_frames: int, n_points: int, seed: int = 0) -> list[np.ndarray]:
    """Frames that look like a spinning LiDAR (ring-ish ranges, reflectance in [0, 1])."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n_frames):
        azimuth = rng.uniform(-np.pi, np.pi, n_points)
        elevation = rng.uniform(-0.43, 0.03, n_points)
        distance = rng.gamma(2.0, 8.0, n_points) + 2.0
        xyz = np.stack(
            [
                distance * np.cos(elevation) * np.cos(azimuth),
                distance * np.cos(elevation) * np.sin(azimuth),
                distance * np.sin(elevation) + 1.73,
            ],
            axis=1,
        )
        reflectance = rng.uniform(0, 1, (n_points, 1))
        frames.append(np.hstack([xyz, reflectance]).astype(np.float32))
    return frames


def kitti_frames(velodyne_dir: Path, n_frames: int) -> list[np.ndarray]:
    """Real KITTI sweeps, repeated to reach ``n_frames`` (the mini set holds 10)."""
    paths = sorted(velodyne_dir.glob("*.bin"))
    loaded = [np.fromfile(p, dtype=np.float32).reshape(-1, 4) for p in paths]
    return [loaded[i % len(loaded)] for i in range(n_frames)]


def _blob(points: np.ndarray) -> pa.Array:
    return pa.array([points.tobytes()], type=pa.large_binary())


def _columns(points: np.ndarray) -> pa.Table:
    return pa.table({name: points[:, i] for i, name in enumerate(CHANNELS)})


def layout_frame_file_blob(frames: list[np.ndarray], root: Path) -> Reader:
    for i, points in enumerate(frames):
        pq.write_table(pa.table({"points": _blob(points)}), root / f"{i:06d}.parquet", compression="none")

    def read(i: int) -> np.ndarray:
        column = pq.read_table(root / f"{i:06d}.parquet", columns=["points"]).column(0).chunk(0)
        return np.frombuffer(column.buffers()[2], dtype=np.float32).reshape(-1, 4).copy()

    return read


def layout_frame_file_columns(frames: list[np.ndarray], root: Path) -> Reader:
    for i, points in enumerate(frames):
        pq.write_table(_columns(points), root / f"{i:06d}.parquet", compression="none")

    def read(i: int) -> np.ndarray:
        table = pq.read_table(root / f"{i:06d}.parquet")
        return np.column_stack([table.column(name).to_numpy() for name in CHANNELS])

    return read


def layout_npy_files(frames: list[np.ndarray], root: Path) -> Reader:
    for i, points in enumerate(frames):
        np.save(root / f"{i:06d}.npy", points)
    index = pa.table({"frame": np.arange(len(frames)), "path": [f"{i:06d}.npy" for i in range(len(frames))]})
    pq.write_table(index, root / "index.parquet")
    paths = index.column("path").to_pylist()

    def read(i: int) -> np.ndarray:
        return np.load(root / paths[i])

    return read


def layout_sequence_rowgroup_columns(frames: list[np.ndarray], root: Path, compressed: bool) -> Reader:
    path = root / "points.parquet"
    options = (
        {"compression": "zstd", "use_byte_stream_split": True} if compressed else {"compression": "none"}
    )
    with pq.ParquetWriter(path, _columns(frames[0]).schema, **options) as writer:
        for points in frames:
            writer.write_table(_columns(points), row_group_size=len(points))
    file = pq.ParquetFile(path)

    def read(i: int) -> np.ndarray:
        table = file.read_row_group(i)
        return np.column_stack([table.column(name).to_numpy() for name in CHANNELS])

    return read


def layout_sequence_rowgroup_blob(frames: list[np.ndarray], root: Path, compressed: bool) -> Reader:
    path = root / "points.parquet"
    schema = pa.schema([("points", pa.large_binary())])
    with pq.ParquetWriter(path, schema, compression="zstd" if compressed else "none") as writer:
        for points in frames:
            writer.write_table(pa.table({"points": _blob(points)}, schema=schema))
    file = pq.ParquetFile(path)

    def read(i: int) -> np.ndarray:
        column = file.read_row_group(i).column(0).chunk(0)
        return np.frombuffer(column.buffers()[2], dtype=np.float32).reshape(-1, 4).copy()

    return read


def layout_sequence_rowgroup_blob_cold(frames: list[np.ndarray], root: Path) -> Reader:
    """As sequence_rowgroup_blob, but the footer is parsed on every read (a fresh process)."""
    layout_sequence_rowgroup_blob(frames, root, compressed=False)
    path = root / "points.parquet"

    def read(i: int) -> np.ndarray:
        column = pq.ParquetFile(path).read_row_group(i).column(0).chunk(0)
        return np.frombuffer(column.buffers()[2], dtype=np.float32).reshape(-1, 4).copy()

    return read


def layout_sequence_raw_offsets(frames: list[np.ndarray], root: Path) -> Reader:
    """All frames concatenated in one raw float32 file; a Parquet index holds offsets and counts."""
    counts = np.array([len(p) for p in frames], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts * 16)[:-1]])
    with open(root / "points.bin", "wb") as f:
        for points in frames:
            f.write(points.tobytes())
    pq.write_table(pa.table({"offset": offsets, "count": counts}), root / "index.parquet")
    index = pq.read_table(root / "index.parquet")
    offset_of, count_of = index.column("offset").to_numpy(), index.column("count").to_numpy()

    def read(i: int) -> np.ndarray:
        points = np.fromfile(root / "points.bin", np.float32, count_of[i] * 4, offset=int(offset_of[i]))
        return points.reshape(-1, 4)

    return read


def layout_store_read_frame(frames: list[np.ndarray], root: Path) -> Reader:
    store = open_store(root / "store")
    source = SourceSequence(
        name="0000",
        frames=[Frame(index=i, points=p, timestamp=0.1 * i) for i, p in enumerate(frames)],
        tracks=(),
        channels=CHANNELS,
        source_format="synthetic",
        source_path=root,
        fingerprint="benchmark",
        reader_dropped=lambda i: 0,
    )
    ingest_sources(store, "bench", "synthetic", root, [source], progress=False)

    def read(i: int) -> np.ndarray:
        return read_frame(store, "bench", "0000", i).points

    return read


def time_reads(read: Reader, n_frames: int, repeats: int, seed: int = 1) -> list[float]:
    """Milliseconds per read of a random frame; every frame is read once first (warm cache)."""
    for i in range(n_frames):
        read(i)
    rng = random.Random(seed)
    times = []
    for _ in range(repeats):
        i = rng.randrange(n_frames)
        start = time.perf_counter()
        points = read(i)
        times.append((time.perf_counter() - start) * 1e3)
        if points.shape[1] != 4:
            raise RuntimeError(f"frame {i} read back with shape {points.shape}")
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100, help="frames in the benchmark sequence")
    parser.add_argument("--points", type=int, default=120_000, help="points per synthetic frame")
    parser.add_argument("--repeats", type=int, default=200, help="timed reads per layout")
    parser.add_argument("--kitti", type=Path, default=None, help="a KITTI velodyne/<seq> folder to use")
    args = parser.parse_args()

    if args.kitti is not None:
        frames = kitti_frames(args.kitti, args.frames)
    else:
        frames = synthetic_frames(args.frames, args.points)
    mean_points = int(np.mean([len(f) for f in frames]))
    print(f"{len(frames)} frames, {mean_points} points x 4 float32 each ({mean_points * 16 / 1e6:.2f} MB)")

    layouts: dict[str, Callable[[list[np.ndarray], Path], Reader]] = {
        "frame_file_blob": layout_frame_file_blob,
        "frame_file_columns": layout_frame_file_columns,
        "npy_files": layout_npy_files,
        "sequence_rowgroup_columns": lambda f, r: layout_sequence_rowgroup_columns(f, r, compressed=False),
        "sequence_rowgroup_columns_zstd": lambda f, r: layout_sequence_rowgroup_columns(
            f, r, compressed=True
        ),
        "sequence_rowgroup_blob": lambda f, r: layout_sequence_rowgroup_blob(f, r, compressed=False),
        "sequence_rowgroup_blob_zstd": lambda f, r: layout_sequence_rowgroup_blob(f, r, compressed=True),
        "sequence_rowgroup_blob_cold_footer": layout_sequence_rowgroup_blob_cold,
        "sequence_raw_offsets": layout_sequence_raw_offsets,
        "store_read_frame (chosen)": layout_store_read_frame,
    }
    print(f"{'layout':36s} {'median ms':>10s} {'p90 ms':>8s} {'disk MB':>8s}")
    for name, build in layouts.items():
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            read = build(frames, root)
            times = time_reads(read, len(frames), args.repeats)
            disk = sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 1e6
        p90 = statistics.quantiles(times, n=10)[-1]
        print(f"{name:36s} {statistics.median(times):10.3f} {p90:8.3f} {disk:8.1f}")


if __name__ == "__main__":
    main()
