"""GET /sequences/{sequence_id}, its tracks (paged) and the boxes of one of its frames."""

from __future__ import annotations

from collections import Counter
from typing import Annotated

from fastapi import APIRouter, Path, Query
from fastapi.responses import Response

from api.auth import ReadKey
from api.deps import IndexDep, SequenceIdPath, SnapshotDep, StateDep, TrackFilterDep
from api.errors import error_responses
from api.ids import parse_sequence_id
from api.routes.datasets import sequence_public
from api.schemas.catalog import FramePublic, SequenceDetail, UnitPublic
from api.schemas.tracks import FrameBoxes, TrackPage
from storage.datasets import get_sequence
from storage.layout import MissingFromStore

router = APIRouter(tags=["sequences"])
DEFAULT_PAGE_TRACKS = 50


@router.get("/sequences/{sequence_id}", response_model=SequenceDetail, responses=error_responses(401, 403, 404, 503))
def get_sequence_detail(
    _: ReadKey, state: StateDep, sequence_id: SequenceIdPath, snapshot: SnapshotDep
) -> SequenceDetail:
    """A sequence: its frames with timestamps, and how many tracks each write unit holds."""
    info = get_sequence(state.cursor(), state.store, *parse_sequence_id(sequence_id))
    tracks = Counter(stored.unit for stored in snapshot.tracks)
    boxes = Counter()
    for stored in snapshot.tracks:
        boxes[stored.unit] += len(stored.track)
    frames = snapshot.frames
    return SequenceDetail(
        **sequence_public(info).model_dump(),
        num_tracks=len(snapshot.tracks),
        num_boxes=sum(boxes.values()),
        units=[UnitPublic(unit=u, num_tracks=tracks[u], num_boxes=boxes[u]) for u in snapshot.units],
        frames=[
            FramePublic(index=i, timestamp=float(t), num_points=int(n), missing=bool(m))
            for i, (t, n, m) in enumerate(zip(frames.timestamp, frames.num_points, frames.missing, strict=True))
        ],
    )


@router.get(
    "/sequences/{sequence_id}/tracks",
    response_model=TrackPage,
    responses=error_responses(401, 403, 404, 503),
)
async def get_tracks(
    _: ReadKey,
    state: StateDep,
    sequence_id: SequenceIdPath,
    index: IndexDep,
    wanted: TrackFilterDep,
    limit: Annotated[
        int | None,
        Query(
            ge=1,
            le=10_000,
            description="Tracks per page (default 50; at most the configured max_page_tracks).",
        ),
    ] = None,
    cursor: Annotated[str | None, Query(max_length=512, description="next_cursor of the previous page.")] = None,
) -> Response:
    """A page of the sequence's tracks with their boxes, confidence and provenance.

    Tracks are ordered by write unit, then track number; follow next_cursor for the next page.
    """
    limit = min(limit or DEFAULT_PAGE_TRACKS, state.settings.max_page_tracks)
    return Response(index.page(wanted, limit, cursor), media_type="application/json")


@router.get(
    "/sequences/{sequence_id}/frames/{frame}/boxes",
    response_model=FrameBoxes,
    responses=error_responses(401, 403, 404, 503),
)
async def get_frame_boxes(
    _: ReadKey,
    sequence_id: SequenceIdPath,
    index: IndexDep,
    wanted: TrackFilterDep,
    frame: Annotated[int, Path(ge=0, le=10_000_000, description="Frame index.")],
) -> FrameBoxes:
    """Every box in one frame, with its track and provenance (for a viewer)."""
    if frame >= len(index.snapshot.frames):
        raise MissingFromStore(f"sequence {sequence_id} has frames 0..{len(index.snapshot.frames) - 1}, not {frame}")
    return index.frame_boxes(frame, wanted)
