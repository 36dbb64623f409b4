"""KITTI tracking reader/writer: real-data checks, round trips and every bad-input case."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from autolabel.data.kitti import (
    KittiFrames,
    format_labels,
    list_kitti_sequences,
    read_kitti_sequence,
    read_labels,
    read_velodyne,
    write_kitti_sequence,
    write_labels,
)
from autolabel.data.kitti_calib import (
    Calib,
    default_calib,
    lidar_to_camera_boxes,
    read_calib,
)
from autolabel.data.types import Frame, Track
from autolabel.errors import InputError
from autolabel.geometry import points_in_box

VAN_LINE = (
    "0 0 Van 0 0 -1.793451 296.744956 161.752147 455.226042 292.372804 "
    "2.000000 1.823255 4.433886 -4.552284 1.858523 13.410495 -2.115488"
)
DONT_CARE_LINE = "0 -1 DontCare -1 -1 -10 219.31 188.49 245.5 218.56 -1000 -1000 -1000 -10 -1 -1 -1"


def _track(track_id: int, frames: list[int], category: str = "Car", scores: bool = False) -> Track:
    rng = np.random.default_rng(track_id)
    n = len(frames)
    boxes = np.column_stack(
        [
            rng.uniform(5, 40, n),
            rng.uniform(-10, 10, n),
            rng.uniform(-1.5, 0, n),
            rng.uniform(0.5, 2, n),
            rng.uniform(0.5, 5, n),
            rng.uniform(1, 2, n),
            rng.uniform(-np.pi, np.pi, n),
        ]
    )
    return Track(
        track_id,
        category,
        np.array(frames, dtype=np.int64),
        boxes,
        scores=rng.uniform(0, 1, n) if scores else None,
    )


def _write_lines(path: Path, lines: list[str]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(line + "\n" for line in lines))
    return path


# --- real data -------------------------------------------------------------------------------


def test_every_labelled_box_in_frames_0_to_9_contains_lidar_points(kitti_root: Path) -> None:
    labelled = read_kitti_sequence(kitti_root, "0000")
    assert len(labelled.sequence) == 10
    counts = []
    for frame in labelled.sequence:
        assert not frame.missing and frame.points.shape[1] == 4 and len(frame.points) > 100_000
        for track in labelled.tracks:
            box = track.box_at(frame.index)
            if box is not None:
                counts.append(int(points_in_box(frame.xyz, box).sum()))
    assert len(counts) == 31  # the non-DontCare lines of label_02/0000.txt
    assert min(counts) > 0
    assert np.median(counts) > 300


def test_yaw_and_size_conversion_fit_the_points(kitti_root: Path) -> None:
    """A van (4.4 m x 1.8 m) holds far more points with its own yaw than turned by 90 degrees."""
    labelled = read_kitti_sequence(kitti_root, "0000")
    van = next(t for t in labelled.tracks if t.category == "Van" and t.track_id == 0)
    np.testing.assert_allclose(van.boxes[0, 3:6], [1.823255, 4.433886, 2.0])
    frame = labelled.sequence.frames[0]
    right = points_in_box(frame.xyz, van.boxes[0]).sum()
    turned = van.boxes[0].copy()
    turned[6] += np.pi / 2
    assert right > 2 * points_in_box(frame.xyz, turned).sum()
    # The centre is half a height above the bottom: over all boxes of frames 0-9, shifting the
    # boxes up or down by h/2 loses points (a box centred on the bottom would gain going up).
    totals = dict.fromkeys((-0.5, 0.0, 0.5), 0)
    for frame in labelled.sequence:
        for track in labelled.tracks:
            box = track.box_at(frame.index)
            if box is None:
                continue
            for shift in totals:
                moved = box + np.array([0, 0, shift * box[5], 0, 0, 0, 0])
                totals[shift] += int(points_in_box(frame.xyz, moved).sum())
    assert totals[0.0] > 1.2 * max(totals[-0.5], totals[0.5])


def test_all_21_label_files_parse_with_realistic_numbers(kitti_root: Path) -> None:
    names = list_kitti_sequences(kitti_root)
    assert names == [f"{i:04d}" for i in range(21)]
    tracks = []
    for name in names:
        calib = read_calib(kitti_root / "calib" / f"{name}.txt")
        tracks += read_labels(kitti_root / "label_02" / f"{name}.txt", calib)
    cars = [t for t in tracks if t.category == "Car"]
    pedestrians = [t for t in tracks if t.category == "Pedestrian"]
    assert len(cars) > 300 and len(pedestrians) > 100
    car_wlh = np.median(np.concatenate([t.boxes[:, 3:6] for t in cars]), axis=0)
    assert 1.4 < car_wlh[0] < 1.9 and 3.2 < car_wlh[1] < 4.8 and 1.3 < car_wlh[2] < 1.8
    assert 1.5 < np.median(np.concatenate([t.boxes[:, 5] for t in pedestrians])) < 1.9
    for track in tracks:
        assert np.all(np.isfinite(track.boxes))
        assert set(track.extras) == {"truncated", "occluded"}
        assert np.all(np.abs(track.boxes[:, :2]) < 150)  # within LiDAR range of the car


def test_sequence_without_sweeps_has_missing_frames_over_its_labels(kitti_root: Path) -> None:
    labelled = read_kitti_sequence(kitti_root, "0001")
    last = max(int(t.frames[-1]) for t in labelled.tracks)
    assert len(labelled.sequence) == last + 1
    frame = labelled.sequence.frames[178]
    assert frame.missing and frame.points.shape == (0, 4)
    assert frame.timestamp == pytest.approx(17.8)


def test_projected_image_boxes_match_kitti_2d_boxes(kitti_root: Path) -> None:
    """KITTI's 2D boxes of objects well inside image 2 are the projected 3D corners (seq 0005)."""
    calib = read_calib(kitti_root / "calib" / "0005.txt")
    path = kitti_root / "label_02" / "0005.txt"
    original = sorted(
        (line.split() for line in path.read_text().splitlines() if "DontCare" not in line),
        key=lambda f: (int(f[0]), int(f[1])),
    )
    written = [line.split() for line in format_labels(read_labels(path, calib), calib).splitlines()]
    given_boxes = np.array([[float(v) for v in f[6:10]] for f in original])
    ours = np.array([[float(v) for v in f[6:10]] for f in written])
    inside = (given_boxes[:, 0] > 5) & (given_boxes[:, 1] > 5) & (given_boxes[:, 2] < 1200)
    inside &= given_boxes[:, 3] < 365
    assert inside.sum() > 1000
    np.testing.assert_allclose(ours[inside], given_boxes[inside], atol=1e-3)


