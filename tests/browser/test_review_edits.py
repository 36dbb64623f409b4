"""The review page while the store changes under it, and box edits by their edges in the side and rear views.

Its own server and store (conftest's ``served``, one per module); the tests run in file order.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

import storage.layout as layout_module  # Store.commit_staged commits through its commit_unit
from autolabel.data.types import Track
from storage.tracks import write_tracks
from tests.browser.conftest import CAR_B, SCREENSHOTS, SIDE_SCORES, Served
from tests.browser.page_actions import human_reviewed, open_app, open_frame, wait_for_message

NEW_RUN_SCORE = 0.05  # below every score of the store: the new run's frame heads the queue
QUEUE_ROWS = """() => [...document.querySelectorAll('#queue tbody tr')].map(
  (r) => [r.dataset.sequence, Number(r.dataset.frame), r.dataset.track, Number(r.cells[0].textContent)])"""
EDGE_TOLERANCE_PX = 0.5  # Playwright moves the mouse to whole CSS pixels of a canvas at a fractional offset


def _queue(page: object) -> list[list]:
    page.evaluate("loadQueue()")  # the page's own refresh, awaited
    return page.evaluate(QUEUE_ROWS)


def test_the_page_reads_only_committed_units_while_a_run_is_being_written(
    page: object, served: Served, monkeypatch: pytest.MonkeyPatch
) -> None:
    open_app(page, served, served.read_key)
    before = _queue(page)
    assert [row[3] for row in before] == [0.15, 0.25, 0.35, 0.5, 0.6, 0.8]
    # A killed writer's left-over: a staging folder with a truncated Parquet file.
    dead = served.store.staging_dir / "1-killed-writer"
    dead.mkdir()
    (dead / "boxes.parquet").write_bytes(b"PAR1\x15\x04")
    # A writer of run r2 paused after staging its files, before the one rename that commits them.
    staged, may_commit = threading.Event(), threading.Event()
    real_commit = layout_module.commit_unit

    def commit_when_allowed(folder: Path, final: Path) -> None:
        staged.set()
        if not may_commit.wait(timeout=60):
            raise TimeoutError("the test never let the writer commit")
        real_commit(folder, final)

    monkeypatch.setattr(layout_module, "commit_unit", commit_when_allowed)
    scores = np.full(3, NEW_RUN_SCORE)
    track = Track(1, "Car", np.arange(3), np.tile(CAR_B, (3, 1)), scores=scores)
    written: list[bool] = []
    writer = threading.Thread(
        target=lambda: written.append(write_tracks(served.store, "sim", "side", [track], "r2", source="auto"))
    )
    writer.start()
    try:
        assert staged.wait(timeout=30)
        assert any((folder / "boxes.parquet").is_file() for folder in served.store.staging_dir.glob("*-*"))
        assert _queue(page) == before  # neither the paused unit nor the dead one is read
        open_frame(page, "sim:side", 0)
        assert page.evaluate("reviewPage.boxes.map((b) => b.track)") == ["sim:side:run-r1:1"]
        assert page.evaluate("reviewPage.points.length") == 2000 * 3
        assert page.inner_text("#message") == ""
    finally:
        may_commit.set()
        writer.join(timeout=60)
    assert written == [True]
    after = _queue(page)
    assert after[:3] == [["sim:side", frame, "sim:side:run-r2:1", NEW_RUN_SCORE] for frame in range(3)]
    assert [row[3] for row in after[3:]] == [0.15, 0.35, 0.6]  # street's frames, unchanged
    open_frame(page, "sim:side", 1)
    assert sorted(page.evaluate("reviewPage.boxes.map((b) => b.track)")) == ["sim:side:run-r1:1", "sim:side:run-r2:1"]
    assert page.inner_text("#message") == ""


def _drag(page: object, canvas_id: str, start: tuple[float, float], by: tuple[float, float]) -> None:
    """Press at ``start`` (canvas pixels), move by ``by`` pixels, release."""
    canvas = page.locator(f"#{canvas_id}").bounding_box()
    x, y = canvas["x"] + start[0], canvas["y"] + start[1]
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + by[0], y + by[1], steps=5)
    page.mouse.up()


def _view_scale(page: object, kind: str) -> float:
    """Pixels per metre of the side or rear view around the current box."""
    return page.evaluate(f"boxView(document.getElementById('{kind}'), reviewPage.box, '{kind}').scale")


def test_edges_dragged_in_the_side_and_rear_views_resize_the_box_and_keep_the_opposite_edges(
    page: object, served: Served
) -> None:
    open_app(page, served, served.write_key)
    page.fill("#f-run", "r1")  # the first test's run r2 is lowest on side's frames now
    page.click("#filters button")
    # Wait for the filtered queue itself: the unfiltered one may have six rows too.
    page.wait_for_function(
        "() => { const rows = [...document.querySelectorAll('#queue tbody tr')];"
        " return rows.length === 6 && rows.every((row) => row.dataset.track.includes(':run-r1:')); }"
    )
    open_frame(page, "sim:side", 0)
    assert page.evaluate("reviewPage.track.id") == "sim:side:run-r1:1"
    start = page.evaluate("({...reviewPage.box})")
    np.testing.assert_allclose([start[k] for k in ("x", "y", "z", "w", "l", "h", "yaw")], CAR_B, atol=1e-9)
    # Side view: the front edge (right of the centre) 24 px forward, then the top edge 16 px up.
    side = _view_scale(page, "side")
    _drag(page, "side", (120 + start["l"] / 2 * side, 120), (24, 0))
    after_front = page.evaluate("({...reviewPage.box})")
    side_top = _view_scale(page, "side")
    _drag(page, "side", (120 + 10, 120 - after_front["h"] / 2 * side_top), (0, -16))
    # Rear view: its right edge (the box's right side, seen from behind) 10 px further right.
    after_top = page.evaluate("({...reviewPage.box})")
    rear = _view_scale(page, "rear")
    _drag(page, "rear", (120 + after_top["w"] / 2 * rear, 120 + 5), (10, 0))
    page.screenshot(path=str(SCREENSHOTS / "edges.png"))
    page.click("#save")
    wait_for_message(page, "saved")

    (track,) = [t for t in human_reviewed(served, "side") if t.run_id == "r1"]
    assert track.frames.tolist() == [0, 1, 2]
    x, y, z, w, length, h, yaw = track.boxes[0]
    tolerance = EDGE_TOLERANCE_PX / min(side, side_top, rear) + 1e-3  # metres
    assert length == pytest.approx(CAR_B[4] + 24 / side, abs=tolerance)
    assert h == pytest.approx(CAR_B[5] + 16 / side_top, abs=tolerance)
    assert w == pytest.approx(CAR_B[3] + 10 / rear, abs=tolerance)
    heading, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    centre, truth = np.array([x, y]), CAR_B[:2]
    # The rear edge, the bottom and the left side stay where they were.
    rear_edge, truth_rear_edge = (centre - length / 2 * heading) @ heading, (truth - CAR_B[4] / 2 * heading) @ heading
    assert rear_edge == pytest.approx(truth_rear_edge, abs=1e-6)
    assert z - h / 2 == pytest.approx(CAR_B[2] - CAR_B[5] / 2, abs=1e-6)
    assert (centre + w / 2 * left) @ left == pytest.approx((truth + CAR_B[3] / 2 * left) @ left, abs=1e-6)
    assert yaw == pytest.approx(CAR_B[6], abs=1e-9)
    np.testing.assert_allclose(track.boxes[1], CAR_B, atol=1e-9)  # the other frames as they were
    assert len(SIDE_SCORES) == 3
