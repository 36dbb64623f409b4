"""GET /review-queue: the frames to review first, lowest confidence first."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from api.auth import ReadKey
from api.deps import StateDep
from api.errors import error_responses
from api.ids import (
    DATASET_PATTERN,
    RUN_ID_PATTERN,
    SEQUENCE_ID_EXAMPLE,
    SEQUENCE_ID_PATTERN,
    parse_sequence_id,
    sequence_id,
    track_id,
)
from api.schemas.review import QueuedFramePublic, ReviewQueue
from storage.datasets import get_sequence
from storage.review_queue import review_queue

router = APIRouter(tags=["review"])


@router.get("/review-queue", response_model=ReviewQueue, responses=error_responses(401, 403, 404, 503))
def get_review_queue(
    _: ReadKey,
    state: StateDep,
    sequence_id_filter: Annotated[
        str | None,
        Query(
            alias="sequence_id",
            pattern=SEQUENCE_ID_PATTERN,
            description="Only this sequence (default: the whole store).",
            examples=[SEQUENCE_ID_EXAMPLE],
        ),
    ] = None,
    dataset: Annotated[
        str | None, Query(pattern=DATASET_PATTERN, description="Only this dataset.", examples=["kitti"])
    ] = None,
    category: Annotated[str | None, Query(max_length=64, description="Only boxes of this category, e.g. Car.")] = None,
    run_id: Annotated[str | None, Query(pattern=RUN_ID_PATTERN, description="Only boxes of this run.")] = None,
    limit: Annotated[int, Query(ge=1, le=1000, description="Frames to return.")] = 50,
) -> ReviewQueue:
    """Frames with scored, not yet reviewed boxes, lowest box score first.

    Correcting a track (POST /tracks/{track_id}/corrections) takes its frames off the queue.
    """
    cursor = state.cursor()
    sequence = None
    if sequence_id_filter is not None:
        dataset, sequence = parse_sequence_id(sequence_id_filter)
        get_sequence(cursor, state.store, dataset, sequence)  # 404 for an unknown sequence
    rows = review_queue(cursor, limit, dataset, sequence, category, run_id, store=state.store)
    return ReviewQueue(
        items=[
            QueuedFramePublic(
                sequence_id=sequence_id(row.dataset, row.sequence),
                frame=row.frame,
                min_confidence=row.min_score,
                mean_confidence=row.mean_score,
                num_boxes=row.num_boxes,
                lowest_track=track_id(row.dataset, row.sequence, row.lowest_unit, row.lowest_track_id),
            )
            for row in rows
        ]
    )
