"""GET /tracks/{track_id} and POST /tracks/{track_id}/corrections (a person's corrected boxes)."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Path
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response

from api.auth import ReadKey, WriteKey
from api.deps import AppState, StateDep
from api.errors import error_responses
from api.ids import TRACK_ID_EXAMPLE, TRACK_ID_PATTERN, parse_track_id, sequence_id
from api.schemas.review import CorrectionCreate
from api.schemas.tracks import TrackPublic
from api.track_index import TrackIndex
from autolabel.data.kitti import KITTI_TYPES
from storage.corrections import write_correction
from storage.layout import MissingFromStore

router = APIRouter(tags=["tracks"])
TrackIdPath = Annotated[
    str,
    Path(
        pattern=TRACK_ID_PATTERN,
        description="Track id DATASET:SEQUENCE:UNIT:TRACK.",
        examples=[TRACK_ID_EXAMPLE],
    ),
]


def _invalid(field: str, message: str) -> RequestValidationError:
    return RequestValidationError([{"loc": ("body", field), "msg": message, "type": "value_error"}])


async def _locate(state: AppState, track: str) -> tuple[TrackIndex, int]:
    ref = parse_track_id(track)
    snapshot = state.snapshots.current_or_loading(ref.dataset, ref.sequence)
    if snapshot is None:
        snapshot = await run_in_threadpool(state.snapshots.get, ref.dataset, ref.sequence)
    index = state.indexes.get(snapshot)
    position = index.position.get((ref.unit, ref.track_id))
    if position is None:
        where = sequence_id(ref.dataset, ref.sequence)
        raise MissingFromStore(f"no track {ref.track_id} in unit {ref.unit!r} of sequence {where}")
    return index, position


@router.get("/tracks/{track_id}", response_model=TrackPublic, responses=error_responses(401, 403, 404, 503))
async def get_track(_: ReadKey, state: StateDep, track_id: TrackIdPath) -> Response:
    """One track with every box, its confidence and provenance."""
    index, position = await _locate(state, track_id)
    return Response(index.json_of(position), media_type="application/json")


@router.post(
    "/tracks/{track_id}/corrections",
    response_model=TrackPublic,
    status_code=201,
    responses=error_responses(400, 401, 403, 404, 413, 429, 503),
)
async def post_correction(key: WriteKey, state: StateDep, track_id: TrackIdPath, body: CorrectionCreate) -> Response:
    """Store a person's corrected boxes for a track, as a human-reviewed track (fed to the next SEMIM round).

    Boxes sent with ``reviewed: false`` must be the track's own, unchanged: they keep their score,
    and the next SEMIM round trusts only the reviewed ones fully. The answer is the new track
    (unit review-...); the corrected track's frames leave the review queue.
    """
    state.correction_limiter.take(key.key_id)
    index, position = await _locate(state, track_id)
    stored = index.tracks[position]
    if body.category is not None and body.category not in KITTI_TYPES:
        raise _invalid("category", f"category must be one of {', '.join(KITTI_TYPES)}")
    ordered = sorted(body.boxes, key=lambda box: box.frame)
    frames = np.array([box.frame for box in ordered], dtype=np.int64)
    boxes = np.array([[b.x, b.y, b.z, b.w, b.l, b.h, b.yaw] for b in ordered], np.float64).reshape(-1, 7)
    reviewed = np.array([box.reviewed for box in ordered], dtype=bool)
    num_frames = len(index.snapshot.frames)
    if len(frames) and frames[-1] >= num_frames:
        raise _invalid("boxes", f"frame {int(frames[-1])} is outside the sequence's frames 0..{num_frames - 1}")
    snap = index.snapshot
    try:
        correction = await run_in_threadpool(
            write_correction,
            state.store,
            snap.dataset,
            snap.sequence,
            stored.track,
            stored.unit,
            frames,
            boxes,
            reviewer=key.name,
            category=body.category,
            comment=body.comment,
            reviewed=reviewed,
        )
    except ValueError as error:  # write_correction's own check: a box marked unreviewed that is not the track's
        raise _invalid("boxes", str(error)) from None
    new_snapshot = await run_in_threadpool(state.snapshots.get, snap.dataset, snap.sequence)
    new_index = state.indexes.get(new_snapshot)
    new_position = new_index.position[(correction.unit, stored.track.track_id)]
    return Response(new_index.json_of(new_position), status_code=201, media_type="application/json")
