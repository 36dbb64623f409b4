"""KITTI label_02 export, generated a window of frames at a time.

Lines are those of autolabel.data.kitti.format_labels (sorted by frame, then track id; an 18th
score column for scored tracks), so the text reads back with read_labels and the same calib.
KITTI labels live in the camera frame: a sequence ingested from a KITTI root is converted with
that root's calib/SEQ.txt; any other (an MCAP recording, or a root no longer there) with
autolabel's default KITTI-like calib, and the response says which (X-Autolabel-Calib).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from api.errors import Conflict
from autolabel.data.kitti import KITTI_TYPES, format_labels
from autolabel.data.kitti_calib import Calib, default_calib, read_calib
from autolabel.data.types import Track
from autolabel.errors import InputError
from storage.datasets import SequenceInfo

WINDOW_FRAMES = 32


def sequence_calib(info: SequenceInfo) -> tuple[Calib, str]:
    """(calib, "source" or "default") for exporting ``info``'s sequence as KITTI labels."""
    if info.source_format == "kitti":
        path = Path(info.source_path) / "calib" / f"{info.name}.txt"
        if path.is_file():
            try:
                return read_calib(path), "source"
            except InputError as error:
                raise Conflict(f"the sequence's calib cannot be read: {error}") from error
    return default_calib(), "default"


def check_kitti_tracks(tracks: Sequence[Track]) -> None:
    """Conflict unless every track can be a KITTI label (KITTI type, id >= 0, ids distinct)."""
    seen: set[int] = set()
    for track in tracks:
        if track.category not in KITTI_TYPES:
            raise Conflict(f"track {track.track_id}: category {track.category!r} is not a KITTI type")
        if track.track_id < 0 or track.track_id in seen:
            raise Conflict(
                f"track number {track.track_id} is negative or repeats: select one write unit "
                "(run_id= or source=) so KITTI track ids are distinct"
            )
        seen.add(track.track_id)


def _window(track: Track, start: int, stop: int) -> Track | None:
    lo, hi = np.searchsorted(track.frames, [start, stop])
    if lo == hi:
        return None
    return Track(
        track_id=track.track_id,
        category=track.category,
        frames=track.frames[lo:hi],
        boxes=track.boxes[lo:hi],
        scores=None if track.scores is None else track.scores[lo:hi],
        source=track.source,
        extras={k: v[lo:hi] for k, v in track.extras.items() if len(v) == len(track)},
    )


def kitti_chunks(tracks: Sequence[Track], calib: Calib, num_frames: int) -> Iterator[bytes]:
    """label_02 text in pieces of WINDOW_FRAMES frames; joined, it equals format_labels(tracks)."""
    for start in range(0, max(num_frames, 1), WINDOW_FRAMES):
        part = [w for t in tracks if (w := _window(t, start, start + WINDOW_FRAMES)) is not None]
        if part:
            yield format_labels(part, calib).encode()
