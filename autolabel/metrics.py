"""One Pass Evaluation (OPE) of 3D single-object tracking: Success and Precision.

As the 3D SOT field reports it (SC3D, P2B, BAT, M²-Track / Open3DSOT):

- success curve s(t): fraction of frames whose 3D IoU with the ground truth is >= t, for the 21
  thresholds t = 0, 0.05, ..., 1;
- precision curve p(d): fraction of frames whose 3D centre error is <= d, for the 21 thresholds
  d = 0, 0.1, ..., 2 m;
- Success   = 100 / 1 * sum_i (t[i+1] - t[i]) * (s[i] + s[i+1]) / 2   (trapezoidal area);
- Precision = 100 / 2 * sum_i (d[i+1] - d[i]) * (p[i] + p[i+1]) / 2,
  so a perfect tracker (IoU 1, error 0 on every frame) scores 100 on both.

Every frame counts, the first (given) one included; a frame without a prediction counts as a
failure (IoU 0, error infinite). Means over tracks and over categories are weighted by frame
count, i.e. they are the curves of all frames pooled.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autolabel.atomic_file import atomic_path
from autolabel.data.types import CATEGORIES, Track
from autolabel.iou import center_distance, iou_3d

SUCCESS_THRESHOLDS = np.linspace(0.0, 1.0, 21)
"""IoU thresholds of the success curve."""
PRECISION_THRESHOLDS = np.linspace(0.0, 2.0, 21)
"""Centre-error thresholds (metres) of the precision curve."""


def _trapezoid_score(curve: np.ndarray, thresholds: np.ndarray) -> float:
    """100 x the trapezoidal area under ``curve`` divided by the threshold range."""
    area = np.sum(np.diff(thresholds) * (curve[1:] + curve[:-1]) / 2)
    return float(100.0 * area / (thresholds[-1] - thresholds[0]))


def _per_frame(values: np.ndarray, name: str) -> np.ndarray:
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    if values.size == 0:
        raise ValueError(f"no frames to score: {name} is empty")
    return values


IOU_TOLERANCE = 1e-9
"""Slack on the IoU thresholds for floating-point round-off (far below any meaningful overlap)."""


def success_curve(ious: np.ndarray) -> np.ndarray:
    """(T,) per-frame 3D IoU -> (21,) fraction of frames with IoU >= each SUCCESS_THRESHOLDS."""
    ious = _per_frame(ious, "ious")
    # A box's IoU with itself comes out as 1 - 1e-16 in floating point; it must pass t = 1.
    return np.mean(ious[None, :] >= SUCCESS_THRESHOLDS[:, None] - IOU_TOLERANCE, axis=1)


def precision_curve(errors: np.ndarray) -> np.ndarray:
    """(T,) per-frame centre errors (m) -> (21,) fraction with error <= each PRECISION_THRESHOLDS."""
    errors = _per_frame(errors, "errors")
    return np.mean(errors[None, :] <= PRECISION_THRESHOLDS[:, None], axis=1)


def success(ious: np.ndarray) -> float:
    """OPE Success in [0, 100] of (T,) per-frame IoUs."""
    return _trapezoid_score(success_curve(ious), SUCCESS_THRESHOLDS)


def precision(errors: np.ndarray) -> float:
    """OPE Precision in [0, 100] of (T,) per-frame centre errors (m)."""
    return _trapezoid_score(precision_curve(errors), PRECISION_THRESHOLDS)


@dataclass(frozen=True)
class TrackEvaluation:
    """Per-frame scores of one tracked object.

    frames: (T,) int64 frame indices; ious: (T,) 3D IoU (0 where the prediction is missing);
    center_errors: (T,) metres (inf where the prediction is missing).
    """

    track_id: int
    category: str
    frames: np.ndarray
    ious: np.ndarray
    center_errors: np.ndarray
    sequence: str = ""

    @property
    def key(self) -> str:
        """``sequence/track_id``, or the bare track id when there is no sequence name."""
        return f"{self.sequence}/{self.track_id}" if self.sequence else str(self.track_id)

    @property
    def success(self) -> float:
        return success(self.ious)

    @property
    def precision(self) -> float:
        return precision(self.center_errors)


def evaluate_track(
    gt_boxes: np.ndarray,
    pred_boxes: np.ndarray,
    *,
    track_id: int = 0,
    category: str = "",
    frames: np.ndarray | None = None,
    sequence: str = "",
) -> TrackEvaluation:
    """Score (T, 7) predicted boxes against (T, 7) ground truth, frame by frame.

    A prediction row holding any NaN is a missing prediction: IoU 0, centre error inf.
    ``frames`` defaults to 0..T-1.
    """
    gt_boxes = np.asarray(gt_boxes, dtype=np.float64)
    pred_boxes = np.asarray(pred_boxes, dtype=np.float64)
    if gt_boxes.ndim != 2 or gt_boxes.shape[1] != 7 or gt_boxes.shape != pred_boxes.shape:
        raise ValueError(
            f"need (T, 7) ground truth and predictions, got {gt_boxes.shape}, {pred_boxes.shape}"
        )
    if len(gt_boxes) == 0:
        raise ValueError(f"track {track_id}: no frames to evaluate")
    if not np.isfinite(gt_boxes).all():
        raise ValueError(f"track {track_id}: ground-truth boxes must be finite")
    frames = np.arange(len(gt_boxes)) if frames is None else np.asarray(frames, dtype=np.int64)
    if frames.shape != (len(gt_boxes),):
        raise ValueError(f"track {track_id}: frames must be ({len(gt_boxes)},), got {frames.shape}")
    missing = np.isnan(pred_boxes).any(axis=1)
    # Score the missing rows against the ground truth itself, then overwrite: keeps NaN out of iou_3d.
    filled = np.where(missing[:, None], gt_boxes, pred_boxes)
    ious = np.where(missing, 0.0, iou_3d(gt_boxes, filled))
    errors = np.where(missing, np.inf, center_distance(gt_boxes, filled))
    return TrackEvaluation(track_id, category, frames, ious, errors, sequence)


def evaluate_predicted_track(gt: Track, pred: Track | None, sequence: str = "") -> TrackEvaluation:
    """Score ``pred`` on every frame of ``gt``; frames where ``pred`` has no box count as failures."""
    aligned = np.full_like(gt.boxes, np.nan, dtype=np.float64)
    if pred is not None and len(pred):
        pos = np.clip(np.searchsorted(pred.frames, gt.frames), 0, len(pred) - 1)
        found = pred.frames[pos] == gt.frames
        aligned[found] = pred.boxes[pos[found]]
    return evaluate_track(
        gt.boxes, aligned, track_id=gt.track_id, category=gt.category, frames=gt.frames, sequence=sequence
    )



def evaluate_sequence(
    sequence: str, truth: Iterable[Track], predicted: Iterable[Track], categories: Collection[str]
) -> list[TrackEvaluation]:
    """Each non-empty ground-truth track of ``categories`` scored against the predicted track with
    its track id; a ground-truth track without one counts as failed on every frame."""
    by_id = {t.track_id: t for t in predicted}
    return [
        evaluate_predicted_track(gt, by_id.get(gt.track_id), sequence)
        for gt in truth
        if gt.category in categories and len(gt)
    ]

@dataclass(frozen=True)
class GroupScore:
    """OPE scores of a group of tracks (one category, or all): frame-weighted, curves (21,)."""

    name: str
    tracks: int
    frames: int
    success: float
    precision: float
    success_curve: np.ndarray
    precision_curve: np.ndarray


@dataclass(frozen=True)
class OPEReport:
    """Mean over all frames, per-category scores (CATEGORIES order first) and the tracks themselves."""

    mean: GroupScore
    per_category: dict[str, GroupScore]
    tracks: tuple[TrackEvaluation, ...]


def _score_group(name: str, evaluations: list[TrackEvaluation]) -> GroupScore:
    ious = np.concatenate([e.ious for e in evaluations])
    errors = np.concatenate([e.center_errors for e in evaluations])
    s_curve, p_curve = success_curve(ious), precision_curve(errors)
    return GroupScore(
        name=name,
        tracks=len(evaluations),
        frames=len(ious),
        success=_trapezoid_score(s_curve, SUCCESS_THRESHOLDS),
        precision=_trapezoid_score(p_curve, PRECISION_THRESHOLDS),
        success_curve=s_curve,
        precision_curve=p_curve,
    )


def aggregate(evaluations: list[TrackEvaluation] | tuple[TrackEvaluation, ...]) -> OPEReport:
    """Pool track evaluations into per-category and overall frame-weighted OPE scores."""
    evaluations = tuple(evaluations)
    if not evaluations:
        raise ValueError("no tracks to aggregate")
    keys = [e.key for e in evaluations]
    if len(set(keys)) != len(keys):
        duplicates = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"duplicate track keys {duplicates}: give each evaluation its sequence name")
    names = {e.category for e in evaluations}
    ordered = [c for c in CATEGORIES if c in names] + sorted(names - set(CATEGORIES))
    per_category = {c: _score_group(c, [e for e in evaluations if e.category == c]) for c in ordered}
    return OPEReport(_score_group("mean", list(evaluations)), per_category, evaluations)


def format_table(report: OPEReport) -> str:
    """Aligned text table: one row per category, then the frame-weighted mean row."""
    header = ("category", "tracks", "frames", "success", "precision")
    rows = [
        (g.name, str(g.tracks), str(g.frames), f"{g.success:.2f}", f"{g.precision:.2f}")
        for g in [*report.per_category.values(), report.mean]
    ]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]

    def line(cells: tuple[str, ...]) -> str:
        return "  ".join(
            [cells[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(cells[1:], widths[1:], strict=True)]
        )

    rule = "-" * len(line(header))
    return "\n".join([line(header), rule, *map(line, rows[:-1]), rule, line(rows[-1])])


def format_comparison(reports: Mapping[str, OPEReport]) -> str:
    """Aligned text table, one row per tracker: mean Success / Precision, frames, per-category Success."""
    categories = sorted({c for report in reports.values() for c in report.per_category})
    header = ["tracker", "success", "precision", "frames", *(f"{c} succ." for c in categories)]
    rows = [header]
    for name, report in reports.items():
        per = [f"{report.per_category[c].success:.1f}" if c in report.per_category else "-" for c in categories]
        mean = report.mean
        rows.append([name, f"{mean.success:.1f}", f"{mean.precision:.1f}", str(mean.frames), *per])
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = []
    for row in rows:
        cells = [cell.rjust(w) if i else cell.ljust(w) for i, (cell, w) in enumerate(zip(row, widths, strict=True))]
        lines.append("  ".join(cells))
    lines.insert(1, "-" * len(lines[0]))
    return "\n".join(lines)


def report_to_dict(report: OPEReport) -> dict[str, dict]:
    """JSON-ready summary: {"mean": {...}, "per_category": {name: {...}}, "per_track": {key: {...}}}."""
    per_category = {
        name: {"tracks": g.tracks, "frames": g.frames, "success": g.success, "precision": g.precision}
        for name, g in report.per_category.items()
    }
    per_track = {
        e.key: {
            "sequence": e.sequence,
            "track_id": int(e.track_id),
            "category": e.category,
            "frames": len(e.ious),
            "success": e.success,
            "precision": e.precision,
        }
        for e in report.tracks
    }
    mean = report.mean
    return {
        "mean": {
            "success": mean.success,
            "precision": mean.precision,
            "frames": mean.frames,
            "tracks": mean.tracks,
        },
        "per_category": per_category,
        "per_track": per_track,
    }


def plot_curves(report: OPEReport, path: str | Path) -> Path:
    """Write a PNG with the success (left) and precision (right) curves of each category and the mean."""
    # Imported here so that scoring never pays for matplotlib; Figure + Agg canvas avoids pyplot's globals.
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    figure = Figure(figsize=(11, 4.5), layout="constrained")
    FigureCanvasAgg(figure)
    success_axes, precision_axes = figure.subplots(1, 2)
    groups = [*report.per_category.values(), report.mean]
    for group in groups:
        style = {"color": "black", "linestyle": "--"} if group is report.mean else {}
        success_axes.plot(
            SUCCESS_THRESHOLDS, group.success_curve, label=f"{group.name} [{group.success:.1f}]", **style
        )
        precision_axes.plot(
            PRECISION_THRESHOLDS,
            group.precision_curve,
            label=f"{group.name} [{group.precision:.1f}]",
            **style,
        )
    for axes, title, xlabel in (
        (success_axes, "Success", "3D IoU threshold"),
        (precision_axes, "Precision", "centre error threshold (m)"),
    ):
        axes.set(title=title, xlabel=xlabel, ylabel="fraction of frames", ylim=(0, 1.02))
        axes.grid(alpha=0.3)
        axes.legend(loc="best", fontsize="small")
    with atomic_path(path) as temporary:
        figure.savefig(temporary, format="png", dpi=100)
    return path
