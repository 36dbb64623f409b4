"""The review page (/app) in headless Chromium against a real ``autolabel serve`` (conftest).

The tests share one server and store per module and run in file order: the last one saves a
correction of car A's track, which takes the street frames off the queue.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.browser.conftest import (
    CAR_A,
    CAR_D,
    SCREENSHOTS,
    STREET_SCORES,
    SWEEP_POINTS,
    TRACK_OFFSET_M,
    Served,
)
from tests.browser.page_actions import human_reviewed, open_app, open_row, wait_for_message

DRAW_BUDGET_MS = 500
CENTRE_TOLERANCE_M = 0.3
YAW_TOLERANCE_DEG = 10.0
OVERVIEW_PX_PER_M = 640 / 80  # the whole-sweep canvas: 640 px over +-40 m
PIXEL_CLASSES = """(id) => {
  const c = document.getElementById(id), d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  const n = {magenta: 0, white: 0, low: 0, high: 0, other: 0};
  for (let i = 0; i < d.length; i += 4) {
    const r = d[i], g = d[i + 1], b = d[i + 2];
    if (r > 200 && g < 60 && b > 200) n.magenta++;
    else if (r > 230 && g > 230 && b > 230) n.white++;
    else if (b > 180 && r < 40) n.low++;     /* blue-cyan: the road, about -1.7 m */
    else if (r > 240 && b < 40 && g < 200) n.high++;  /* orange: walls above 1 m */
    else if (r + g + b > 0) n.other++;
  }
  return n;
}"""


MAGENTA_CENTROID = """(id) => {
  const c = document.getElementById(id), d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  let n = 0, u = 0, v = 0;
  for (let i = 0; i < d.length; i += 4) {
    const p = i / 4;
    if (d[i] > 200 && d[i + 1] < 60 && d[i + 2] > 200) { n++; u += p % c.width; v += Math.floor(p / c.width); }
  }
  return [u / n, v / n];
}"""
FOV_DEG = 60.0  # the perspective view's horizontal field of view


def _pinhole_pixel(camera: dict, box: dict, width: int, height: int = 320) -> tuple[float, float]:
    """Where a pinhole camera orbiting camera["target"] sees the box's centre (computed here, not by the page)."""
    a, e, d = camera["azimuth"], camera["elevation"], camera["distance"]
    forward = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), -np.sin(e)])
    eye = np.array(camera["target"]) - d * forward
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    offset = np.array([box["x"], box["y"], box["z"]]) - eye
    focal = width / 2 / np.tan(np.radians(FOV_DEG) / 2)
    depth = offset @ forward
    return width / 2 + focal * (offset @ right) / depth, height / 2 - focal * (offset @ up) / depth


def test_the_key_is_kept_in_session_storage_only(page: object, served: Served) -> None:
    open_app(page, served, served.read_key)
    assert page.evaluate("sessionStorage.getItem('autolabel.apiKey')") == served.read_key
    assert page.evaluate("localStorage.length") == 0
    assert page.context.cookies() == []
    assert served.read_key not in page.url


def test_the_queue_lists_frames_worst_confidence_first(page: object, served: Served) -> None:
    open_app(page, served, served.read_key)
    rows = page.locator("#queue tbody tr")
    shown = [(r.get_attribute("data-sequence"), int(r.get_attribute("data-frame"))) for r in rows.all()]
    confidences = [float(text) for text in page.locator("#queue tbody tr td:first-child").all_inner_texts()]
    assert shown == [(f"sim:{name}", frame) for frame in range(3) for name in ("street", "side")]
    assert confidences == [0.15, 0.25, 0.35, 0.5, 0.6, 0.8]
    page.fill("#f-sequence", "sim:side")
    page.click("#filters button")
    page.wait_for_function("() => document.querySelectorAll('#queue tbody tr').length === 3")
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.fill("#f-sequence", "")
    page.click("#filters button")
    page.wait_for_function("() => document.querySelectorAll('#queue tbody tr').length === 6")
    page.screenshot(path=str(SCREENSHOTS / "queue.png"))


def test_the_worst_frame_draws_its_points_and_boxes_in_under_500_ms(page: object, served: Served) -> None:
    open_app(page, served, served.read_key)
    open_row(page, 0)
    timings = [page.evaluate("reviewPage.timing")]
    page.keyboard.press(".")  # next frame: a second full load and draw
    page.wait_for_function("() => document.body.dataset.drawn === 'sim:street/1'")
    timings.append(page.evaluate("reviewPage.timing"))
    page.keyboard.press(",")
    page.wait_for_function("() => document.body.dataset.drawn === 'sim:street/0'")
    timings.append(page.evaluate("reviewPage.timing"))
    print("load+draw of a 120k-point sweep (ms):", [round(t["totalMs"], 1) for t in timings], timings)
    for timing in timings:
        assert timing["points"] == SWEEP_POINTS
        assert timing["totalMs"] < DRAW_BUDGET_MS
    overview = page.evaluate(PIXEL_CLASSES, "overview")
    assert overview["magenta"] > 30  # the reviewed box
    assert overview["white"] > 60  # the two ground-truth boxes of the frame
    assert overview["low"] > 2000 and overview["high"] > 500  # points coloured by height
    for view in ("bev", "side", "rear"):
        pixels = page.evaluate(PIXEL_CLASSES, view)
        assert pixels["magenta"] > 30, view
        assert pixels["low"] + pixels["other"] + pixels["high"] > 200, view  # the car's points
    perspective = page.evaluate(PIXEL_CLASSES, "perspective")
    assert perspective["magenta"] > 30 and perspective["white"] > 30, perspective  # every box of the frame
    assert perspective["low"] > 2000 and perspective["high"] > 500, perspective
    for orbit in ((0, 0), (-120, 60)):  # the default camera, then dragged round and down to look from above
        page.locator("#perspective").scroll_into_view_if_needed()
        canvas = page.locator("#perspective").bounding_box()
        page.mouse.move(canvas["x"] + 600, canvas["y"] + 200)
        page.mouse.down()
        page.mouse.move(canvas["x"] + 600 + orbit[0], canvas["y"] + 200 + orbit[1], steps=3)
        page.mouse.up()
        camera = page.evaluate("reviewPage.camera")
        centroid = page.evaluate(MAGENTA_CENTROID, "perspective")
        expected = _pinhole_pixel(camera, page.evaluate("reviewPage.box"), 940)
        assert np.hypot(centroid[0] - expected[0], centroid[1] - expected[1]) < 10, (orbit, camera, centroid, expected)
    assert camera["azimuth"] == pytest.approx(1.2) and camera["elevation"] == pytest.approx(1.05)
    timeline = page.evaluate(PIXEL_CLASSES, "timeline")
    assert timeline["magenta"] > 50  # the current frame's marker
    page.evaluate("Object.assign(reviewPage.camera, defaultCamera()); drawPerspectiveView(); window.scrollTo(0, 0)")
    page.screenshot(path=str(SCREENSHOTS / "frame.png"), full_page=True)
    page.locator("#perspective").screenshot(path=str(SCREENSHOTS / "perspective.png"))


