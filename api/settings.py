"""The service's settings, from ``AUTOLABEL_*`` environment variables (pydantic-settings).

Lists (data roots, CORS origins) are comma-separated: ``AUTOLABEL_DATA_ROOTS=/data,/mnt/kitti``.
The Prefect API URL is read from ``AUTOLABEL_PREFECT_API_URL`` or Prefect's own
``PREFECT_API_URL``; without either, POST /runs answers 503 and everything else still works.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from pydantic import AliasChoices, Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from storage.layout import DEFAULT_STORE_ROOT
from storage.object_store import is_s3_url, normalise_s3_url


class Settings(BaseSettings):
    """Everything the API can be configured with; unknown keyword arguments are errors."""

    model_config = SettingsConfigDict(env_prefix="AUTOLABEL_", extra="forbid", populate_by_name=True)

    store_root: str = Field(
        str(DEFAULT_STORE_ROOT), description="Root folder of the Parquet store, or s3://bucket/prefix."
    )
    data_roots: Annotated[tuple[Path, ...], NoDecode] = Field(
        (Path("data"),),
        description="Folders that requests may name files in (run parameters, export targets). "
        "Relative paths in requests are taken relative to the first.",
    )
    export_dir: Path | None = Field(
        None, description="Where POST /sequences/{id}/exports writes; default: <first data root>/exports."
    )
    cors_origins: Annotated[tuple[str, ...], NoDecode] = Field(
        (), description="Origins allowed by CORS (e.g. http://localhost:5173); none by default."
    )
    prefect_api_url: str | None = Field(
        None,
        validation_alias=AliasChoices("AUTOLABEL_PREFECT_API_URL", "PREFECT_API_URL", "prefect_api_url"),
        description="Prefect server API, e.g. http://prefect-server:4200/api.",
    )
    prefect_deployment: str = Field(
        "autolabel", description="Deployment name: POST /runs starts '<flow>/<prefect_deployment>'."
    )
    prefect_timeout_s: float = Field(5.0, gt=0, description="Timeout of each call to the Prefect API.")
    max_queued_runs: int = Field(8, ge=0, description="POST /runs answers 429 past this many unfinished runs.")
    runs_per_minute: float = Field(6.0, gt=0, description="Runs one key may start per minute (sustained).")
    run_burst: int = Field(3, ge=1, description="Runs one key may start back to back.")
    corrections_per_minute: float = Field(
        120.0, gt=0, description="Corrections one key may post per minute (sustained); more get 429."
    )
    correction_burst: int = Field(30, ge=1, description="Corrections one key may post back to back.")
    exports_per_minute: float = Field(
        30.0, gt=0, description="Exports (downloads and written files) one key may ask for per minute; more get 429."
    )
    export_burst: int = Field(10, ge=1, description="Exports one key may ask for back to back.")
    max_body_bytes: int = Field(1 << 20, ge=1024, description="Larger request bodies get 413.")
    max_running_exports: int = Field(2, ge=1, description="MCAP exports written at once; more get 429.")
    max_page_tracks: int = Field(1000, ge=1, description="Largest `limit` of a tracks page.")
    public_docs: bool = Field(False, description="Serve /docs and /openapi.json without a key.")
    snapshot_cache_size: int = Field(32, ge=1, description="Sequences kept in memory.")
    store_recheck_s: float = Field(
        2.0,
        ge=0,
        description="Seconds between full checks of the store's files (0: on every request); "
        "commits are seen at once, a file damaged in place within this time.",
    )

    @field_validator("store_root", mode="before")
    @classmethod
    def _root_text(cls, value: Any) -> Any:
        return str(value) if isinstance(value, Path) else value

    @field_validator("data_roots", "cors_origins", mode="before")
    @classmethod
    def _split_commas(cls, value: Any) -> Any:
        if isinstance(value, str):
            return tuple(part.strip() for part in value.split(",") if part.strip())
        return value

    @model_validator(mode="after")
    def _absolute_roots(self) -> Settings:
        if not self.data_roots:
            raise ValueError("data_roots must name at least one folder")
        if is_s3_url(self.store_root):
            self.store_root = normalise_s3_url(self.store_root)
        else:
            self.store_root = str(Path(self.store_root).expanduser().resolve())
        self.data_roots = tuple(root.expanduser().resolve() for root in self.data_roots)
        base = self.export_dir if self.export_dir is not None else self.data_roots[0] / "exports"
        self.export_dir = base.expanduser().resolve()
        if not any(self.export_dir.is_relative_to(root) for root in self.data_roots):
            raise ValueError(f"export_dir {self.export_dir} must lie inside one of the data roots")
        return self

    @property
    def exports_folder(self) -> Path:
        """The resolved export folder (always set after validation)."""
        return self.export_dir if self.export_dir is not None else self.data_roots[0] / "exports"
