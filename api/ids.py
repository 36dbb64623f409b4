"""URL-safe ids of sequences and tracks.

A sequence id is ``DATASET:SEQUENCE`` (``kitti:0000``); a track id is
``DATASET:SEQUENCE:UNIT:TRACK`` (``kitti:0000:run-3f2a:12``), where UNIT is the write unit that
holds the track (``ingest`` for ground truth, ``run-<run id>`` for a run, ``review-...`` for a
correction) and TRACK the track's number in that unit. Store names never contain ``:`` (they
are letters, digits, ``.``, ``_`` and ``-``), so the split is unambiguous, and ``:`` may stand
in a URL path segment as it is. The name pattern and the sequence id are the store's
(storage.layout, storage.sequence_id), re-exported here for the routes.
"""

from __future__ import annotations

from typing import NamedTuple

from storage.layout import NAME_PATTERN
from storage.sequence_id import SEQUENCE_ID_PATTERN, SequenceRef, parse_sequence_id, sequence_id

__all__ = [
    "DATASET_PATTERN", "NAME_PATTERN", "RUN_ID_PATTERN", "SEQUENCE_ID_EXAMPLE", "SEQUENCE_ID_PATTERN",
    "TRACK_ID_EXAMPLE", "TRACK_ID_PATTERN", "UNIT_PATTERN", "SequenceRef", "TrackRef",
    "parse_sequence_id", "parse_track_id", "sequence_id", "track_id",
]  # fmt: skip

UNIT_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,139}"
DATASET_PATTERN = rf"^{NAME_PATTERN}$"
RUN_ID_PATTERN = rf"^{NAME_PATTERN}$"
TRACK_ID_PATTERN = rf"^{NAME_PATTERN}:{NAME_PATTERN}:{UNIT_PATTERN}:[0-9]{{1,18}}$"
SEQUENCE_ID_EXAMPLE = "kitti:0000"
TRACK_ID_EXAMPLE = "kitti:0000:run-3f2a:12"


class TrackRef(NamedTuple):
    dataset: str
    sequence: str
    unit: str
    track_id: int


def track_id(dataset: str, sequence: str, unit: str, number: int) -> str:
    return f"{dataset}:{sequence}:{unit}:{number}"


def parse_track_id(text: str) -> TrackRef:
    """(dataset, sequence, unit, number) of an id that matched TRACK_ID_PATTERN."""
    dataset, sequence, unit, number = text.split(":")
    return TrackRef(dataset, sequence, unit, int(number))
