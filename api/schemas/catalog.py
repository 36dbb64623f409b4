"""Response models of the catalog: datasets, sequences, frames."""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from api.ids import SEQUENCE_ID_EXAMPLE


class DatasetPublic(BaseModel):
    """One dataset: its sequences, and their frames and points summed."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"name": "kitti", "num_sequences": 21, "num_frames": 8008, "num_points": 966_000_000}]
        }
    )

    name: str
    num_sequences: int
    num_frames: int
    num_points: int


class DatasetList(BaseModel):
    items: list[DatasetPublic]


class SequencePublic(BaseModel):
    """One ingested sequence, without its frames."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": SEQUENCE_ID_EXAMPLE,
                    "dataset": "kitti",
                    "name": "0000",
                    "num_frames": 154,
                    "num_missing": 0,
                    "num_empty": 0,
                    "num_points": 18_000_000,
                    "channels": ["x", "y", "z", "reflectance"],
                    "source_format": "kitti",
                    "ingested_at": "2026-01-05T10:00:00Z",
                }
            ]
        }
    )

    id: str = Field(description="Sequence id DATASET:SEQUENCE, used in every /sequences/{sequence_id} URL.")
    dataset: str
    name: str
    num_frames: int
    num_missing: int = Field(description="Frames with no sweep recorded.")
    num_empty: int = Field(description="Recorded sweeps with no finite point.")
    num_points: int
    channels: list[str]
    source_format: str
    ingested_at: datetime


class SequenceList(BaseModel):
    dataset: str
    items: list[SequencePublic]


class FramePublic(BaseModel):
    """One frame's facts (no points)."""

    index: int
    timestamp: float = Field(description="Seconds.")
    num_points: int
    missing: bool


class UnitPublic(BaseModel):
    """One committed write unit of a sequence and how many tracks it holds."""

    unit: str = Field(description="'ingest' (ground truth), 'run-<run id>' or 'review-...' (a correction).")
    num_tracks: int
    num_boxes: int


class SequenceDetail(SequencePublic):
    """A sequence with its frames, timestamps and the tracks of each write unit."""

    num_tracks: int
    num_boxes: int
    units: list[UnitPublic]
    frames: list[FramePublic]