def test_real_labels_round_trip(kitti_root: Path, tmp_path: Path) -> None:
    calib = read_calib(kitti_root / "calib" / "0011.txt")
    tracks = read_labels(kitti_root / "label_02" / "0011.txt", calib)
    write_labels(tmp_path / "0011.txt", tracks, calib)
    again = read_labels(tmp_path / "0011.txt", calib)
    assert [(t.track_id, t.category) for t in again] == [(t.track_id, t.category) for t in tracks]
    for a, b in zip(tracks, again, strict=True):
        np.testing.assert_array_equal(a.frames, b.frames)
        np.testing.assert_allclose(a.boxes, b.boxes, atol=1e-5)
        np.testing.assert_array_equal(a.extras["occluded"], b.extras["occluded"])
        np.testing.assert_array_equal(a.extras["truncated"], b.extras["truncated"])


# --- synthetic round trips ------------------------------------------------------------------


def test_write_kitti_sequence_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [
        Frame(0, rng.normal(size=(50, 4)).astype(np.float32), 0.0),
        Frame(1, rng.normal(size=(40, 3)).astype(np.float32), 0.11),
        Frame(2, np.zeros((0, 4), np.float32), 0.2, missing=True),
        Frame(3, np.zeros((0, 4), np.float32), 0.31),
        Frame(4, rng.normal(size=(30, 5)).astype(np.float32), 0.4),
    ]
    tracks = [_track(3, [0, 1, 4], "Van", scores=True), _track(1, [1, 2, 3], "Pedestrian")]
    stale = tmp_path / "velodyne" / "sim" / "000009.bin"
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"\0" * 16)
    write_kitti_sequence(tmp_path, "sim", frames, tracks, default_calib())

    assert not stale.exists()
    assert sorted(p.name for p in (tmp_path / "velodyne" / "sim").iterdir()) == [
        "000000.bin", "000001.bin", "000003.bin", "000004.bin",
    ]  # fmt: skip
    labelled = read_kitti_sequence(tmp_path, "sim")
    read_frames = list(labelled.sequence)
    assert len(read_frames) == 5
    np.testing.assert_array_equal(read_frames[0].points, frames[0].points)
    np.testing.assert_array_equal(read_frames[1].points[:, :3], frames[1].points)
    np.testing.assert_array_equal(read_frames[1].points[:, 3], 0)
    np.testing.assert_array_equal(read_frames[4].points, frames[4].points[:, :4])
    assert read_frames[2].missing and not read_frames[3].missing and len(read_frames[3].points) == 0
    assert [f.timestamp for f in read_frames] == pytest.approx([0.0, 0.11, 0.2, 0.31, 0.4])

    by_id = {t.track_id: t for t in labelled.tracks}
    assert [t.track_id for t in labelled.tracks] == [1, 3]
    for track in tracks:
        got = by_id[track.track_id]
        assert got.category == track.category
        np.testing.assert_array_equal(got.frames, track.frames)
        np.testing.assert_allclose(got.boxes, track.boxes, atol=1e-5)
    np.testing.assert_allclose(by_id[3].scores, tracks[0].scores, atol=1e-6)
    assert by_id[1].scores is None


