"""kill -9 of real ingest, API server and SEMIM processes at seeded random points: nothing partial, re-runs complete.

A few kills per kind keep this short (one per SEMIM stage); benchmarks/bench_fault_kills.py runs >= 20 each.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.storage.fault_kills import kill_api_corrections, kill_ingests


def test_kill_9_of_an_ingest_leaves_whole_units_and_a_rerun_completes(tmp_path: Path) -> None:
    counts = kill_ingests(tmp_path, kills=3, seed=13, window_s=0.6)
    assert counts.kills == 3


def test_kill_9_of_a_server_taking_corrections_leaves_whole_reviews(tmp_path: Path) -> None:
    counts = kill_api_corrections(tmp_path, kills=3, seed=13, window_s=1.0)
    assert counts.kills == 3


SEMIM_WINDOWS_S = {"pretrain": 1.0, "pseudo": 0.5, "mixed": 1.0}
"""Well inside each tiny-preset stage (2+ s each on a 2-core machine), so every kill lands in its stage."""


@pytest.mark.slow
def test_kill_9_of_each_semim_stage_leaves_nothing_partial_and_a_rerun_completes(
    prefect_harness: None, tmp_path: Path
) -> None:
    from prefect.settings import PREFECT_API_URL

    from tests.storage.semim_kills import STAGES, StageWindows, kill_semim_stages, make_template

    template = make_template(tmp_path / "template")
    windows = StageWindows(dict(SEMIM_WINDOWS_S))
    kills = kill_semim_stages(template, tmp_path, 1, 13, windows, str(PREFECT_API_URL.value()), max_chains=1)
    assert [(kills.kills(stage), kills.missed(stage)) for stage in STAGES] == [(1, 0)] * 3
    assert kills.reruns_completed == 1


def test_adaptive_kill_windows_follow_the_shortest_recent_stage_duration() -> None:
    import random

    from tests.storage.semim_kills import StageWindows

    windows = StageWindows.calibrated({"pretrain": 10.0, "pseudo": 4.0, "mixed": 8.0})
    assert windows.seconds == pytest.approx({"pretrain": 9.0, "pseudo": 3.6, "mixed": 7.2})  # 0.9 x each
    windows.observe("pretrain", 5.0)  # the machine got faster: the window shrinks at once
    assert windows.seconds["pretrain"] == pytest.approx(4.5)
    for seconds in (6.0, 7.0, 8.0, 9.0):  # ...and grows back once the short run is no longer recent
        windows.observe("pretrain", seconds)
    assert windows.seconds["pretrain"] == pytest.approx(5.4)
    rng = random.Random(13)
    assert all(0 <= windows.draw("pseudo", rng) < 3.6 for _ in range(100))
    fixed = StageWindows({"pretrain": 1.0, "pseudo": 0.5, "mixed": 1.0})
    fixed.observe("pretrain", 0.1)
    assert fixed.seconds["pretrain"] == 1.0
