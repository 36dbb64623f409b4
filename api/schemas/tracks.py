"""Response models of tracks and boxes.

Boxes are LiDAR-frame ``(x, y, z, w, l, h, yaw)``: centre (m), width across, length along the
heading, height (m), yaw about z (rad, 0 = +x). ``score`` is the per-box confidence in [0, 1],
null for ground truth and human-reviewed boxes.
"""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from api.ids import SEQUENCE_ID_EXAMPLE, TRACK_ID_EXAMPLE

Source = Literal["ground_truth", "pseudo", "auto", "human_reviewed"]
_BOX_EXAMPLE = {
    "frame": 0,
    "x": 12.1,
    "y": -3.4,
    "z": -0.8,
    "w": 1.6,
    "l": 3.9,
    "h": 1.5,
    "yaw": 0.02,
    "score": 0.91,
}


class BoxPublic(BaseModel):
    """A track's box in one frame."""

    model_config = ConfigDict(json_schema_extra={"examples": [_BOX_EXAMPLE]})

    frame: int
    x: float
    y: float
    z: float
    w: float
    l: float  # noqa: E741 (the box convention's name for the length)
    h: float
    yaw: float
    score: float | None


class ReviewPublic(BaseModel):
    """For a human-reviewed track: who corrected which track, and when."""

    reviewer: str
    reviewed_at: datetime
    corrects: str = Field(description="Id of the corrected track.")
    comment: str | None


class TrackPublic(BaseModel):
    """One track with every box, its confidence and its provenance."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": TRACK_ID_EXAMPLE,
                    "sequence_id": SEQUENCE_ID_EXAMPLE,
                    "unit": "run-3f2a",
                    "track_id": 12,
                    "category": "Car",
                    "source": "auto",
                    "run_id": "3f2a",
                    "model_id": "m2track-r2",
                    "round": 2,
                    "num_boxes": 1,
                    "first_frame": 0,
                    "last_frame": 0,
                    "confidence": 0.91,
                    "review": None,
                    "boxes": [_BOX_EXAMPLE],
                }
            ]
        }
    )

    id: str = Field(description="Track id DATASET:SEQUENCE:UNIT:TRACK, unique in the store.")
    sequence_id: str
    unit: str = Field(description="Write unit holding the track.")
    track_id: int = Field(description="The track's number within its unit (KITTI track id).")
    category: str
    source: Source
    run_id: str | None
    model_id: str | None
    round: int | None = Field(description="SEMIM round that produced the track, when known.")
    num_boxes: int
    first_frame: int | None
    last_frame: int | None
    confidence: float | None = Field(description="Mean box score; null when the boxes have none.")
    review: ReviewPublic | None
    boxes: list[BoxPublic]


class TrackPage(BaseModel):
    """One page of a sequence's tracks; pass next_cursor as ?cursor= for the next page."""

    sequence_id: str
    total: int = Field(description="Tracks matching the filters, over all pages.")
    items: list[TrackPublic]
    next_cursor: str | None = Field(description="Null on the last page.")


class FrameBox(BaseModel):
    """One box of a frame, with its track's id and provenance (for a viewer)."""

    track: str = Field(description="Track id.")
    track_id: int
    category: str
    source: Source
    run_id: str | None
    model_id: str | None
    x: float
    y: float
    z: float
    w: float
    l: float  # noqa: E741
    h: float
    yaw: float
    score: float | None


class FrameBoxes(BaseModel):
    """Every box in one frame."""

    sequence_id: str
    frame: int
    timestamp: float = Field(description="Seconds.")
    missing: bool = Field(description="True when no sweep was recorded for this frame.")
    boxes: list[FrameBox]
