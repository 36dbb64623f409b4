"""The id of a stored sequence, ``DATASET:SEQUENCE`` (``kitti:0000``), written and read in one place.

Store names never contain ``:`` (storage.layout.NAME_PATTERN: letters, digits, ``.``, ``_`` and
``-``), so the split is unambiguous, and ``:`` may stand in a URL path segment as it is. The API
(api.ids) and the flows (``auto_label``'s ``sequence_id``) both read ids with ``parse_sequence_id``.
"""

from __future__ import annotations

import re
from typing import NamedTuple

from storage.layout import NAME_PATTERN

SEQUENCE_ID_PATTERN = rf"^{NAME_PATTERN}:{NAME_PATTERN}$"
_SEQUENCE_ID = re.compile(SEQUENCE_ID_PATTERN)


class SequenceRef(NamedTuple):
    dataset: str
    sequence: str


def sequence_id(dataset: str, sequence: str) -> str:
    """The id of sequence ``sequence`` of dataset ``dataset``."""
    return f"{dataset}:{sequence}"


def parse_sequence_id(text: str) -> SequenceRef:
    """(dataset, sequence) of ``DATASET:SEQUENCE``; ValueError naming the expected form when ``text``
    is not one (two store names joined by one ``:``)."""
    if not isinstance(text, str) or not _SEQUENCE_ID.match(text):
        raise ValueError(f"sequence id {text!r} is not DATASET:SEQUENCE (two names of letters, digits, '.', '_', '-')")
    dataset, sequence = text.split(":")
    return SequenceRef(dataset, sequence)
