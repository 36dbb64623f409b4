"""URL-safe ids of sequences and tracks.

A sequence id is ``DATASET:SEQUENCE`` (``kitti:0000``); a track id is
``DATASET:SEQUENCE:UNIT:TRACK`` (``kitti:0000:run-3f2a:12``), where UNIT is the write unit that
holds the track (``ingest`` for ground truth, ``run-<run id>`` for a run, ``review-...`` for a
correction) and TRACK the track's number in that unit. Store names never contain ``:`` (they
are letters, digits, ``.``, ``_`` and ``-``), so the split is unambiguous, and ``:`` may stand
in a URL path segment as it is.
"""

from __future__ import annotations

from typing import NamedTuple

NAME_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}"
UNIT_PATTERN = r"[A-Za-z0-9][A-Za-z0-9._-]{0,139}"
DATASET_PATTERN = rf"^{NAME_PATTERN}$"
RUN_ID_PATTERN = rf"^{NAME_PATTERN}$"
SEQUENCE_ID_PATTERN = rf"^{NAME_PATTERN}:{NAME_PATTERN}$"
TRACK_ID_PATTERN = rf"^{NAME_PATTERN}:{NAME_PATTERN}:{UNIT_PATTERN}:[0-9]{{1,18}}$"
SEQUENCE_ID_EXAMPLE = "kitti:0000"
TRACK_ID_EXAMPLE = "kitti:0000:run-3f2a:12"


class SequenceRef(NamedTuple):
    dataset: str
    sequence: str


class TrackRef(NamedTuple):
    dataset: str
    sequence: str
    unit: str
    track_id: int


def sequence_id(dataset: str, sequence: str) -> str:
    return f"{dataset}:{sequence}"


def parse_sequence_id(text: str) -> SequenceRef:
    """(dataset, sequence) of an id that matched SEQUENCE_ID_PATTERN."""
    dataset, sequence = text.split(":")
    return SequenceRef(dataset, sequence)


def track_id(dataset: str, sequence: str, unit: str, number: int) -> str:
    return f"{dataset}:{sequence}:{unit}:{number}"


def parse_track_id(text: str) -> TrackRef:
    """(dataset, sequence, unit, number) of an id that matched TRACK_ID_PATTERN."""
    dataset, sequence, unit, number = text.split(":")
    return TrackRef(dataset, sequence, unit, int(number))
