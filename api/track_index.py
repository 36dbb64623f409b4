"""Tracks of one sequence snapshot, filtered, paged and serialised for the track routes.

A snapshot (storage.sequence_snapshot) never changes, so each track's JSON is made once, by
the response model itself (TrackPublic), and pages are the cached pieces joined: paging costs
a filter and a join, not a query and a serialisation per request. Tracks are ordered by
(unit, track number); the cursor is the last (unit, number) of the page, so paging stays
correct while new units are committed.
"""

from __future__ import annotations

import base64
import binascii
import bisect
import json
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from fastapi.exceptions import RequestValidationError

from api.ids import sequence_id, track_id
from api.schemas.tracks import FrameBox, FrameBoxes, TrackPublic
from storage.sequence_snapshot import SequenceSnapshot, StoredTrack

_BOX_FIELDS = ("x", "y", "z", "w", "l", "h", "yaw")
DECIMALS = 6
"""Box numbers and scores are sent rounded to 1e-6 (micrometres, microradians): far below any
label's accuracy, and half the bytes of full float64 text."""


def _rounded(values: object) -> list[float]:
    return [round(v, DECIMALS) for v in np.asarray(values, dtype=np.float64).tolist()]


def _score(scores: np.ndarray | None, row: int) -> float | None:
    if scores is None or not np.isfinite(scores[row]):
        return None
    return round(float(scores[row]), DECIMALS)


@dataclass(frozen=True)
class TrackFilter:
    """Which tracks a request wants; None matches anything.

    min_confidence keeps tracks whose mean box score is at least this; tracks without scores
    (ground truth, human-reviewed) count as certain and always pass.
    """

    category: str | None = None
    source: str | None = None
    run_id: str | None = None
    model_id: str | None = None
    min_confidence: float | None = None


def _confidence(stored: StoredTrack) -> float | None:
    scores = stored.track.scores
    if scores is None or not np.isfinite(scores).any():
        return None
    return float(np.nanmean(scores))


def encode_cursor(unit: str, number: int) -> str:
    return base64.urlsafe_b64encode(f"{unit}\n{number}".encode()).decode().rstrip("=")


def decode_cursor(cursor: str) -> tuple[str, int]:
    """(unit, number) of a cursor from encode_cursor; 422 for anything else."""
    try:
        text = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4)).decode()
        unit, number = text.split("\n")
        return unit, int(number)
    except (ValueError, binascii.Error, UnicodeDecodeError):
        raise RequestValidationError(
            [{"loc": ("query", "cursor"), "msg": "not a cursor from a previous page", "type": "value_error"}]
        ) from None


class _UnitCache:
    """What is worked out once per committed unit: its tracks' confidences and JSON."""

    def __init__(self, tracks: tuple[StoredTrack, ...]) -> None:
        self.confidence = [_confidence(t) for t in tracks]
        self.json: dict[int, bytes] = {}  # position in the unit -> TrackPublic JSON


