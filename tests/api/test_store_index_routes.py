"""GET /datasets and /review-queue over the store's compacted index: same answers, fresh commits seen."""

from __future__ import annotations

import logging
import os
import time

import pytest

from storage.store_compaction import compact
from storage.store_index import sequence_folders
from tests.api.conftest import ApiEnv
from tests.api.test_review import SCORED, expected_queue, queue


def test_routes_read_the_index_and_see_a_correction_at_once(
    writable_env: ApiEnv, caplog: pytest.LogCaptureFixture
) -> None:
    env, store = writable_env, writable_env.store
    datasets = env.client.get("/datasets", headers=env.read).json()
    past = time.time_ns() - 60 * 10**9  # a store quiet for a minute: every sequence is indexed
    for dataset, sequence in sequence_folders(store):
        os.utime(store.sequence_dir(dataset, sequence), ns=(past, past))
    index, written = compact(store)
    assert written and all(indexed for _, indexed, _ in index.covered.values())
    assert env.client.get("/datasets", headers=env.read).json() == datasets
    got, expected = queue(env, "limit=100"), expected_queue(SCORED)
    assert [(f, n, t) for f, _, _, n, t in got] == [(f, n, t) for f, _, _, n, t in expected]
    lowest = got[0][4]
    response = env.client.post(f"/tracks/{lowest}/corrections", json={"boxes": []}, headers=env.write)
    assert response.status_code == 201
    unit, number = lowest.split(":")[2], int(lowest.split(":")[3])
    expected = expected_queue(SCORED, excluded={(unit, number)})
    assert [(f, n, t) for f, _, _, n, t in queue(env, "limit=100")] == [(f, n, t) for f, _, _, n, t in expected]
    for name in ("sequences", "queue"):  # a damaged index: the routes answer from the store's files, and say so
        index.path(name).write_bytes(b"PAR1 damaged")
    with caplog.at_level(logging.WARNING, logger="storage.store_index"):
        assert env.client.get("/datasets", headers=env.read).json() == datasets
        assert "cannot be read" in caplog.text
        caplog.clear()
        assert len(queue(env, "limit=100")) == len(expected)
        assert "cannot be read" in caplog.text
