"""A real store written by the project's own writers, the app over it, and keys of each scope.

Store ``synth`` (no data from ../shared needed):
  s1: 20 frames; ground truth tracks 1, 2, 3 (Car, Pedestrian, Car); run r1 (auto, model m1,
      round 1): 5 scored Car tracks 1..5; run r2 (pseudo, model m2): 2 scored Van tracks 1, 2.
  s2: 10 frames, no tracks.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from api.main import create_app
from api.runs_backend import RunsBackend
from api.settings import Settings
from autolabel.data.types import Track
from storage.api_keys import create_key
from storage.ingest import ingest_sources
from storage.layout import Store, open_store
from storage.tracks import write_tracks
from tests.storage.samples import random_frame, synthetic_source

S1_FRAMES, S2_FRAMES = 20, 10


def make_track(track_id: int, frames: range, category: str = "Car", seed: int = 0, scored: bool = False) -> Track:
    rng = np.random.default_rng(seed * 1000 + track_id)
    n = len(frames)
    boxes = np.column_stack(
        [
            rng.uniform(-20, 20, (n, 3)),
            rng.uniform(0.5, 2.0, n),  # w
            rng.uniform(1.0, 5.0, n),  # l
            rng.uniform(1.0, 2.0, n),  # h
            rng.uniform(-np.pi, np.pi, n),
        ]
    )
    return Track(
        track_id=track_id,
        category=category,
        frames=np.array(list(frames), dtype=np.int64),
        boxes=boxes,
        scores=rng.uniform(0.05, 0.95, n) if scored else None,
    )


GROUND_TRUTH = (
    make_track(1, range(0, 20)),
    make_track(2, range(3, 9), "Pedestrian"),
    make_track(3, range(10, 20)),
)
RUN_R1 = tuple(make_track(i, range(i, 15 + i), seed=1, scored=True) for i in range(1, 6))
RUN_R2 = tuple(make_track(i, range(0, 10), "Van", seed=2, scored=True) for i in (1, 2))


def build_store(root: Path) -> Store:
    """The synthetic store described above, at ``root``."""
    store = open_store(root)
    s1 = synthetic_source("s1", [random_frame(i, 50) for i in range(S1_FRAMES)], GROUND_TRUTH)
    s2 = synthetic_source("s2", [random_frame(i, 30) for i in range(S2_FRAMES)])
    ingest_sources(store, "synth", "synthetic", Path("/synthetic"), [s1, s2], progress=False)
    write_tracks(store, "synth", "s1", RUN_R1, "r1", source="auto", model_id="m1", round=1)
    write_tracks(store, "synth", "s1", RUN_R2, "r2", source="pseudo", model_id="m2")
    return store


@dataclass
class ApiEnv:
    """A store, settings over it, a client, and keys: read, write."""

    store: Store
    data_root: Path
    settings: Settings
    client: TestClient
    read_key: str
    write_key: str

    @property
    def read(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.read_key}"}

    @property
    def write(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.write_key}"}


def wait_until_checked(client: TestClient) -> None:
    """Until the app's background check of the store is done (GET /ready then says ready or degraded)."""
    views = client.app.state.autolabel.cursors.views
    views.refresh()  # what the first request does: starts the check
    assert views.checked.wait(timeout=60), "the store check did not finish"


def make_env(data_root: Path, runs_backend: RunsBackend | None = None, **overrides: object) -> ApiEnv:
    """The synth store under ``data_root``, an app over it, and a read and a write key.

    The per-key budgets of corrections and exports are lifted (tests/api/test_limits.py sets
    its own), so the shared read key's many exports across this folder's tests never get 429.
    """
    overrides = {"export_burst": 10_000, "correction_burst": 10_000} | overrides
    store = build_store(data_root / "store")
    settings = Settings(store_root=store.root, data_roots=(data_root,), **overrides)
    client = TestClient(create_app(settings, runs_backend=runs_backend), raise_server_exceptions=False)
    wait_until_checked(client)
    _, read_key = create_key(store, "read", "reader")
    _, write_key = create_key(store, "write", "writer")
    return ApiEnv(store, data_root.resolve(), settings, client, read_key, write_key)


@pytest.fixture(scope="session")
def api_env(tmp_path_factory: pytest.TempPathFactory) -> ApiEnv:
    """Shared by the tests that only read (nothing may write into it)."""
    return make_env(tmp_path_factory.mktemp("api-read"))


@pytest.fixture()
def writable_env(tmp_path: Path) -> ApiEnv:
    """A fresh store for a test that writes (corrections, exports)."""
    return make_env(tmp_path)


@pytest.fixture(scope="session")
def evaluate_deployment(prefect_harness: None) -> str:
    """Register the project's evaluate flow as deployment 'evaluate/autolabel'; -> the Prefect API URL."""
    from prefect.settings import PREFECT_API_URL

    from flows.evaluate import evaluate

    evaluate.to_deployment(name="autolabel").apply()
    return str(PREFECT_API_URL.value())
