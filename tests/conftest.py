"""Shared fixtures: paths to the real data in ../shared (skipped with a reason where absent), and the
one Prefect test harness of the session.

The harness (a temporary Prefect server and database) starts once, on first use, and takes
several seconds; every test that runs a flow or talks to a Prefect server shares it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings

# No per-example deadlines: timing belongs in benchmarks/, and a busy 2-core machine makes any
# deadline flaky. Example counts stay as each test sets them.
settings.register_profile("autolabel", deadline=None)
settings.load_profile("autolabel")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
KITTI_MINI = SHARED_DATA / "kitti-tracking-mini" / "training"
MCAP_DIR = SHARED_DATA / "mcap"
AV2_LOG = SHARED_DATA / "av2-sensor-sample" / "val" / "7fab2350-7eaf-3b7e-a39d-6937a4c1bede"


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--require-shared-data", action="store_true",
        help="fail instead of skipping when the real data of ../shared/data is missing (.ci/run sets it)",
    )  # fmt: skip


def pytest_sessionstart(session: pytest.Session) -> None:
    if not session.config.getoption("--require-shared-data"):
        return
    missing = [str(path) for path in (KITTI_MINI / "velodyne" / "0000", MCAP_DIR, AV2_LOG) if not path.exists()]
    if missing:
        raise pytest.UsageError(f"--require-shared-data: real data missing: {', '.join(missing)}")


@pytest.fixture
def one_thread() -> Iterator[None]:
    """One torch thread for the test: tiny batches gain nothing from a second thread, which would
    wait on a core that other work keeps busy."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def sim_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The flow and CLI tests' data: a KITTI-layout root of two simulated sequences (0000, 0001)
    of 12 sweeps, seed 0."""
    from autolabel.sim.simulate import simulate_dataset

    root = tmp_path_factory.mktemp("sim") / "kitti"
    simulate_dataset(root, 2, 12, seed=0)
    return root


@pytest.fixture(scope="session")
def kitti_layout_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A KITTI tracking root (velodyne/, label_02/, calib/) written by the product's own simulator
    and KITTI writer: sequences 0000 and 0001 of 6 sweeps each, seed 0. For the tests that need
    KITTI's layout and file formats, not the real sensor, so they run without ../shared."""
    from autolabel.sim.simulate import simulate_dataset

    root = tmp_path_factory.mktemp("kitti-layout") / "training"
    simulate_dataset(root, 2, 6, seed=0)
    return root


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


@pytest.fixture(scope="session")
def s3_endpoint() -> Iterator[str]:
    """A real S3 HTTP endpoint on loopback (moto's standalone server) for the session; the AWS
    variables point every client of the process at it (the way a deployment configures one)."""
    import logging
    import os

    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # one log line per request otherwise
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    endpoint = f"http://{host}:{port}"
    names = ("AWS_ENDPOINT_URL", "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_DEFAULT_REGION")
    saved = {name: os.environ.get(name) for name in names}
    os.environ.update(dict(zip(names, (endpoint, "testing", "testing", "us-east-1"), strict=True)))
    yield endpoint
    server.stop()
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


@pytest.fixture
def s3_url(s3_endpoint: str, request: pytest.FixtureRequest) -> str:
    """``s3://bucket/prefix`` of a fresh bucket on the loopback endpoint, for one test."""
    import re
    import uuid

    import boto3

    bucket = f"t-{uuid.uuid4().hex[:12]}"
    boto3.client("s3", endpoint_url=s3_endpoint).create_bucket(Bucket=bucket)
    prefix = re.sub(r"[^a-z0-9-]+", "-", request.node.name.lower())[:40]
    return f"s3://{bucket}/{prefix}"
