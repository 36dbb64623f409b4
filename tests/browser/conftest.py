"""A real ``autolabel serve`` on a store written by the product's writers, and one headless
Chromium (Debian's, driven by Playwright; nothing is downloaded) for the whole session.

Store ``sim`` (the simulator's HDL-64 over parked cars, tests.autolabel.refine.lidar_scene):
  street: 3 frames of the same 120,000-point sweep; ground truth tracks 1, 2 on cars B and C
          (unscored); run r1's auto track 1 on car A, 0.3 m off, scores 0.15, 0.35, 0.6;
          car D has no track (for the new-track test).
  side:   3 frames of 2,000 points; run r1's auto track 1, scores 0.25, 0.5, 0.8.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest

from autolabel.data.types import Frame, Track
from storage.api_keys import create_key
from storage.ingest import ingest_sources
from storage.layout import Store, open_store
from storage.tracks import write_tracks
from tests.autolabel.refine.lidar_scene import parked_car_boxes, parked_car_sweep
from tests.conftest import REPO
from tests.storage.samples import synthetic_source

SWEEP_POINTS = 120_000
CAR_A, CAR_B, CAR_C, CAR_D = parked_car_boxes()
STREET_SCORES = (0.15, 0.35, 0.6)
SIDE_SCORES = (0.25, 0.5, 0.8)
TRACK_OFFSET_M = 0.3  # run r1's box on car A sits this far ahead of the car
SCREENSHOTS = REPO / "benchmarks" / "out" / "review_page"


def street_sweep() -> np.ndarray:
    """(120000, 4) float32: the parked cars' sweep, padded with walls 30-40 m away."""
    cars = parked_car_sweep()
    rng = np.random.default_rng(5)
    n = SWEEP_POINTS - len(cars)
    angle, reach = rng.uniform(-np.pi, np.pi, n), rng.uniform(30, 40, n)
    walls = np.column_stack([reach * np.cos(angle), reach * np.sin(angle), rng.uniform(-1.7, 3.0, n), rng.random(n)])
    return np.vstack([cars, walls.astype(np.float32)])


def _track(track_id: int, box: np.ndarray, scores: tuple[float, ...] | None, offset: float = 0.0) -> Track:
    boxes = np.tile(box, (3, 1))
    boxes[:, 0] += offset * np.cos(box[6])
    boxes[:, 1] += offset * np.sin(box[6])
    return Track(track_id, "Car", np.arange(3), boxes, scores=None if scores is None else np.array(scores))


def build_store(root: Path) -> Store:
    store = open_store(root)
    street = street_sweep()
    small = street[:: SWEEP_POINTS // 2000][:2000]
    street_frames = [Frame(i, street.copy(), 0.1 * i) for i in range(3)]
    side_frames = [Frame(i, small.copy(), 0.1 * i) for i in range(3)]
    truth = (_track(1, CAR_B, None), _track(2, CAR_C, None))
    sources = [synthetic_source("street", street_frames, truth), synthetic_source("side", side_frames)]
    ingest_sources(store, "sim", "synthetic", Path("/synthetic"), sources, progress=False)
    car_a = _track(1, CAR_A, STREET_SCORES, TRACK_OFFSET_M)
    write_tracks(store, "sim", "street", [car_a], "r1", source="auto", model_id="m1")
    write_tracks(store, "sim", "side", [_track(1, CAR_B, SIDE_SCORES)], "r1", source="auto", model_id="m1")
    return store


@dataclass(frozen=True)
class Served:
    """The running service: its URL, its store and a key of each scope."""

    url: str
    store: Store
    read_key: str
    write_key: str


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextmanager
def serve(root: Path, prefect_api_url: str | None = None) -> Iterator[Served]:
    """``autolabel serve`` in a subprocess over a fresh store under ``root``, with or without a Prefect API."""
    store = build_store(root / "store")
    _, read_key = create_key(store, "read", "reader")
    _, write_key = create_key(store, "write", "writer")
    port = _free_port()
    env = {**os.environ, "AUTOLABEL_STORE_ROOT": str(store.root), "AUTOLABEL_DATA_ROOTS": str(root)}
    env.pop("PREFECT_API_URL", None)
    if prefect_api_url is not None:
        env["AUTOLABEL_PREFECT_API_URL"] = prefect_api_url
    log = open(root / "serve.log", "wb")  # closed below
    command = [str(Path(sys.executable).with_name("autolabel")), "serve", "--port", str(port), "--log-level", "warning"]
    server = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"{url}/health", timeout=1).status_code < 500:
                    break
            except httpx.TransportError:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"autolabel serve did not start: {(root / 'serve.log').read_text()[-2000:]}")
            time.sleep(0.2)
        yield Served(url, store, read_key, write_key)
    finally:
        server.terminate()
        server.wait(timeout=10)
        log.close()


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """A server without Prefect over a fresh store (one per test module)."""
    with serve(tmp_path_factory.mktemp("review-page")) as running:
        yield running


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    """One headless Debian Chromium for the session (skipped where it is not installed)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is in the test extra")
    executable = shutil.which("chromium") or "/usr/bin/chromium"
    if not Path(executable).is_file():
        pytest.skip("Debian's chromium is not installed (make test installs it: apt-get install -y chromium)")
    with sync_api.sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=executable, args=["--no-sandbox"])
        yield chromium
        chromium.close()


@pytest.fixture()
def page(browser: object) -> Iterator[object]:
    """A fresh tab in its own context (so its own sessionStorage)."""
    context = browser.new_context(viewport={"width": 1500, "height": 1000})
    tab = context.new_page()
    yield tab
    context.close()
