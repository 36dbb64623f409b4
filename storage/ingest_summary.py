"""What an ingest did, per sequence and in total, and its one-screen text report."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

SequenceStatus = Literal["written", "replaced", "unchanged"]


@dataclass(frozen=True)
class SequenceSummary:
    """One sequence of an ingest.

    status: "written" (new), "replaced" (swapped for new content) or "unchanged" (already in
    the store from the same source; the counts are those stored).
    missing_frames: frames with no sweep; empty_frames: recorded sweeps without a finite point.
    dropped_nonfinite: NaN/inf points dropped; dropped_zero: (0, 0, 0) points dropped (MCAP).
    """

    sequence: str
    status: SequenceStatus
    num_frames: int
    missing_frames: tuple[int, ...]
    empty_frames: tuple[int, ...]
    num_points: int
    dropped_nonfinite: int
    dropped_zero: int | None
    num_tracks: int
    num_boxes: int


@dataclass(frozen=True)
class IngestSummary:
    """Every sequence of one ingest, in source order."""

    dataset: str
    source_format: str
    src: Path
    store_root: str  # a folder, or s3://bucket/prefix
    sequences: tuple[SequenceSummary, ...]

    def count(self, status: SequenceStatus) -> int:
        return sum(s.status == status for s in self.sequences)

    @property
    def num_frames(self) -> int:
        return sum(s.num_frames for s in self.sequences)

    @property
    def num_missing(self) -> int:
        return sum(len(s.missing_frames) for s in self.sequences)

    @property
    def num_empty(self) -> int:
        return sum(len(s.empty_frames) for s in self.sequences)

    @property
    def num_points(self) -> int:
        return sum(s.num_points for s in self.sequences)

    @property
    def dropped_nonfinite(self) -> int:
        return sum(s.dropped_nonfinite for s in self.sequences)

    @property
    def num_boxes(self) -> int:
        return sum(s.num_boxes for s in self.sequences)

    def describe(self) -> str:
        """A few lines for a terminal: one per sequence, then the totals."""
        lines = [f"{self.source_format} {self.src} -> dataset {self.dataset!r} in {self.store_root}"]
        for s in self.sequences:
            detail = (
                f"{s.num_frames} frames, {s.num_points} points, {s.num_tracks} tracks / {s.num_boxes} boxes"
            )
            notes = []
            if s.missing_frames:
                notes.append(f"missing sweeps {format_ranges(s.missing_frames)}")
            if s.empty_frames:
                notes.append(f"empty sweeps {format_ranges(s.empty_frames)}")
            if s.dropped_nonfinite:
                notes.append(f"{s.dropped_nonfinite} NaN/inf points dropped")
            if s.dropped_zero:
                notes.append(f"{s.dropped_zero} (0, 0, 0) points dropped")
            note = f"; {'; '.join(notes)}" if notes else ""
            lines.append(f"  {s.sequence}: {s.status}: {detail}{note}")
        lines.append(
            f"{len(self.sequences)} sequences ({self.count('written')} written, {self.count('replaced')} "
            f"replaced, {self.count('unchanged')} unchanged), {self.num_frames} frames "
            f"({self.num_missing} missing, {self.num_empty} empty), {self.num_points} points, "
            f"{self.dropped_nonfinite} NaN/inf points dropped, {self.num_boxes} boxes"
        )
        return "\n".join(lines)


def format_ranges(indices: tuple[int, ...]) -> str:
    """Sorted frame indices as compact ranges: (1, 2, 3, 7) -> "1-3, 7"."""
    parts: list[str] = []
    start = previous = None
    for i in sorted(indices):
        if previous is not None and i == previous + 1:
            previous = i
            continue
        if start is not None:
            parts.append(str(start) if start == previous else f"{start}-{previous}")
        start = previous = i
    if start is not None:
        parts.append(str(start) if start == previous else f"{start}-{previous}")
    return ", ".join(parts)