def test_written_labels_are_sorted_and_have_17_or_18_columns(tmp_path: Path) -> None:
    tracks = [_track(5, [0, 2]), _track(2, [0, 1, 2], scores=True)]
    write_labels(tmp_path / "x.txt", tracks, default_calib())
    rows = [line.split() for line in (tmp_path / "x.txt").read_text().splitlines()]
    assert [(int(r[0]), int(r[1])) for r in rows] == [(0, 2), (0, 5), (1, 2), (2, 2), (2, 5)]
    assert [len(r) for r in rows] == [18, 17, 18, 18, 17]
    assert [p.name for p in tmp_path.iterdir()] == ["x.txt"]  # no temporary file left behind


def test_alpha_and_image_box_written_from_the_3d_box(tmp_path: Path) -> None:
    calib = default_calib()
    box = np.array([[10.0, 0.0, -0.8, 1.6, 4.0, 1.5, 0.0]])  # straight ahead, heading away
    write_labels(tmp_path / "x.txt", [Track(0, "Car", np.array([0]), box)], calib)
    fields = [float(v) for v in (tmp_path / "x.txt").read_text().split()[5:17]]
    hwl, location, rotation_y = lidar_to_camera_boxes(box, calib)
    assert fields[11] == pytest.approx(-np.pi / 2) and rotation_y[0] == pytest.approx(-np.pi / 2)
    assert fields[0] == pytest.approx(-np.pi / 2, abs=1e-6)  # alpha = ry - atan2(x, z), x = 0
    left, top, right, bottom = fields[1:5]
    assert left < 610 < right and top < 173 < bottom  # around the principal point
    no_p2 = Calib(calib.R_rect, calib.Tr_velo_to_cam)
    write_labels(tmp_path / "y.txt", [Track(0, "Car", np.array([0]), box)], no_p2)
    assert (tmp_path / "y.txt").read_text().split()[6:10] == ["-1.000000"] * 4


# --- reading details ------------------------------------------------------------------------


def test_dont_care_skipped_and_score_column_read(tmp_path: Path) -> None:
    second = VAN_LINE.replace("0 0 Van", "1 0 Van", 1)
    path = _write_lines(tmp_path / "0000.txt", [DONT_CARE_LINE, VAN_LINE + " 0.75", second + " 0.5"])
    tracks = read_labels(path, default_calib())
    assert len(tracks) == 1 and tracks[0].category == "Van"
    np.testing.assert_array_equal(tracks[0].frames, [0, 1])
    np.testing.assert_array_equal(tracks[0].scores, [0.75, 0.5])