class TrackIndex:
    """The tracks of one snapshot, with their JSON made on first use.

    Committed units never change, so what an older index worked out for a unit that this
    snapshot still holds (confidences, JSON) is reused, and a new run costs only its own tracks.
    """

    def __init__(self, snapshot: SequenceSnapshot, previous: TrackIndex | None = None) -> None:
        self.snapshot = snapshot
        self.sequence_id = sequence_id(snapshot.dataset, snapshot.sequence)
        self.tracks = snapshot.tracks
        known = previous._units if previous is not None else {}
        self._units = {key: known.get(key) or _UnitCache(ts) for key, ts in snapshot.by_unit.items()}
        self._slots = [(self._units[key], j) for key, ts in snapshot.by_unit.items() for j in range(len(ts))]
        self.confidence = [cache.confidence[j] for cache, j in self._slots]
        self.position = {(t.unit, t.track.track_id): i for i, t in enumerate(self.tracks)}
        self._selections: OrderedDict[TrackFilter, list[int]] = OrderedDict()
        self._lock = threading.Lock()

    def api_id(self, stored: StoredTrack) -> str:
        return track_id(self.snapshot.dataset, self.snapshot.sequence, stored.unit, stored.track.track_id)

    def public(self, i: int) -> TrackPublic:
        """Track ``i`` as its response model."""
        stored = self.tracks[i]
        track = stored.track
        scores = track.scores
        values = np.round(track.boxes, DECIMALS).tolist()
        boxes = [
            {"frame": frame, **dict(zip(_BOX_FIELDS, box, strict=True)), "score": _score(scores, j)}
            for j, (frame, box) in enumerate(zip(track.frames.tolist(), values, strict=True))
        ]
        review = None
        if stored.review is not None:
            r = stored.review
            corrects = track_id(self.snapshot.dataset, self.snapshot.sequence, r.corrects_unit, r.corrects_track_id)
            review = {
                "reviewer": r.reviewer,
                "reviewed_at": r.reviewed_at,
                "corrects": corrects,
                "comment": r.comment,
            }
        return TrackPublic.model_validate(
            {
                "id": self.api_id(stored),
                "sequence_id": self.sequence_id,
                "unit": stored.unit,
                "track_id": track.track_id,
                "category": track.category,
                "source": track.source,
                "run_id": track.run_id,
                "model_id": track.model_id,
                "round": stored.round,
                "num_boxes": len(track),
                "first_frame": int(track.frames[0]) if len(track) else None,
                "last_frame": int(track.frames[-1]) if len(track) else None,
                "confidence": self.confidence[i],
                "review": review,
                "boxes": boxes,
            }
        )

    def json_of(self, i: int) -> bytes:
        """Track ``i``'s TrackPublic JSON (made once)."""
        unit, j = self._slots[i]
        cached = unit.json.get(j)
        if cached is None:
            cached = self.public(i).model_dump_json().encode()
            unit.json[j] = cached
        return cached

    def select(self, wanted: TrackFilter) -> list[int]:
        """Positions of the tracks matching ``wanted``, in (unit, number) order."""
        with self._lock:
            cached = self._selections.get(wanted)
        if cached is not None:
            return cached
        chosen = []
        for i, stored in enumerate(self.tracks):
            track = stored.track
            if (
                (wanted.category is None or track.category == wanted.category)
                and (wanted.source is None or track.source == wanted.source)
                and (wanted.run_id is None or track.run_id == wanted.run_id)
                and (wanted.model_id is None or track.model_id == wanted.model_id)
                and (
                    wanted.min_confidence is None
                    or self.confidence[i] is None
                    or self.confidence[i] >= wanted.min_confidence
                )
            ):
                chosen.append(i)
        with self._lock:
            self._selections[wanted] = chosen
            while len(self._selections) > 64:
                self._selections.popitem(last=False)
        return chosen

    def page(self, wanted: TrackFilter, limit: int, cursor: str | None) -> bytes:
        """A TrackPage as JSON bytes: up to ``limit`` tracks after ``cursor``."""
        chosen = self.select(wanted)
        start = 0
        if cursor is not None:
            after = decode_cursor(cursor)
            keys = [(self.tracks[i].unit, self.tracks[i].track.track_id) for i in chosen]
            start = bisect.bisect_right(keys, after)
        picked = chosen[start : start + limit]
        more = start + limit < len(chosen)
        next_cursor = None
        if more and picked:
            last = self.tracks[picked[-1]]
            next_cursor = encode_cursor(last.unit, last.track.track_id)
        head = json.dumps({"sequence_id": self.sequence_id, "total": len(chosen)}, separators=(",", ":"))
        head = head[:-1].encode()
        items = b",".join(self.json_of(i) for i in picked)
        return head + b',"items":[' + items + b'],"next_cursor":' + json.dumps(next_cursor).encode() + b"}"

    def frame_boxes(self, frame: int, wanted: TrackFilter) -> FrameBoxes:
        """Every box in ``frame`` of the tracks matching ``wanted``."""
        frames = self.snapshot.frames
        boxes = []
        for i in self.select(wanted):
            stored = self.tracks[i]
            track = stored.track
            row = int(np.searchsorted(track.frames, frame))
            if row >= len(track) or track.frames[row] != frame:
                continue
            boxes.append(
                FrameBox(
                    track=self.api_id(stored),
                    track_id=track.track_id,
                    category=track.category,
                    source=track.source,
                    run_id=track.run_id,
                    model_id=track.model_id,
                    score=_score(track.scores, row),
                    **dict(zip(_BOX_FIELDS, _rounded(track.boxes[row]), strict=True)),
                )
            )
        return FrameBoxes(
            sequence_id=self.sequence_id,
            frame=frame,
            timestamp=float(frames.timestamp[frame]),
            missing=bool(frames.missing[frame]),
            boxes=boxes,
        )


class TrackIndexCache:
    """TrackIndex per snapshot, for the most recent ``size`` snapshots; thread-safe."""

    def __init__(self, size: int = 32) -> None:
        self.size = size
        self._cache: OrderedDict[tuple[str, str], TrackIndex] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, snapshot: SequenceSnapshot) -> TrackIndex:
        name = (snapshot.dataset, snapshot.sequence)
        with self._lock:
            index = self._cache.get(name)
            if index is not None and index.snapshot is snapshot:
                self._cache.move_to_end(name)
                return index
        index = TrackIndex(snapshot, previous=index)
        with self._lock:
            self._cache[name] = index
            self._cache.move_to_end(name)
            while len(self._cache) > self.size:
                self._cache.popitem(last=False)
        return index
