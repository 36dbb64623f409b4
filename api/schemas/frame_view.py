"""Models of the review page's data routes: fitting a box at a click, and starting a new track.

Boxes are LiDAR-frame ``(x, y, z, w, l, h, yaw)``, metres and radians (api.schemas.tracks).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, field_validator

from api.schemas.review import MAX_CORRECTED_BOXES, BoxIn, distinct_frames

POINT_COUNT_HEADER = "X-Autolabel-Point-Count"


class FitBoxRequest(BaseModel):
    """Where a person clicked in the bird's-eye view: LiDAR frame x, y (m)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"x": 10.2, "y": 3.1}]})

    x: float
    y: float

    @field_validator("x", "y")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value) or abs(value) > 1e4:
            raise ValueError("must be a finite number of at most 1e4 metres")
        return value


class FittedBox(BaseModel):
    """The box fitted to the clicked cluster (yaw along its longer side, known modulo pi)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"x": 10.0, "y": 3.0, "z": -0.98, "w": 1.7, "l": 4.3, "h": 1.5, "yaw": 0.6, "num_points": 1104}
            ]
        }
    )

    x: float
    y: float
    z: float
    w: float
    l: float  # noqa: E741 (the box convention's name for the length)
    h: float
    yaw: float
    num_points: int = Field(description="Points of the cluster the box was fitted to.")
    ground_z: float = Field(description="Height of the ground under the box (m).")


class NewTrackCreate(BaseModel):
    """A track a person starts: its category and its first box(es), human-reviewed."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "category": "Car",
                    "boxes": [{"frame": 0, "x": 10.0, "y": 3.0, "z": -0.98, "w": 1.7, "l": 4.3, "h": 1.5, "yaw": 0.6}],
                }
            ]
        },
    )

    category: str = Field(max_length=64, description="One of the KITTI categories, e.g. Car.")
    boxes: list[BoxIn] = Field(min_length=1, max_length=MAX_CORRECTED_BOXES)
    comment: str | None = Field(None, max_length=2000)

    @field_validator("boxes")
    @classmethod
    def _frames_distinct(cls, boxes: list[BoxIn]) -> list[BoxIn]:
        return distinct_frames(boxes, "each frame may have at most one box")
