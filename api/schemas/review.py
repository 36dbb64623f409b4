"""Models of the review queue and of corrections (a person's corrected boxes)."""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator

from api.ids import SEQUENCE_ID_EXAMPLE, TRACK_ID_EXAMPLE

MAX_CORRECTED_BOXES = 100_000


class QueuedFramePublic(BaseModel):
    """A frame to review, with its lowest and mean box score."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "sequence_id": SEQUENCE_ID_EXAMPLE,
                    "frame": 57,
                    "min_confidence": 0.12,
                    "mean_confidence": 0.55,
                    "num_boxes": 6,
                    "lowest_track": TRACK_ID_EXAMPLE,
                }
            ]
        }
    )

    sequence_id: str
    frame: int
    min_confidence: float
    mean_confidence: float
    num_boxes: int = Field(description="Scored boxes in the frame not yet reviewed.")
    lowest_track: str = Field(description="Id of the track whose box scores lowest here.")


class ReviewQueue(BaseModel):
    items: list[QueuedFramePublic]


class BoxIn(BaseModel):
    """A corrected box: LiDAR frame, metres and radians."""

    model_config = ConfigDict(extra="forbid")

    frame: int = Field(ge=0, le=10_000_000)
    x: float
    y: float
    z: float
    w: float = Field(gt=0, le=100)
    l: float = Field(gt=0, le=100)  # noqa: E741
    h: float = Field(gt=0, le=100)
    yaw: float

    @field_validator("x", "y", "z", "yaw")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value) or abs(value) > 1e6:
            raise ValueError("must be a finite number of at most 1e6 in size")
        return value


class CorrectedBoxIn(BoxIn):
    """A box of a corrected track, and whether the person reviewed it."""

    reviewed: bool = Field(
        True,
        description="The person moved, drew or accepted this box. false: a box of the track left as the "
        "labeller made it; it keeps its confidence, and SEMIM trusts it only that far.",
    )


def distinct_frames(boxes: list[BoxIn], message: str) -> list[BoxIn]:
    """``boxes`` unchanged, or ValueError(message) (a 422) when two of them share a frame."""
    frames = [box.frame for box in boxes]
    if len(set(frames)) != len(frames):
        raise ValueError(message)
    return boxes


class CorrectionCreate(BaseModel):
    """The track's boxes as a person corrected them; they replace the track's boxes.

    Frames left out had no object (a false box removed); an empty list marks the whole track
    as a false positive.
    """

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "boxes": [
                        {
                            "frame": 0,
                            "x": 12.0,
                            "y": -3.4,
                            "z": -0.8,
                            "w": 1.6,
                            "l": 3.9,
                            "h": 1.5,
                            "yaw": 0.0,
                        }
                    ],
                    "category": "Car",
                    "comment": "tightened the box",
                }
            ]
        },
    )

    boxes: list[CorrectedBoxIn] = Field(max_length=MAX_CORRECTED_BOXES)
    category: str | None = Field(None, description="New category; default: the track's.")
    comment: str | None = Field(None, max_length=2000)

    @field_validator("boxes")
    @classmethod
    def _frames_distinct(cls, boxes: list[CorrectedBoxIn]) -> list[CorrectedBoxIn]:
        return distinct_frames(boxes, "each frame may have at most one corrected box")
