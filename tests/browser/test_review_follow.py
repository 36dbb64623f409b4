"""The review page's "follow" button against a real Prefect server (the session's test harness).

``autolabel serve`` here talks to the harness, where the project's auto_label flow is deployed as
``auto_label/autolabel``. The harness runs no worker, so the run stays scheduled: that
auto_label follows a page-made track is tests/flows/test_follow_new_track.py's business.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import pytest

from tests.browser.conftest import Served, serve
from tests.browser.page_actions import open_app, open_frame, wait_for_message

FOLLOW_REQUEST = {
    "flow": "auto_label",
    "parameters": {"sequence_id": "sim:street", "init_run_id": "first-boxes", "to_end": True},
}


def _deploy_auto_label() -> None:
    """Register the project's auto_label flow as deployment 'auto_label/autolabel' on the harness."""
    from flows.auto_label import auto_label

    auto_label.to_deployment(name="autolabel").apply()


@pytest.fixture(scope="module")
def served_with_prefect(prefect_harness: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """``autolabel serve`` talking to the harness, where auto_label is deployed."""
    from prefect.settings import PREFECT_API_URL

    # The deployment is registered while the server starts (both take seconds). In a thread of its
    # own: Playwright's event loop runs in this one, where Prefect's sync calls would hand back coroutines.
    with ThreadPoolExecutor(1) as pool:
        deployed = pool.submit(_deploy_auto_label)
        with serve(tmp_path_factory.mktemp("review-follow"), str(PREFECT_API_URL.value())) as running:
            deployed.result()
            yield running


def _flow_runs() -> list:
    from prefect.client.orchestration import get_client

    with get_client(sync_client=True) as client:
        return client.read_flow_runs()


def test_follow_starts_auto_label_on_the_sequence_from_its_first_boxes(
    page: object, served_with_prefect: Served
) -> None:
    served = served_with_prefect
    open_app(page, served, served.read_key)
    open_frame(page, "sim:street", 0)
    known = {run.id for run in _flow_runs()}
    page.click("#follow")
    assert "read-only: it cannot start runs" in wait_for_message(page, "This key is read-only")
    assert {run.id for run in _flow_runs()} == known

    page.evaluate(f"sessionStorage.setItem('autolabel.apiKey', {served.write_key!r})")
    with page.expect_request(lambda r: r.method == "POST" and r.url == f"{served.url}/runs") as sent:
        page.click("#follow")
    request = sent.value
    assert request.post_data_json == FOLLOW_REQUEST
    assert request.headers["authorization"] == f"Bearer {served.write_key}"
    assert request.response().status == 202
    message = wait_for_message(page, "auto-label started")
    followed = page.evaluate("reviewPage.followed")
    assert message.startswith(f"auto-label started: run {followed['runId']} (Scheduled)")

    (run,) = [run for run in _flow_runs() if run.id not in known]
    assert run.id == uuid.UUID(followed["runId"])
    assert run.parameters == FOLLOW_REQUEST["parameters"]
    assert run.state.type.value == "SCHEDULED" and "autolabel-api" in run.tags
