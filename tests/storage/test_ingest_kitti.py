"""Ingesting the real KITTI mini set, re-ingesting, and every kind of bad KITTI input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autolabel.data.kitti import read_kitti_sequence
from autolabel.errors import InputError
from storage.connection import connect
from storage.datasets import list_datasets, list_sequences
from storage.frames import read_frame
from storage.ingest import ingest_kitti
from storage.layout import Store, open_store
from storage.tracks import read_tracks
from tests.storage.samples import assert_store_empty, committed_units, small_kitti_root

COUNT_QUERY = (
    "SELECT (SELECT count(*) FROM frames), (SELECT count(*) FROM tracks), (SELECT count(*) FROM boxes)"
)


@pytest.fixture(scope="module")
def ingested(kitti_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Store:
    store = open_store(tmp_path_factory.mktemp("kitti") / "store")
    ingest_kitti(store, kitti_root, "kitti", progress=False)
    return store


def test_the_real_mini_set_is_ingested_whole(ingested: Store, kitti_root: Path) -> None:
    conn = connect(ingested)
    sweeps = sorted((kitti_root / "velodyne" / "0000").glob("*.bin"))
    raw_points = sum(p.stat().st_size for p in sweeps) // 16
    label_lines = (kitti_root / "label_02" / "0000.txt").read_text().splitlines()
    objects = [line.split() for line in label_lines if line.split()[2] != "DontCare"]

    (dataset,) = list_datasets(conn)
    assert (dataset.name, dataset.num_sequences) == ("kitti", 21)
    info = {s.name: s for s in list_sequences(conn, "kitti")}
    assert (info["0000"].num_frames, info["0000"].num_missing, info["0000"].num_points) == (10, 0, raw_points)
    assert info["0000"].channels == ("x", "y", "z", "reflectance")
    # The mini set has labels but no sweeps for 0001-0020: every frame is stored as missing.
    assert info["0001"].num_missing == info["0001"].num_frames > 0
    assert conn.execute(
        "SELECT count(*), count(DISTINCT track_id) FROM boxes WHERE sequence = '0000'"
    ).fetchone() == (len(objects), len({o[1] for o in objects}))


def test_stored_frames_and_tracks_equal_what_the_reader_gives(ingested: Store, kitti_root: Path) -> None:
    raw = np.fromfile(kitti_root / "velodyne" / "0000" / "000005.bin", dtype="<f4").reshape(-1, 4)
    frame = read_frame(ingested, "kitti", "0000", 5)
    np.testing.assert_array_equal(frame.points, raw)
    assert frame.timestamp == pytest.approx(0.5)
    truth = read_kitti_sequence(kitti_root, "0001").tracks
    stored = read_tracks(connect(ingested), "kitti", "0001", source="ground_truth")
    assert [t.track_id for t in stored] == [t.track_id for t in truth]
    for got, want in zip(stored, truth, strict=True):
        assert got.category == want.category
        np.testing.assert_array_equal(got.frames, want.frames)
        np.testing.assert_allclose(got.boxes, want.boxes, rtol=0, atol=0)
        np.testing.assert_array_equal(got.extras["occluded"], want.extras["occluded"])
    assert read_frame(ingested, "kitti", "0001", 177).missing


def test_reingesting_adds_no_rows(ingested: Store, kitti_root: Path) -> None:
    before = connect(ingested).execute(COUNT_QUERY).fetchone()
    summary = ingest_kitti(ingested, kitti_root, "kitti", progress=False)
    assert summary.count("unchanged") == 21 and summary.count("written") == 0
    assert (summary.num_frames, summary.num_boxes) == (before[0], before[2])
    assert connect(ingested).execute(COUNT_QUERY).fetchone() == before


@pytest.fixture
def small_root(kitti_layout_root: Path, tmp_path: Path) -> Path:
    return small_kitti_root(kitti_layout_root, tmp_path / "kitti")


@pytest.fixture
def store(tmp_path: Path) -> Store:
    return open_store(tmp_path / "store")


def _label_file(root: Path) -> Path:
    return root / "label_02" / "0000.txt"


def _replace_label_line(root: Path, line: int, text: str) -> None:
    lines = _label_file(root).read_text().splitlines()
    lines[line - 1] = text
    _label_file(root).write_text("\n".join(lines) + "\n")


def _break_truncated_sweep(root: Path) -> tuple[str, int | None]:
    sweep = root / "velodyne" / "0000" / "000002.bin"
    sweep.write_bytes(sweep.read_bytes()[:-6])
    return str(sweep), None


def _break_column_count(root: Path) -> tuple[str, int | None]:
    first = _label_file(root).read_text().splitlines()[1].split()
    _replace_label_line(root, 2, " ".join(first[:15]))
    return str(_label_file(root)), 2


def _break_number(root: Path) -> tuple[str, int | None]:
    fields = _label_file(root).read_text().splitlines()[2].split()
    fields[13] = "12.x"
    _replace_label_line(root, 3, " ".join(fields))
    return str(_label_file(root)), 3


def _break_type(root: Path) -> tuple[str, int | None]:
    fields = _label_file(root).read_text().splitlines()[0].split()
    fields[2] = "Spaceship"
    _replace_label_line(root, 1, " ".join(fields))
    return str(_label_file(root)), 1


def _remove_calib(root: Path) -> tuple[str, int | None]:
    calib = root / "calib" / "0000.txt"
    calib.unlink()
    return str(calib), None


def _break_calib(root: Path) -> tuple[str, int | None]:
    calib = root / "calib" / "0000.txt"
    text = calib.read_text().replace("Tr_velo_cam", "Tr_velo_cam_typo").replace("Tr_velo_to_cam", "Tr_typo")
    calib.write_text(text)
    return str(calib), None


@pytest.mark.parametrize(
    "breaker",
    [_break_truncated_sweep, _break_column_count, _break_number, _break_type, _remove_calib, _break_calib],
)
def test_bad_kitti_input_names_the_file_and_adds_nothing(small_root: Path, store: Store, breaker) -> None:  # noqa: ANN001
    path, line = breaker(small_root)
    with pytest.raises(InputError) as caught:
        ingest_kitti(store, small_root, "kitti", progress=False)
    assert caught.value.path == path
    assert caught.value.line == line
    assert str(caught.value).startswith(path if line is None else f"{path}:{line}:")
    assert_store_empty(store)


def test_a_bad_second_sequence_means_no_sequence_is_added(small_root: Path, store: Store) -> None:
    second = small_root / "velodyne" / "0001"
    second.mkdir()
    (second / "000000.bin").write_bytes(b"\x00" * 17)  # not a whole number of points
    with pytest.raises(InputError, match="0001/000000.bin"):
        ingest_kitti(store, small_root, "kitti", progress=False)
    assert_store_empty(store)


def test_nan_missing_and_empty_sweeps_are_reported(small_root: Path, store: Store) -> None:
    folder = small_root / "velodyne" / "0000"
    points = np.fromfile(folder / "000000.bin", dtype="<f4").reshape(-1, 4)
    points[[0, 10, 20], 1] = np.nan
    points[30, 0] = np.inf
    points.tofile(folder / "000000.bin")
    (folder / "000001.bin").unlink()  # a missing sweep inside the sequence
    (folder / "000003.bin").write_bytes(b"")  # a recorded but empty sweep
    summary = ingest_kitti(store, small_root, "kitti", progress=False)
    (sequence,) = summary.sequences
    assert sequence.num_frames == 4
    assert sequence.dropped_nonfinite == 4
    assert sequence.missing_frames == (1,)
    assert sequence.empty_frames == (3,)
    assert "missing sweeps 1" in summary.describe() and "4 NaN/inf points dropped" in summary.describe()
    rows = connect(store).execute(
        "SELECT frame, missing, num_points, dropped_nonfinite FROM frames ORDER BY frame"
    )
    assert rows.fetchall() == [(0, False, 1996, 4), (1, True, 0, 0), (2, False, 2000, 0), (3, False, 0, 0)]
    assert np.isfinite(read_frame(store, "kitti", "0000", 0).points).all()


def test_changed_source_needs_replace(small_root: Path, store: Store) -> None:
    ingest_kitti(store, small_root, "kitti", progress=False)
    (small_root / "velodyne" / "0000" / "000002.bin").unlink()
    with pytest.raises(InputError, match="already in the store"):
        ingest_kitti(store, small_root, "kitti", progress=False)
    summary = ingest_kitti(store, small_root, "kitti", replace=True, progress=False)
    assert summary.sequences[0].status == "replaced"
    assert summary.sequences[0].missing_frames == (2,)
    assert read_frame(store, "kitti", "0000", 2).missing
    assert committed_units(store) == ["kitti/0000/ingest"]
    assert list(store.staging_dir.iterdir()) == []


def test_bad_names_and_roots(small_root: Path, store: Store, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="dataset name"):
        ingest_kitti(store, small_root, "../up", progress=False)
    with pytest.raises(InputError, match="not a folder"):
        ingest_kitti(store, tmp_path / "nowhere", "kitti", progress=False)
    with pytest.raises(InputError, match="no KITTI sequences"):
        ingest_kitti(store, store.staging_dir, "kitti", progress=False)
    with pytest.raises(InputError, match="no KITTI sequence '0042'"):
        ingest_kitti(store, small_root, "kitti", sequences=["0042"], progress=False)
    assert_store_empty(store)
