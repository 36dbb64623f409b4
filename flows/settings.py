"""Settings of the flows, from ``AUTOLABEL_*`` environment variables (pydantic-settings).

    AUTOLABEL_STORE_ROOT=/data/store        the Parquet store (the API reads the same variable)
    AUTOLABEL_TASK_RUNNER=threads|dask|ray  how per-sequence tasks fan out
    AUTOLABEL_DASK_ADDRESS=tcp://host:8786  the Dask scheduler to use (none: a local cluster); with Ray,
                                            AUTOLABEL_CLUSTER_ADDRESS names the Ray cluster (either name works)
    AUTOLABEL_MAX_WORKERS=2                 threads of the thread pool
    AUTOLABEL_DEVICE=cpu                    torch device of tracking (training follows its preset)
    AUTOLABEL_TORCH_THREADS=1               torch CPU threads per tracking task (the pool runs several)
    AUTOLABEL_WORK_DIR=/data/work           scratch data a flow generates (default: STORE_ROOT/../work)
    AUTOLABEL_PROGRESS=true                 training's tqdm bars on stderr

Nothing needs a Prefect server set up by hand: with no ``PREFECT_API_URL`` a flow run starts
Prefect's temporary local server. Dask and Ray are imported only when chosen.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from prefect.task_runners import TaskRunner, ThreadPoolTaskRunner
from pydantic import AliasChoices, Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from autolabel.errors import ConfigError
from storage.layout import DEFAULT_STORE_ROOT, Store, open_store
from storage.object_store import is_s3_url

TaskRunnerKind = Literal["threads", "dask", "ray"]


class FlowSettings(BaseSettings):
    """Where the flows keep data and how they fan out; unknown keyword arguments are errors."""

    model_config = SettingsConfigDict(env_prefix="AUTOLABEL_", extra="forbid", populate_by_name=True)

    store_root: Path = Field(DEFAULT_STORE_ROOT, description="Root folder of the Parquet store, or s3://bucket/prefix.")
    task_runner: TaskRunnerKind = Field("threads", description="threads (default), dask or ray.")
    cluster_address: str | None = Field(
        None,
        description="Dask scheduler / Ray cluster address; None starts a local cluster.",
        validation_alias=AliasChoices("AUTOLABEL_DASK_ADDRESS", "AUTOLABEL_CLUSTER_ADDRESS"),
    )
    max_workers: int = Field(2, ge=1, description="Threads of the default thread-pool task runner.")
    device: str = Field("cpu", description="Torch device for tracking (pseudo-labelling, auto-labelling).")
    torch_threads: int = Field(
        1, ge=1, description="Torch CPU threads of each tracking task (max_workers tasks run at once)."
    )
    work_dir: Path | None = Field(None, description="Scratch data the flows generate; None: beside the store.")
    progress: bool = Field(True, description="tqdm bars of training on stderr (runs always log progress).")

    @property
    def scratch_dir(self) -> Path:
        """``work_dir``, or the folder ``work`` beside the store root (on the same volume)."""
        if self.work_dir is not None:
            return self.work_dir
        if is_s3_url(self.store_root):  # a store on object storage: its local scratch folder
            return settings_store(self).root / "work"
        return self.store_root.resolve().parent / "work"


def load_settings(store_root: str | Path | None = None) -> FlowSettings:
    """The settings from the environment; ``store_root`` (a flow parameter) wins when given."""
    settings = FlowSettings()
    if store_root is not None:
        settings = settings.model_copy(update={"store_root": Path(store_root)})
    return settings


def settings_store(settings: FlowSettings) -> Store:
    """The store the settings name (created when absent)."""
    return open_store(settings.store_root)


def _missing(kind: str, package: str) -> ConfigError:
    return ConfigError(
        f"AUTOLABEL_TASK_RUNNER={kind} needs the {package} package (pip install {package}), which is not installed"
    )


def build_task_runner(settings: FlowSettings) -> TaskRunner:
    """A fresh task runner of ``settings.task_runner``; ConfigError when its package is missing.

    Dask and Ray connect to ``cluster_address`` when set, else start a local cluster.
    """
    options: dict[str, Any] = {}
    if settings.cluster_address is not None:
        options["address"] = settings.cluster_address
    if settings.task_runner == "dask":
        try:
            from prefect_dask import DaskTaskRunner
        except ImportError as error:
            raise _missing("dask", "prefect-dask") from error
        return DaskTaskRunner(**options)
    if settings.task_runner == "ray":
        try:
            from prefect_ray import RayTaskRunner
        except ImportError as error:
            raise _missing("ray", "prefect-ray") from error
        return RayTaskRunner(**options)
    return ThreadPoolTaskRunner(max_workers=settings.max_workers)