def test_nan_points_dropped_and_counted(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    points = np.arange(40, dtype=np.float32).reshape(10, 4)
    points[2, 0], points[5, 3], points[7, 1] = np.nan, np.inf, -np.inf
    (tmp_path / "velodyne" / "s").mkdir(parents=True)
    points.tofile(tmp_path / "velodyne" / "s" / "000000.bin")
    result = read_velodyne(tmp_path / "velodyne" / "s" / "000000.bin")
    assert result.dropped == 3
    np.testing.assert_array_equal(result.points, points[[0, 1, 3, 4, 6, 8, 9]])
    frames = KittiFrames(tmp_path, "s")
    with caplog.at_level(logging.WARNING):
        assert len(frames[0].points) == 7
    assert frames.dropped_points == {0: 3}
    assert "dropped 3 non-finite points" in caplog.text


def test_missing_sweep_recorded(tmp_path: Path) -> None:
    folder = tmp_path / "velodyne" / "s"
    folder.mkdir(parents=True)
    for i in (0, 1, 3):
        np.ones((5, 4), np.float32).tofile(folder / f"{i:06d}.bin")
    frames = KittiFrames(tmp_path, "s")
    assert len(frames) == 4 and frames.missing_frames == (2,)
    assert (
        frames[2].missing and frames[2].points.shape == (0, 4) and frames[2].timestamp == pytest.approx(0.2)
    )
    assert not frames[3].missing and len(frames[-1].points) == 5
    with pytest.raises(IndexError):
        frames[4]


# --- bad input ------------------------------------------------------------------------------


def test_truncated_bin_names_the_file(tmp_path: Path) -> None:
    path = tmp_path / "000007.bin"
    path.write_bytes(b"\0" * 20)
    with pytest.raises(InputError, match=r"000007\.bin: size 20 bytes is not a multiple of 16"):
        read_velodyne(path)


@pytest.mark.parametrize(
    ("bad_line", "reason"),
    [
        (" ".join(VAN_LINE.split()[:15]), "expected 17 or 18 columns, got 15"),
        (VAN_LINE.replace("13.410495", "thirteen"), "non-numeric field"),
        (VAN_LINE.replace("0 0 Van 0", "0 x Van 0"), "non-numeric field"),
        (VAN_LINE.replace("Van", "Bus"), "unknown type 'Bus'"),
        (VAN_LINE.replace("13.410495", "nan"), "non-finite value"),
        (VAN_LINE.replace("4.433886", "-1"), "box size h w l must be positive"),
        (VAN_LINE, "appears twice in frame 0"),
        (VAN_LINE.replace("0 0 Van", "1 0 Car"), "track 0 is Van on line 2, Car here"),
    ],
)
def test_bad_label_line_names_file_and_line(tmp_path: Path, bad_line: str, reason: str) -> None:
    path = _write_lines(tmp_path / "0042.txt", [DONT_CARE_LINE, VAN_LINE, bad_line])
    with pytest.raises(InputError) as caught:
        read_labels(path, default_calib())
    assert str(caught.value).startswith(f"{path}:3: ")
    assert reason in str(caught.value) and caught.value.line == 3


def test_missing_calib_and_sequence_name_the_path(tmp_path: Path) -> None:
    _write_lines(tmp_path / "label_02" / "0003.txt", [VAN_LINE])
    with pytest.raises(InputError, match=r"calib/0003\.txt"):
        read_kitti_sequence(tmp_path, "0003")
    with pytest.raises(InputError, match="no KITTI sequence '0004'"):
        read_kitti_sequence(tmp_path, "0004")


def test_bad_times_file_names_file_and_line(tmp_path: Path) -> None:
    (tmp_path / "velodyne" / "s").mkdir(parents=True)
    _write_lines(tmp_path / "times" / "s.txt", ["0.0", "0.1", "later"])
    with pytest.raises(InputError, match=r"s\.txt:3: timestamp is not a number"):
        KittiFrames(tmp_path, "s")
    _write_lines(tmp_path / "times" / "s.txt", ["0.0", "0.1"])
    with pytest.raises(InputError, match=r"s\.txt: 2 timestamps for 3 frames"):
        KittiFrames(tmp_path, "s", min_frames=3)
