"""api.track_index on a real store: selection, pages and cursors, frame boxes, and what an index sees.

The store is tests/api/conftest.py's ``synth``: s1 holds units ingest (ground truth 1-3), run-r1
(auto Car 1-5, model m1, round 1) and run-r2 (pseudo Van 1-2, model m2), in that (name) order.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.exceptions import RequestValidationError
from hypothesis import given
from hypothesis import strategies as st

from api.track_index import DECIMALS, TrackFilter, TrackIndex, TrackIndexCache, decode_cursor, encode_cursor
from storage.atomic import commit_unit, staged_folder
from storage.layout import Store, run_unit
from storage.sequence_snapshot import SnapshotCache, load_snapshot
from storage.tracks import write_track_files
from tests.api.conftest import GROUND_TRUTH, RUN_R1, RUN_R2, build_store, make_track

ALL_KEYS = [("ingest", 1), ("ingest", 2), ("ingest", 3)] + [("run-r1", i) for i in range(1, 6)] + [
    ("run-r2", 1),
    ("run-r2", 2),
]


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Store:
    return build_store(tmp_path_factory.mktemp("track-index") / "store")


@pytest.fixture(scope="module")
def index(store: Store) -> TrackIndex:
    return TrackIndex(load_snapshot(store, "synth", "s1"))


def _keys(index: TrackIndex, positions: list[int]) -> list[tuple[str, int]]:
    return [(index.tracks[i].unit, index.tracks[i].track.track_id) for i in positions]


def _walk(index: TrackIndex, wanted: TrackFilter, limit: int) -> list[dict]:
    """Every page of ``wanted`` from the first, following next_cursor (at most one per track and one more)."""
    pages, cursor = [], None
    for _ in range(len(index.tracks) + 1):
        page = json.loads(index.page(wanted, limit, cursor))
        pages.append(page)
        cursor = page["next_cursor"]
        if cursor is None:
            return pages
    raise AssertionError(f"paging with limit {limit} never ended: {[p['next_cursor'] for p in pages[:5]]}")


def test_select_orders_by_unit_then_track_number_and_filters_on_each_field(index: TrackIndex) -> None:
    assert index.sequence_id == "synth:s1"
    assert _keys(index, index.select(TrackFilter())) == ALL_KEYS
    assert _keys(index, index.select(TrackFilter(category="Car"))) == [("ingest", 1), ("ingest", 3)] + ALL_KEYS[3:8]
    assert _keys(index, index.select(TrackFilter(category="Pedestrian"))) == [("ingest", 2)]
    assert _keys(index, index.select(TrackFilter(source="pseudo"))) == ALL_KEYS[8:]
    assert _keys(index, index.select(TrackFilter(source="ground_truth"))) == ALL_KEYS[:3]
    assert _keys(index, index.select(TrackFilter(run_id="r1"))) == ALL_KEYS[3:8]
    assert _keys(index, index.select(TrackFilter(model_id="m2", category="Van"))) == ALL_KEYS[8:]
    assert index.select(TrackFilter(model_id="m2", category="Car")) == []


def test_min_confidence_keeps_mean_scores_at_or_above_it_and_unscored_tracks_always(index: TrackIndex) -> None:
    means = {(u, t.track_id): float(np.mean(t.scores)) for u, ts in (("run-r1", RUN_R1), ("run-r2", RUN_R2))
             for t in ts}
    threshold = float(np.median(list(means.values())))
    expected = ALL_KEYS[:3] + [key for key in ALL_KEYS[3:] if means[key] >= threshold]
    assert 3 < len(expected) < 10  # the threshold splits the scored tracks
    assert _keys(index, index.select(TrackFilter(min_confidence=threshold))) == expected
    assert index.confidence[:3] == [None, None, None]
    assert index.confidence[3:] == pytest.approx([means[key] for key in ALL_KEYS[3:]])
    # Exactly at a track's mean is kept (>=).
    at = means[("run-r1", 2)]
    assert ("run-r1", 2) in _keys(index, index.select(TrackFilter(min_confidence=at)))


@pytest.mark.parametrize("limit", [1, 3, 4, 9, 10])
def test_pages_cover_every_track_once_in_order_with_the_total_on_each(index: TrackIndex, limit: int) -> None:
    pages = _walk(index, TrackFilter(), limit)
    assert len(pages) == -(-len(ALL_KEYS) // limit)
    assert all(page["total"] == 10 and page["sequence_id"] == "synth:s1" for page in pages)
    assert [len(p["items"]) for p in pages] == [min(limit, 10 - k * limit) for k in range(len(pages))]
    assert [(item["unit"], item["track_id"]) for p in pages for item in p["items"]] == ALL_KEYS
    for page in pages[:-1]:
        last = page["items"][-1]
        assert decode_cursor(page["next_cursor"]) == (last["unit"], last["track_id"])


def test_a_filtered_page_counts_only_matches_and_a_limit_past_the_end_has_no_cursor(index: TrackIndex) -> None:
    cars = _walk(index, TrackFilter(category="Car"), 3)
    assert [p["total"] for p in cars] == [7, 7, 7]
    assert [[i["track_id"] for i in p["items"]] for p in cars] == [[1, 3, 1], [2, 3, 4], [5]]
    whole = json.loads(index.page(TrackFilter(run_id="r2"), 50, None))
    assert (whole["total"], len(whole["items"]), whole["next_cursor"]) == (2, 2, None)
    none = json.loads(index.page(TrackFilter(category="Cyclist"), 5, None))
    assert none == {"sequence_id": "synth:s1", "total": 0, "items": [], "next_cursor": None}


def test_a_cursor_resumes_after_its_key_even_one_that_no_track_has(index: TrackIndex) -> None:
    after = json.loads(index.page(TrackFilter(), 2, encode_cursor("run-r1", 3)))
    assert [(i["unit"], i["track_id"]) for i in after["items"]] == [("run-r1", 4), ("run-r1", 5)]
    between = json.loads(index.page(TrackFilter(), 2, encode_cursor("run-r1", 0)))
    assert [(i["unit"], i["track_id"]) for i in between["items"]] == [("run-r1", 1), ("run-r1", 2)]
    beyond = json.loads(index.page(TrackFilter(), 5, encode_cursor("zzz", 0)))
    assert (beyond["total"], beyond["items"], beyond["next_cursor"]) == (10, [], None)


def test_an_item_is_the_track_with_rounded_boxes_its_scores_and_frame_span(index: TrackIndex) -> None:
    page = json.loads(index.page(TrackFilter(run_id="r1"), 1, encode_cursor("run-r1", 1)))
    item = page["items"][0]
    track = RUN_R1[1]  # track 2, frames 2..16
    assert item["id"] == "synth:s1:run-r1:2"
    assert (item["category"], item["source"], item["run_id"], item["model_id"], item["round"]) == (
        "Car", "auto", "r1", "m1", 1)
    assert (item["num_boxes"], item["first_frame"], item["last_frame"]) == (15, 2, 16)
    assert item["confidence"] == pytest.approx(float(np.mean(track.scores)))
    assert [b["frame"] for b in item["boxes"]] == list(range(2, 17))
    first = item["boxes"][0]
    assert [first[k] for k in ("x", "y", "z", "w", "l", "h", "yaw")] == [round(v, DECIMALS) for v in track.boxes[0]]
    assert first["score"] == round(float(track.scores[0]), DECIMALS)
    gt = json.loads(index.json_of(1))
    assert (gt["unit"], gt["track_id"], gt["source"], gt["confidence"], gt["round"]) == (
        "ingest", 2, "ground_truth", None, None)
    assert {b["score"] for b in gt["boxes"]} == {None}
    assert index.json_of(1) is index.json_of(1)  # made once


def test_frame_boxes_are_the_matching_tracks_boxes_in_that_frame(index: TrackIndex) -> None:
    five = index.frame_boxes(5, TrackFilter())
    assert [(b.track, b.track_id) for b in five.boxes][:3] == [
        ("synth:s1:ingest:1", 1), ("synth:s1:ingest:2", 2), ("synth:s1:run-r1:1", 1)]
    assert len(five.boxes) == 2 + 5 + 2  # ground truth 3 starts at 10; every r1 and r2 track covers 5
    assert (five.frame, five.timestamp, five.missing, five.sequence_id) == (5, pytest.approx(0.5), False, "synth:s1")
    last = index.frame_boxes(19, TrackFilter())
    assert [(b.track_id, b.source) for b in last.boxes] == [(1, "ground_truth"), (3, "ground_truth"), (5, "auto")]
    r1_5 = last.boxes[2]
    row = 19 - 5  # RUN_R1[4] covers frames 5..19
    assert [r1_5.x, r1_5.yaw] == [round(RUN_R1[4].boxes[row, 0], DECIMALS), round(RUN_R1[4].boxes[row, 6], DECIMALS)]
    assert r1_5.score == round(float(RUN_R1[4].scores[row]), DECIMALS)
    assert [b.track_id for b in index.frame_boxes(5, TrackFilter(category="Van")).boxes] == [1, 2]
    assert index.frame_boxes(5, TrackFilter(category="Cyclist")).boxes == []
    assert GROUND_TRUTH[1].frames[-1] == 8 and all(b.track_id != 2 for b in last.boxes)


@pytest.mark.parametrize(
    "cursor",
    [
        "!!!",
        base64.urlsafe_b64encode(b"no separator").decode(),
        base64.urlsafe_b64encode(b"run-r1\nseven").decode(),
        base64.urlsafe_b64encode(b"a\nb\n3").decode(),
        base64.urlsafe_b64encode(b"\xff\xfe\n3").decode(),
        "",
    ],
)
def test_a_cursor_not_made_by_a_page_is_a_422_on_the_cursor_parameter(index: TrackIndex, cursor: str) -> None:
    with pytest.raises(RequestValidationError) as caught:
        index.page(TrackFilter(), 3, cursor)
    (error,) = caught.value.errors()
    assert error["loc"] == ("query", "cursor") and error["msg"] == "not a cursor from a previous page"


@given(st.text(st.characters(blacklist_characters="\n", blacklist_categories=("Cs",)), max_size=40),
       st.integers(-(2**63), 2**63 - 1))
def test_cursors_round_trip_and_are_url_safe(unit: str, number: int) -> None:
    cursor = encode_cursor(unit, number)
    assert decode_cursor(cursor) == (unit, number)
    assert set(cursor) <= set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789-_")


def _stage_run(store: Store, folder: Path, run_id: str, numbers: tuple[int, ...]) -> None:
    tracks = [make_track(n, range(0, 4), "Cyclist", seed=3, scored=True) for n in numbers]
    write_track_files(folder, tracks, source="auto", run_id=run_id, model_id="m3", round=2)


def test_an_index_sees_a_unit_once_committed_never_while_staged_and_old_cursors_go_on(tmp_path: Path) -> None:
    store = build_store(tmp_path / "store")
    snapshots, indexes = SnapshotCache(store), TrackIndexCache()
    before = indexes.get(snapshots.get("synth", "s1"))
    assert indexes.get(snapshots.get("synth", "s1")) is before  # same snapshot, same index
    first = json.loads(before.page(TrackFilter(), 4, None))
    cyclists = TrackFilter(category="Cyclist")
    with staged_folder(store.staging_dir) as folder:
        _stage_run(store, folder, "r0", (2, 1))
        assert any(store.staging_dir.iterdir())
        staged = indexes.get(snapshots.get("synth", "s1"))
        assert staged is before and staged.select(cyclists) == []
        commit_unit(folder, store.unit_dir("synth", "s1", run_unit("r0")))
    after = indexes.get(snapshots.get("synth", "s1"))
    assert after is not before
    # run-r0 sorts between ingest and run-r1: the new tracks come in at positions 3 and 4.
    assert _keys(after, after.select(TrackFilter())) == ALL_KEYS[:3] + [("run-r0", 1), ("run-r0", 2)] + ALL_KEYS[3:]
    assert _keys(after, after.select(cyclists)) == [("run-r0", 1), ("run-r0", 2)]
    # A cursor from before the commit resumes after the same track: nothing repeated or skipped
    # among the tracks after it (the new ones sort before it).
    rest = json.loads(after.page(TrackFilter(), 20, first["next_cursor"]))
    assert rest["total"] == 12
    assert [(i["unit"], i["track_id"]) for i in rest["items"]] == ALL_KEYS[4:]
    # The old units' work is reused: the same JSON bytes, not made again.
    assert after.json_of(0) is before.json_of(0)
    assert json.loads(after.json_of(3))["id"] == "synth:s1:run-r0:1"


def test_the_index_cache_keeps_the_most_recent_sequences(tmp_path: Path) -> None:
    store = build_store(tmp_path / "store")
    s1, s2 = load_snapshot(store, "synth", "s1"), load_snapshot(store, "synth", "s2")
    cache = TrackIndexCache(size=1)
    one = cache.get(s1)
    assert one.tracks == s1.tracks and len(one.tracks) == 10
    two = cache.get(s2)
    assert (two.sequence_id, two.select(TrackFilter())) == ("synth:s2", [])
    assert cache.get(s2) is two
    assert cache.get(s1) is not one  # evicted by s2: built again
