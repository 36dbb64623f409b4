"""Shared fixtures: paths to the real data in ../shared (skipped with a reason where absent), and the
one Prefect test harness of the session.

The harness (a temporary Prefect server and database) starts once, on first use, and takes
several seconds; every test that runs a flow or talks to a Prefect server shares it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
KITTI_MINI = SHARED_DATA / "kitti-tracking-mini" / "training"
MCAP_DIR = SHARED_DATA / "mcap"
AV2_LOG = SHARED_DATA / "av2-sensor-sample" / "val" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    """Root of the real KITTI tracking mini set (velodyne/, label_02/, calib/)."""
    if not (KITTI_MINI / "velodyne" / "0000").is_dir():
        pytest.skip(f"real KITTI data not found at {KITTI_MINI} (needs ../shared/data beside the repo)")
    return KITTI_MINI


@pytest.fixture(scope="session")
def mcap_dir() -> Path:
    """Folder holding the real Ouster MCAP recordings."""
    if not (MCAP_DIR / "ouster-os1-64-ros2.mcap").is_file():
        pytest.skip(f"real MCAP recordings not found at {MCAP_DIR} (needs ../shared/data beside the repo)")
    return MCAP_DIR


@pytest.fixture(scope="session")
def av2_log() -> Path:
    """One real Argoverse 2 sensor log (two sweeps, 81 labelled tracks on each)."""
    if not (AV2_LOG / "annotations.feather").is_file():
        pytest.skip(f"real Argoverse 2 log not found at {AV2_LOG} (needs ../shared/data beside the repo)")
    return AV2_LOG


@pytest.fixture(scope="session")
def prefect_harness() -> Iterator[None]:
    """Flows run against a temporary Prefect server; training runs without progress bars."""
    from prefect.testing.utilities import prefect_test_harness  # imported on use: prefect loads in seconds

    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("AUTOLABEL_PROGRESS", "false")
        patch.setenv("PREFECT_SERVER_ANALYTICS_ENABLED", "false")  # no telemetry attempts offline
        with prefect_test_harness(server_startup_timeout=60):
            yield
