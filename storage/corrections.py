"""Human corrections of tracks, stored as human-reviewed labels for the next SEMIM round.

A correction is its own write unit, committed like every other one (staged, then one rename)::

    sequences/dataset=D/sequence=S/unit=review-<UTC time>-<random>/
        tracks.parquet, boxes.parquet   the corrected track, source "human_reviewed"
        review.parquet                  1 row: who, when, which unit's track it corrects

The corrected track keeps the numeric track id, run id and model id of the track it corrects,
so ``read_tracks(conn, D, S, source="human_reviewed")`` hands SEMIM each reviewed track next
to its provenance, and the review queue can leave reviewed tracks out by (run id, track id).
Boxes a person reviewed (moved, drew or accepted) carry no score: like ground truth, they are
certain. The boxes of the track they left as they were keep the score the corrected track gave
them, so SEMIM trusts only what a person checked (autolabel.semi.reviewed_labels). Unit names sort
by time, so of two corrections of one track the later sorts last.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import UTC, datetime

import duckdb
import numpy as np
import pyarrow as pa

from autolabel.data.types import Track
from storage.atomic import remove_stale_staging, staged_folder, write_parquet
from storage.frames import load_frame_index
from storage.layout import Store, UnitFiles, check_name
from storage.tracks import read_tracks, write_track_files

UNCHANGED_TOLERANCE = 1e-4
"""An unreviewed box equals the track's own within this (m, rad): the API sends boxes rounded to 1e-6."""
REVIEW_PREFIX = "review-"
REVIEW_FILE = "review.parquet"
REVIEW_SCHEMA = pa.schema(
    [
        ("reviewer", pa.string()),  # the API key's name
        ("reviewed_at", pa.timestamp("us", tz="UTC")),
        ("corrects_unit", pa.string()),  # unit of the corrected track ("ingest", "run-<id>", ...)
        ("corrects_track_id", pa.int64()),
        ("comment", pa.string()),
    ]
)


@dataclass(frozen=True)
class Review:
    """Who corrected a track, when, and which (unit, track id) the correction replaces."""

    reviewer: str
    reviewed_at: datetime
    corrects_unit: str
    corrects_track_id: int
    comment: str | None


@dataclass(frozen=True)
class Correction:
    """What write_correction committed: the new unit and its one track."""

    unit: str
    track: Track
    review: Review


def is_review_unit(unit: str) -> bool:
    return unit.startswith(REVIEW_PREFIX)


def write_correction(
    store: Store,
    dataset: str,
    sequence: str,
    original: Track,
    original_unit: str,
    frames: np.ndarray,
    boxes: np.ndarray,
    *,
    reviewer: str,
    category: str | None = None,
    comment: str | None = None,
    reviewed: np.ndarray | None = None,
) -> Correction:
    """Commit the corrected boxes of ``original`` (a track of ``original_unit``) as a review unit.

    frames: (T,) int, strictly increasing, inside the sequence; boxes: (T, 7) LiDAR-frame boxes.
    reviewed: (T,) bool, the boxes a person reviewed (None: all). A box not reviewed must be one of
    ``original``'s, unchanged, and keeps its score.
    ValueError for frames outside the sequence, non-finite numbers, non-positive sizes or an
    unreviewed box that is not the original's; MissingFromStore for a sequence that is not ingested.
    """
    index = load_frame_index(store, check_name("dataset", dataset), check_name("sequence", sequence))
    frames = np.asarray(frames, dtype=np.int64)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(len(frames), 7)
    if len(frames) and (frames.min() < 0 or frames.max() >= len(index)):
        raise ValueError(f"frames must lie in 0..{len(index) - 1}, the frames of {dataset}/{sequence}")
    if not np.isfinite(boxes).all():
        raise ValueError("box values must be finite numbers")
    if len(boxes) and (boxes[:, 3:6] <= 0).any():
        raise ValueError("box sizes w, l, h must be positive (metres)")
    corrected = Track(
        track_id=original.track_id,
        category=category or original.category,
        frames=frames,
        boxes=boxes,
        scores=_scores_of_unreviewed(original, frames, boxes, reviewed),
        source="human_reviewed",
        run_id=original.run_id,
        model_id=original.model_id,
    )
    now = datetime.now(UTC)
    review = Review(reviewer, now, original_unit, original.track_id, comment)
    unit = f"{REVIEW_PREFIX}{now:%Y%m%dT%H%M%S%f}-{uuid.uuid4().hex[:8]}"
    remove_stale_staging(store.staging_dir)
    with staged_folder(store.staging_dir) as folder:
        write_track_files(
            folder, [corrected], source="human_reviewed", run_id=original.run_id, model_id=original.model_id
        )
        row = {
            "reviewer": [reviewer],
            "reviewed_at": [now],
            "corrects_unit": [original_unit],
            "corrects_track_id": [original.track_id],
            "comment": [comment],
        }
        write_parquet(folder / REVIEW_FILE, pa.table(row, schema=REVIEW_SCHEMA))
        store.commit_staged(folder, dataset, sequence, unit)
    return Correction(unit, corrected, review)


def _scores_of_unreviewed(
    original: Track, frames: np.ndarray, boxes: np.ndarray, reviewed: np.ndarray | None
) -> np.ndarray | None:
    """(T,) scores of the corrected track: NaN (stored as null) for reviewed boxes, the original's
    score for the others; None when every box was reviewed or the original had no scores."""
    if reviewed is None:
        return None
    reviewed = np.asarray(reviewed, dtype=bool)
    if reviewed.shape != frames.shape:
        raise ValueError(f"reviewed must give one flag per box ({len(frames)}), got {len(reviewed)}")
    for i in np.flatnonzero(~reviewed):
        own = original.box_at(int(frames[i]))
        if own is None or np.abs(own - boxes[i]).max() > UNCHANGED_TOLERANCE:
            raise ValueError(f"the box of frame {int(frames[i])} is marked not reviewed but is not the track's own box")
    if reviewed.all() or original.scores is None:
        return None
    scores = np.full(len(frames), np.nan)
    scores[~reviewed] = original.scores[np.searchsorted(original.frames, frames[~reviewed])]
    return scores


def read_corrections(conn: duckdb.DuckDBPyConnection, dataset: str, sequence: str) -> list[Track]:
    """The latest correction of each corrected object of one sequence, by track id.

    Review units only: the first boxes an import stores as human-reviewed (auto_label_kitti's
    ``<run>.init``) are not corrections. Two corrections of one object (track ids come from its
    first box, so a later run's track has the same id) give the later one.
    """
    latest: dict[int, Track] = {}
    for track in read_tracks(conn, dataset, sequence, source="human_reviewed", unit_prefix=REVIEW_PREFIX):
        latest[track.track_id] = track  # units sort by time: the last one read is the latest
    return [latest[track_id] for track_id in sorted(latest)]


def read_review(unit: UnitFiles) -> Review | None:
    """The review row of a committed review unit; None for other units."""
    if REVIEW_FILE not in unit.names:
        return None
    row = unit.read_table(REVIEW_FILE).to_pylist()[0]
    return Review(
        reviewer=row["reviewer"],
        reviewed_at=row["reviewed_at"],
        corrects_unit=row["corrects_unit"],
        corrects_track_id=int(row["corrects_track_id"]),
        comment=row["comment"],
    )