def test_a_read_key_cannot_save(page: object, served: Served) -> None:
    open_app(page, served, served.read_key)
    open_row(page, 0)
    page.keyboard.press("=")
    page.keyboard.press("r")  # turned round: a fitted box's heading is known modulo 180 degrees only
    assert page.evaluate("reviewPage.box.yaw") == pytest.approx(CAR_A[6] + np.pi)
    page.click("#save")
    page.wait_for_function("() => document.getElementById('message').textContent.includes('read-only')")
    assert "cannot save" in page.inner_text("#message")
    assert human_reviewed(served, "street") == []


def _yaw_error_deg(fitted: float, truth: float) -> float:
    return float(np.degrees(abs((fitted - truth + np.pi / 2) % np.pi - np.pi / 2)))


def test_a_click_on_an_unlabelled_car_starts_a_track_with_a_fitted_box(page: object, served: Served) -> None:
    open_app(page, served, served.write_key)
    open_row(page, 0)
    page.click("#new-track")
    page.locator("#overview").scroll_into_view_if_needed()
    canvas = page.locator("#overview").bounding_box()
    x, y = CAR_D[0], CAR_D[1]
    page.mouse.click(canvas["x"] + 320 - y * OVERVIEW_PX_PER_M, canvas["y"] + 320 - x * OVERVIEW_PX_PER_M)
    wait_for_message(page, "fitted")
    box = page.evaluate("reviewPage.box")
    assert np.hypot(box["x"] - CAR_D[0], box["y"] - CAR_D[1]) < CENTRE_TOLERANCE_M, box
    assert _yaw_error_deg(box["yaw"], CAR_D[6]) < YAW_TOLERANCE_DEG, box
    assert page.evaluate(PIXEL_CLASSES, "bev")["magenta"] > 30
    page.screenshot(path=str(SCREENSHOTS / "new_track.png"))
    page.click("#save")
    page.wait_for_function("() => document.getElementById('message').textContent.startsWith('saved')")
    (track,) = human_reviewed(served, "street")
    assert (track.run_id, track.category, track.frames.tolist()) == ("first-boxes", "Car", [0])
    np.testing.assert_allclose(track.boxes[0], [box[k] for k in ("x", "y", "z", "w", "l", "h", "yaw")], atol=1e-6)


def test_moving_a_box_and_saving_stores_a_reviewed_track_and_empties_the_queue(page: object, served: Served) -> None:
    open_app(page, served, served.write_key)
    open_row(page, 0)
    assert page.evaluate("reviewPage.track.id") == "sim:street:run-r1:1"
    scale = page.evaluate("boxView(document.getElementById('bev'), reviewPage.box, 'bev').scale")
    canvas = page.locator("#bev").bounding_box()
    centre = (canvas["x"] + canvas["width"] / 2, canvas["y"] + canvas["height"] / 2)
    page.mouse.move(*centre)
    page.mouse.down()
    page.mouse.move(centre[0], centre[1] + round(TRACK_OFFSET_M * scale), steps=4)  # back along the heading
    page.mouse.up()
    page.keyboard.press("=")  # 0.1 m taller
    page.keyboard.press("=")
    page.click("#save")
    page.wait_for_function("() => document.getElementById('message').textContent.startsWith('saved')")
    reviewed = [t for t in human_reviewed(served, "street") if t.run_id == "r1"]
    assert len(reviewed) == 1
    track = reviewed[0]
    assert track.frames.tolist() == [0, 1, 2]
    moved = track.boxes[0]
    assert np.hypot(moved[0] - CAR_A[0], moved[1] - CAR_A[1]) < 0.5 / scale + 0.02  # within a pixel of the car
    assert moved[5] == pytest.approx(CAR_A[5] + 0.2, abs=1e-6)
    np.testing.assert_allclose(track.boxes[1, 3:], CAR_A[3:], atol=1e-6)  # the other frames as they were
    # Only the edited box counts as reviewed (no score); the two left alone keep their labeller's scores.
    assert track.scores is not None and np.isnan(track.scores[0])
    np.testing.assert_allclose(track.scores[1:], STREET_SCORES[1:])
    page.wait_for_function("() => !document.querySelector('#queue tbody tr[data-sequence=\"sim:street\"]')")
    left = [r.get_attribute("data-sequence") for r in page.locator("#queue tbody tr").all()]
    assert left == ["sim:side"] * 3
    assert len(STREET_SCORES) == 3
