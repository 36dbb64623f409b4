"""Models of the service routes (liveness, readiness) and of written exports."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

ExportFormat = Literal["kitti", "openlabel", "mcap"]


class Health(BaseModel):
    status: Literal["ok"]


class DamagedUnit(BaseModel):
    """One committed write unit that cannot be read whole (left out of every answer)."""

    unit: str = Field(description="DATASET:SEQUENCE:UNIT", examples=["kitti:0003:ingest"])
    file: str = Field(examples=["frames.parquet"])
    problem: str = Field(examples=["not a readable Parquet file (truncated or overwritten?)"])


class Ready(BaseModel):
    """Whether the store answers, and whether the Prefect API does."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"status": "ready", "store": "ok", "prefect": "absent", "sequences": 21}]}
    )

    status: Literal["ready", "degraded", "checking"] = Field(
        description="'degraded': labels serve, but runs cannot start or some units are damaged; "
        "'checking': labels serve while the store's files are checked (after start-up, or after a read "
        "failed), 'damaged' lists what is found so far."
    )
    store: Literal["ok"]
    prefect: Literal["reachable", "unreachable", "absent"]
    sequences: int = Field(description="Ingested sequences in the store.")
    damaged: list[DamagedUnit] = Field(
        default_factory=list,
        description="Damaged units: their routes answer 503; repair with autolabel store check --quarantine.",
    )


class ExportCreate(BaseModel):
    """Write an export into the export folder instead of downloading it."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"format": "kitti", "target": "exports/0000.txt", "run_id": "3f2a"}]},
    )

    format: ExportFormat
    target: str = Field(min_length=1, max_length=1024, description="File inside the export folder.")
    overwrite: bool = False
    category: str | None = Field(None, max_length=64)
    source: Literal["ground_truth", "pseudo", "auto", "human_reviewed"] | None = None
    run_id: str | None = Field(None, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")
    model_id: str | None = Field(None, max_length=128)
    min_confidence: float | None = Field(None, ge=0, le=1)


class ExportWritten(BaseModel):
    path: str
    format: ExportFormat
    bytes: int
    tracks: int
