"""OPE Success / Precision: hand-computed values, aggregation, table, dict and plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autolabel.data.types import Track
from autolabel.metrics import (
    PRECISION_THRESHOLDS,
    SUCCESS_THRESHOLDS,
    TrackEvaluation,
    aggregate,
    evaluate_predicted_track,
    evaluate_sequence,
    evaluate_track,
    format_table,
    plot_curves,
    precision,
    precision_curve,
    report_to_dict,
    success,
    success_curve,
)

CUBE = np.array([0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0])


def evaluation(category: str, ious: list[float], errors: list[float], track_id: int = 0) -> TrackEvaluation:
    return TrackEvaluation(track_id, category, np.arange(len(ious)), np.array(ious), np.array(errors), "0000")


def test_thresholds() -> None:
    np.testing.assert_allclose(SUCCESS_THRESHOLDS, np.arange(21) * 0.05)
    np.testing.assert_allclose(PRECISION_THRESHOLDS, np.arange(21) * 0.1)


def test_constant_half_iou_by_hand() -> None:
    # s(t) = 1 for t <= 0.5 (11 thresholds), 0 after: area 10 * 0.05 + 0.05 * (1 + 0) / 2 = 0.525.
    curve = success_curve(np.full(7, 0.5))
    np.testing.assert_array_equal(curve, [1.0] * 11 + [0.0] * 10)
    assert success(np.full(7, 0.5)) == pytest.approx(52.5, abs=1e-12)


def test_constant_one_metre_error_by_hand() -> None:
    # p(d) = 0 below 1 m, 1 from 1 m: area 0.1 / 2 + 10 * 0.1 = 1.05, over the 2 m range -> 52.5.
    np.testing.assert_array_equal(precision_curve(np.ones(3)), [0.0] * 10 + [1.0] * 11)
    assert precision(np.ones(3)) == pytest.approx(52.5, abs=1e-12)


def test_perfect_and_failed_trackers() -> None:
    assert success(np.ones(4)) == pytest.approx(100.0)
    assert precision(np.zeros(4)) == pytest.approx(100.0)
    # IoU 0 still passes the t = 0 threshold: area 0.05 * (1 + 0) / 2 = 0.025 -> 2.5.
    assert success(np.zeros(4)) == pytest.approx(2.5)
    assert precision(np.full(4, np.inf)) == 0.0


def test_half_perfect_half_failed_by_hand() -> None:
    # s = 1 at t = 0, then 0.5 up to and including t = 1: 0.05 * 0.75 + 19 * 0.05 * 0.5 = 0.5125.
    assert success(np.array([1.0, 0.0])) == pytest.approx(51.25)
    assert precision(np.array([0.0, np.inf])) == pytest.approx(50.0)


def test_empty_frames_are_refused() -> None:
    with pytest.raises(ValueError, match="no frames"):
        success(np.array([]))


def test_evaluate_track_by_hand() -> None:
    gt = np.stack([CUBE, CUBE, CUBE])
    ahead = CUBE + [1.0, 0, 0, 0, 0, 0, 0]  # half a length ahead: IoU 1/3, error 1 m
    pred = np.stack([CUBE, ahead, np.full(7, np.nan)])  # the last frame has no prediction
    result = evaluate_track(gt, pred, track_id=4, category="Car", sequence="0007")
    np.testing.assert_allclose(result.ious, [1.0, 1 / 3, 0.0], atol=1e-12)
    np.testing.assert_array_equal(result.center_errors, [0.0, 1.0, np.inf])
    np.testing.assert_array_equal(result.frames, [0, 1, 2])
    # s: 1 at 0, 2/3 on (0, 1/3], 1/3 after: 1/24 + 5/30 + 1/40 + 13/60 = 0.45.
    assert result.success == pytest.approx(45.0)
    # p: 1/3 below 1 m, 2/3 from 1 m: (9 * 0.1 / 3 + 0.1 / 2 + 10 * 0.1 * 2 / 3) / 2 = 0.508333...
    assert result.precision == pytest.approx(100 * (0.3 + 0.05 + 2 / 3) / 2)
    assert result.key == "0007/4"


def test_evaluate_track_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match=r"\(T, 7\)"):
        evaluate_track(np.zeros((3, 7)), np.zeros((2, 7)))
    with pytest.raises(ValueError, match="no frames"):
        evaluate_track(np.zeros((0, 7)), np.zeros((0, 7)))
    with pytest.raises(ValueError, match="finite"):
        evaluate_track(np.full((1, 7), np.nan), np.zeros((1, 7)))


def test_evaluate_predicted_track_aligns_frames() -> None:
    gt = Track(3, "Van", np.array([5, 6, 7, 8]), np.tile(CUBE, (4, 1)))
    pred = Track(3, "Van", np.array([6, 8, 9]), np.tile(CUBE, (3, 1)), source="auto")
    result = evaluate_predicted_track(gt, pred, sequence="0001")
    np.testing.assert_allclose(result.ious, [0.0, 1.0, 0.0, 1.0])
    np.testing.assert_array_equal(result.center_errors, [np.inf, 0.0, np.inf, 0.0])
    np.testing.assert_array_equal(result.frames, [5, 6, 7, 8])
    assert evaluate_predicted_track(gt, None).ious.tolist() == [0.0] * 4


def test_evaluate_sequence_matches_by_track_id_and_keeps_only_non_empty_tracks_of_the_categories() -> None:
    frames = np.arange(3)
    boxes = np.tile(CUBE, (3, 1))
    car, van = Track(1, "Car", frames, boxes), Track(2, "Van", frames, boxes)
    empty = Track(3, "Car", frames[:0], boxes[:0])
    moved = Track(2, "Van", frames, boxes + [5.0, 0, 0, 0, 0, 0, 0])
    # The prediction for track 2 is the moved box: track 1 (no prediction) fails, 2 is 5 m off.
    evaluations = evaluate_sequence("s", [car, van, empty], [moved, Track(9, "Car", frames, boxes)], ("Car", "Van"))
    assert [(e.track_id, e.sequence) for e in evaluations] == [(1, "s"), (2, "s")]
    np.testing.assert_array_equal(evaluations[0].center_errors, np.inf)
    np.testing.assert_allclose(evaluations[1].center_errors, 5.0)
    assert [e.track_id for e in evaluate_sequence("s", [car, van], [car, van], ("Van",))] == [2]

def two_category_report():
    return aggregate(
        [
            evaluation("Pedestrian", [0.5] * 5, [1.0] * 5, track_id=1),
            evaluation("Car", [1.0, 1.0], [0.0, 0.0], track_id=2),
        ]
    )


def test_aggregate_weights_by_frames() -> None:
    report = two_category_report()
    assert list(report.per_category) == ["Car", "Pedestrian"]  # CATEGORIES order, not input order
    car, pedestrian = report.per_category["Car"], report.per_category["Pedestrian"]
    assert (car.tracks, car.frames, car.success, car.precision) == (
        1,
        2,
        pytest.approx(100),
        pytest.approx(100),
    )
    assert pedestrian.success == pytest.approx(52.5)
    assert report.mean.frames == 7 and report.mean.tracks == 2
    assert report.mean.success == pytest.approx((2 * 100 + 5 * 52.5) / 7)  # 66.0714...
    assert report.mean.precision == pytest.approx((2 * 100 + 5 * 52.5) / 7)
    np.testing.assert_allclose(
        report.mean.success_curve, (2 * car.success_curve + 5 * pedestrian.success_curve) / 7
    )


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=30), min_size=1, max_size=6))
def test_mean_is_the_frame_weighted_mean_of_tracks(tracks: list[list[float]]) -> None:
    evaluations = [evaluation("Car", ious, [2.0 * (1 - v) for v in ious], i) for i, ious in enumerate(tracks)]
    report = aggregate(evaluations)
    weights = np.array([len(t) for t in tracks])
    assert report.mean.success == pytest.approx(np.average([e.success for e in evaluations], weights=weights))
    assert report.mean.precision == pytest.approx(
        np.average([e.precision for e in evaluations], weights=weights)
    )


def test_aggregate_refuses_empty_and_duplicates() -> None:
    with pytest.raises(ValueError, match="no tracks"):
        aggregate([])
    with pytest.raises(ValueError, match="duplicate track keys"):
        aggregate([evaluation("Car", [1.0], [0.0]), evaluation("Van", [1.0], [0.0])])


def test_format_table() -> None:
    expected = (
        "category    tracks  frames  success  precision\n"
        "----------------------------------------------\n"
        "Car              1       2   100.00     100.00\n"
        "Pedestrian       1       5    52.50      52.50\n"
        "----------------------------------------------\n"
        "mean             2       7    66.07      66.07"
    )
    assert format_table(two_category_report()) == expected


def test_report_to_dict_is_json_ready() -> None:
    summary = json.loads(json.dumps(report_to_dict(two_category_report())))
    mean = pytest.approx((2 * 100 + 5 * 52.5) / 7)
    assert summary["mean"] == {"success": mean, "precision": mean, "frames": 7, "tracks": 2}
    half = pytest.approx(52.5)
    assert summary["per_category"]["Pedestrian"] == {
        "tracks": 1,
        "frames": 5,
        "success": half,
        "precision": half,
    }
    assert summary["per_track"]["0000/2"] == {
        "sequence": "0000", "track_id": 2, "category": "Car", "frames": 2,
        "success": pytest.approx(100.0), "precision": pytest.approx(100.0),
    }  # fmt: skip


def test_plot_curves_writes_a_png_atomically(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    figures_before = plt.get_fignums()
    target = tmp_path / "plots" / "ope.png"
    assert plot_curves(two_category_report(), target) == target
    first = target.read_bytes()
    assert first.startswith(b"\x89PNG\r\n\x1a\n") and len(first) > 10_000
    plot_curves(aggregate([evaluation("Cyclist", [0.2, 0.9], [0.4, 1.7])]), target)  # overwrite
    assert target.read_bytes() != first
    assert sorted(p.name for p in target.parent.iterdir()) == ["ope.png"]  # no temporary left
    assert plt.get_fignums() == figures_before  # nothing registered with pyplot


def test_format_comparison_lists_each_tracker_with_its_scores() -> None:
    from autolabel.metrics import format_comparison

    gt = np.array([[0.0, 0.0, 0.0, 2.0, 4.0, 1.5, 0.0]] * 4)
    perfect = aggregate([evaluate_track(gt, gt, track_id=1, category="Car")])
    shifted = gt.copy()
    shifted[:, 0] += 5.0  # no overlap, 5 m off: only the t = 0 threshold passes
    failed = aggregate([evaluate_track(gt, shifted, track_id=1, category="Car")])
    lines = format_comparison({"perfect": perfect, "failed": failed}).splitlines()
    assert lines[0].split() == ["tracker", "success", "precision", "frames", "Car", "succ."]
    assert lines[2].split() == ["perfect", "100.0", "100.0", "4", "100.0"]
    assert lines[3].split() == ["failed", "2.5", "0.0", "4", "2.5"]


def test_a_perfect_tracker_scores_100_despite_iou_round_off() -> None:
    from autolabel.geometry import iou_3d

    rng = np.random.default_rng(3)
    boxes = np.column_stack(
        [rng.uniform(-40, 40, (200, 3)), rng.uniform(0.5, 5, (200, 3)), rng.uniform(-np.pi, np.pi, 200)]
    )
    ious = iou_3d(boxes, boxes)
    assert np.all(np.abs(ious - 1.0) < 1e-9)
    report = aggregate([evaluate_track(boxes, boxes, track_id=1, category="Car")])
    assert report.mean.success == 100.0 and report.mean.precision == 100.0
