"""Models of runs: starting a Prefect flow, and reading its state and metrics."""

from __future__ import annotations

import math
import re
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, JsonValue, StringConstraints, field_validator

from api.ids import SEQUENCE_ID_EXAMPLE

Flow = Literal["semim", "auto_label", "evaluate"]
PARAMETER_NAME_PATTERN = r"^[A-Za-z_][A-Za-z0-9_]{0,63}$"
ParameterName = Annotated[str, StringConstraints(pattern=PARAMETER_NAME_PATTERN)]
_PARAMETER_NAME = re.compile(PARAMETER_NAME_PATTERN)
MAX_PARAMETERS = 64
MAX_DEPTH = 4
MAX_STRING = 4096


def _check_value(value: Any, where: str, depth: int) -> None:
    if depth > MAX_DEPTH:
        raise ValueError(f"{where}: nested deeper than {MAX_DEPTH} levels")
    if isinstance(value, str) and len(value) > MAX_STRING:
        raise ValueError(f"{where}: strings are at most {MAX_STRING} characters")
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}: NaN and Infinity are not JSON numbers")
    if isinstance(value, dict):
        for key, item in value.items():
            if not _PARAMETER_NAME.match(key):
                raise ValueError(f"{where}: key {key!r} is not a parameter name (letters, digits, _)")
            _check_value(item, f"{where}.{key}", depth + 1)
    if isinstance(value, list):
        for i, item in enumerate(value):
            _check_value(item, f"{where}[{i}]", depth + 1)


class RunCreate(BaseModel):
    """Which flow to start, with which parameters (paths must lie in the data roots)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "flow": "auto_label",
                    "parameters": {"sequence_id": SEQUENCE_ID_EXAMPLE, "checkpoint": "models/r2.pt"},
                }
            ]
        },
    )

    flow: Flow
    parameters: dict[ParameterName, JsonValue] = Field(default_factory=dict, max_length=MAX_PARAMETERS)

    @field_validator("parameters")
    @classmethod
    def _bounded(cls, parameters: dict[ParameterName, JsonValue]) -> dict[ParameterName, JsonValue]:
        _check_value(parameters, "parameters", 0)
        return parameters


class RunAccepted(BaseModel):
    """A flow run created on the Prefect server; poll GET /runs/{run_id}."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "run_id": "0d7e6c1e-8f4b-4c3f-9a59-2b8e2f1f3c10",
                    "flow": "semim",
                    "deployment": "semim/autolabel",
                    "state": "SCHEDULED",
                }
            ]
        }
    )

    run_id: str
    flow: Flow
    deployment: str
    state: str | None


class MetricPublic(BaseModel):
    name: str
    value: float
    round: int | None
    recorded_at: datetime


class RunSequencePublic(BaseModel):
    """A sequence the run wrote tracks for."""

    sequence_id: str
    num_tracks: int
    num_boxes: int


class RunPublic(BaseModel):
    """A run's state (from Prefect) and what it left in the store (metrics, tracks)."""

    run_id: str
    prefect: Literal["reachable", "unreachable", "absent"] = Field(
        description="Whether the Prefect API answered; 'absent' when none is configured."
    )
    name: str | None = Field(description="Prefect flow run name, when Prefect knows the run.")
    state: str | None = Field(description="Prefect state type (SCHEDULED, RUNNING, COMPLETED, ...).")
    state_name: str | None
    created: datetime | None
    start_time: datetime | None
    end_time: datetime | None
    metrics: dict[str, float] = Field(description="The latest value of each recorded metric.")
    metric_history: list[MetricPublic]
    sequences: list[RunSequencePublic]
