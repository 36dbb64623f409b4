"""kill -9 of each SEMIM stage (pre-train, pseudo-label, mixed) of a real ``autolabel semim`` process.

Used by tests/storage/test_fault_kills.py (one chain on every test run) and by
benchmarks/bench_fault_kills.py (>= 20 chains). A chain copies a small simulated store and runs
``autolabel semim --preset tiny --pretrain --run-id R`` (the real CLI, in a child process, on a
Prefect server shared by all children) three times, killing it with SIGKILL inside one stage each
time, in order: the first run in pre-training, its re-run in pseudo-labelling, the next in mixed
training; a last re-run must complete. A stage starts when its run record appears (the file
``runs/run=R.<step>/run.parquet`` that begin_run writes) and ends when that run is completed; the
kill comes a seeded random delay after the start, drawn from [0, window) (StageWindows), and
``landing`` reads from the store where each kill fell. The test's windows are fixed, well inside
each stage. The benchmark's adapt: each follows the stage's recent durations as observed in this
very loop (a kill that came after its stage, or a re-run that redid a whole stage, times it), so
the windows stay inside the stages when the machine's load changes; chains go on until every
stage has its number of kills inside it, and a stage that has them is run through unkilled.
After every kill nothing partial may be visible (``assert_semim_whole``) and each re-run must
first finish what the killed one left.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import pyarrow.parquet as pq

from autolabel.train.checkpoint import load_checkpoint
from storage.connection import connect
from storage.layout import Store, open_store
from storage.lease import LEASE_SUFFIX, is_expired
from storage.models import CHECKPOINT_FILE, MODEL_FILE, list_models, model_dir
from storage.runs import RUN_FILE, read_run, run_dir
from storage.store_check import check_store

REPO = Path(__file__).resolve().parents[2]
LABELLED, UNLABELLED, UNLABELLED_SEQUENCES = "lab", "unl", ("0001", "0002")
RUN = "kill"
STAGES = ("pretrain", "pseudo", "mixed")
"""The stages in the order they run; each is the subflow run ``RUN.<stage>``."""
CHAIN_TIMEOUT_S = 600.0
MISSED = "after the stage"
"""The landing of a kill that came after its stage had completed (it fell in a later one)."""
NOTHING_LEFT = ("while training (no model)", f"0 of {len(UNLABELLED_SEQUENCES)} sequences committed")
"""Landings after which the re-run redoes the whole stage (so the re-run times a whole stage)."""


@dataclass
class StageKills:
    """Where the kills of each stage landed: stage -> landing -> count (see ``landing``)."""

    landed: dict[str, Counter[str]] = field(default_factory=lambda: {stage: Counter() for stage in STAGES})
    reruns_completed: int = 0

    def kills(self, stage: str) -> int:
        """Kills that landed inside ``stage`` (the misses not counted)."""
        return sum(n for where, n in self.landed[stage].items() if where != MISSED)

    def missed(self, stage: str) -> int:
        """Kills meant for ``stage`` that came after it had completed (they landed in a later stage)."""
        return self.landed[stage][MISSED]


ADAPT_FRACTION = 0.9
"""An adaptive window is this fraction of the shortest recent duration of its stage (margin for jitter)."""
ADAPT_RECENT = 4
"""How many of a stage's latest observed durations an adaptive window follows."""


@dataclass
class StageWindows:
    """Kill delays per stage: seeded uniform in [0, seconds[stage]) after the stage's start.

    adaptive: ``observe`` (a whole stage's duration in seconds) moves the window to ADAPT_FRACTION
    of the shortest of the stage's ADAPT_RECENT latest durations; fixed windows ignore it.
    """

    seconds: dict[str, float]
    adaptive: bool = False
    recent: dict[str, deque[float]] = field(default_factory=lambda: {s: deque(maxlen=ADAPT_RECENT) for s in STAGES})

    @classmethod
    def calibrated(cls, durations: dict[str, float]) -> StageWindows:
        """Adaptive windows that start from one uninterrupted run's stage durations (stage_durations)."""
        windows = cls(dict(durations), adaptive=True)
        for stage, seconds in durations.items():
            windows.observe(stage, seconds)
        return windows

    def observe(self, stage: str, seconds: float) -> None:
        if self.adaptive:
            self.recent[stage].append(seconds)
            self.seconds[stage] = ADAPT_FRACTION * min(self.recent[stage])

    def draw(self, stage: str, rng: random.Random) -> float:
        return rng.uniform(0, self.seconds[stage])


def make_template(folder: Path) -> Store:
    """The store every chain copies: dataset lab (simulated sequence 0000), unl (0001, 0002)."""
    from autolabel.sim.simulate import simulate_dataset
    from storage.ingest import ingest_kitti

    simulate_dataset(folder / "kitti", 3, 12, seed=0)
    store = open_store(folder / "store")
    ingest_kitti(store, folder / "kitti", LABELLED, sequences=["0000"], progress=False)
    ingest_kitti(store, folder / "kitti", UNLABELLED, sequences=list(UNLABELLED_SEQUENCES), progress=False)
    return store


def _log(store: Store) -> Path:
    return store.root.with_name(store.root.name + ".log")


def _semim_child(store: Store, api_url: str) -> subprocess.Popen:
    """``autolabel semim`` on ``store`` (run id RUN) on the Prefect server ``api_url``; output to _log(store)."""
    command = [str(Path(sys.executable).with_name("autolabel")), "semim", "--labeled", LABELLED, "--unlabeled",
               UNLABELLED, "--preset", "tiny", "--pretrain", "--store", str(store.root), "--run-id", RUN]  # fmt: skip
    env = {
        **os.environ,
        "PREFECT_API_URL": api_url,
        "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
        "AUTOLABEL_PROGRESS": "false",
        "AUTOLABEL_MAX_WORKERS": "1",  # one sequence at a time: kills land between pseudo-label commits
        "OMP_NUM_THREADS": "1",
    }
    with open(_log(store), "ab") as log:
        return subprocess.Popen(command, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)


def _finish(child: subprocess.Popen) -> int:
    """The exit code of ``child`` run to its end; killed (-9) when it runs past CHAIN_TIMEOUT_S."""
    try:
        return child.wait(timeout=CHAIN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        child.kill()
        return child.wait(timeout=30)


def _failed(store: Store, what: str) -> RuntimeError:
    tail = _log(store).read_text(errors="replace").strip().splitlines()[-15:]
    return RuntimeError(f"{what}; the last lines of {_log(store)}:\n" + "\n".join(tail))


def _started(store: Store, stage: str, since: datetime) -> bool:
    """Whether ``stage`` started (wrote its "running" status) at or after ``since`` (UTC).

    Not merely whether its run record exists: a killed run may have started the stage before.
    The status files are named by their UTC time (storage.runs.record_run_status).
    """
    first = f"status-{since:%Y%m%dT%H%M%S%f}"
    folder = run_dir(store, f"{RUN}.{stage}")
    return (folder / RUN_FILE).is_file() and any(path.name >= first for path in folder.glob("status-*.parquet"))


def _completed(store: Store, run_id: str) -> bool:
    record = read_run(store, run_id)
    return record is not None and record.status == "completed"


def _stage_seconds(store: Store, stage: str) -> float:
    """Seconds from the stage's latest start to its completion (the stage must be completed)."""
    record = read_run(store, f"{RUN}.{stage}")
    if record is None or record.started_at is None or record.finished_at is None or record.status != "completed":
        raise RuntimeError(f"stage {stage} is not completed: {record}")
    return (record.finished_at - record.started_at).total_seconds()


def _pseudo_units(store: Store) -> list[str]:
    return [s for s in UNLABELLED_SEQUENCES if store.unit_dir(UNLABELLED, s, f"run-{RUN}.pseudo").is_dir()]


def landing(store: Store, stage: str) -> str:
    """Where in ``stage`` a kill landed, read from what the store holds after it."""
    if _completed(store, f"{RUN}.{stage}"):
        return MISSED
    if stage == "pseudo":
        return f"{len(_pseudo_units(store))} of {len(UNLABELLED_SEQUENCES)} sequences committed"
    folder = model_dir(store, f"{RUN}.{stage}")
    if (folder / MODEL_FILE).is_file():
        return "model registered, run not completed"
    return "while training (no model)"


def assert_semim_whole(store: Store) -> None:
    """Nothing partial is visible: whole units, whole models, runs completed only when their data is."""
    assert check_store(store, deep=True).problems == ()
    for model in list_models(store):  # a model row only with its whole checkpoint
        assert model.checkpoint == model_dir(store, model.model_id) / CHECKPOINT_FILE
        assert load_checkpoint(model.checkpoint).meta.epoch == 1, model.model_id  # tiny: one epoch per stage
    models = {model.model_id for model in list_models(store)}
    for stage in ("pretrain", "mixed"):
        if _completed(store, f"{RUN}.{stage}"):
            assert f"{RUN}.{stage}" in models, stage
    for folder in (store.root / "models").glob("model=*"):  # a checkpoint without its row: the dead run's
        if (folder / CHECKPOINT_FILE).is_file() and not (folder / MODEL_FILE).is_file():
            assert not _completed(store, folder.name.removeprefix("model=")), folder.name
    for path in [*(store.root / "runs").glob("run=*/*.parquet"), *(store.root / "models").glob("model=*/*.parquet")]:
        pq.read_table(path)  # every visible run and model record whole (temporaries are dot-files)
    conn = connect(store)
    cars = dict(conn.execute(
        "SELECT sequence, count(*) FROM tracks WHERE dataset = ? AND unit = 'ingest' AND category = 'Car' GROUP BY ALL",
        [UNLABELLED],
    ).fetchall())  # fmt: skip
    pseudo = dict(conn.execute(
        "SELECT sequence, count(*) FROM tracks WHERE unit = ? GROUP BY ALL", [f"run-{RUN}.pseudo"]
    ).fetchall())  # fmt: skip
    assert all(pseudo[s] == cars[s] for s in pseudo), (pseudo, cars)  # each committed sequence whole
    if _completed(store, f"{RUN}.pseudo"):
        assert sorted(pseudo) == list(UNLABELLED_SEQUENCES), pseudo
    if _completed(store, RUN):
        assert all(_completed(store, f"{RUN}.{stage}") for stage in STAGES)
    # What a dead writer left in _staging is judged expired (its PID is gone on this host).
    assert all(is_expired(_staging_owner(entry)) for entry in store.staging_dir.iterdir())


def _staging_owner(entry: Path) -> Path:
    """The staging folder whose lease decides about ``entry`` (a folder, its lease, its -replaced twin)."""
    return entry.with_name(entry.name.removesuffix(LEASE_SUFFIX).removesuffix("-replaced"))


def _kill_in_stage(store: Store, stage: str, delay_s: float, api_url: str) -> str:
    """Run semim, kill -9 it ``delay_s`` after ``stage`` starts; -> where the kill landed."""
    launched = datetime.now(UTC)
    child = _semim_child(store, api_url)
    deadline = time.monotonic() + CHAIN_TIMEOUT_S
    try:
        while not _started(store, stage, launched):
            if child.poll() is not None:
                raise _failed(store, f"semim exited ({child.returncode}) before its {stage} stage started")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the {stage} stage did not start within {CHAIN_TIMEOUT_S:.0f} s")
            time.sleep(0.01)
        for earlier in STAGES[: STAGES.index(stage)]:  # the re-run finished what the last kill left
            assert _completed(store, f"{RUN}.{earlier}"), earlier
        time.sleep(delay_s)
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    return landing(store, stage)


def stage_durations(template: Store, root: Path, api_url: str) -> dict[str, float]:
    """One uninterrupted run on a copy of ``template``: stage -> seconds from its start to its completion."""
    store = open_store(shutil.copytree(template.root, root / "semim-calibration"))
    if _finish(_semim_child(store, api_url)) != 0:
        raise _failed(store, "the uninterrupted calibration run failed")
    durations = {}
    for stage in STAGES:
        record = read_run(store, f"{RUN}.{stage}")
        assert record is not None and record.started_at is not None and record.finished_at is not None
        durations[stage] = (record.finished_at - record.started_at).total_seconds()
    shutil.rmtree(store.root)
    _log(store).unlink()
    return durations


def kill_semim_stages(
    template: Store,
    root: Path,
    kills_per_stage: int,
    seed: int,
    windows: StageWindows,
    api_url: str,
    max_chains: int | None = None,
    on_chain: Callable[[int, dict[str, str]], None] | None = None,
) -> StageKills:
    """Chains until every stage has ``kills_per_stage`` kills inside it (at most ``max_chains``, default 3x).

    A chain copies ``template`` and kills semim once in each stage that still lacks kills
    (checking after each), then re-runs it to completion. on_chain(chain index, stage -> landing)
    after each chain. Every stage a run did whole is timed and fed to ``windows.observe``.
    """
    rng = random.Random(seed)
    kills = StageKills()
    for c in range(max_chains if max_chains is not None else 3 * kills_per_stage):
        wanted = [stage for stage in STAGES if kills.kills(stage) < kills_per_stage]
        if not wanted:
            break
        store = open_store(shutil.copytree(template.root, root / f"semim-{c}"))
        landed: dict[str, str] = {}
        untimed = dict.fromkeys(STAGES, MISSED)  # a stage never killed runs whole, like one killed after it
        for stage in wanted:
            landed[stage] = untimed[stage] = _kill_in_stage(store, stage, windows.draw(stage, rng), api_url)
            kills.landed[stage][landed[stage]] += 1
            _time_completed(store, untimed, windows)
            assert_semim_whole(store)
        if _finish(_semim_child(store, api_url)) != 0:
            raise _failed(store, "the re-run after the kills failed")
        assert all(_completed(store, run_id) for run_id in (RUN, *(f"{RUN}.{stage}" for stage in STAGES)))
        _time_completed(store, untimed, windows)
        assert_semim_whole(store)
        kills.reruns_completed += 1
        shutil.rmtree(store.root)
        _log(store).unlink()
        if on_chain is not None:
            on_chain(c, landed)
    return kills


def _time_completed(store: Store, untimed: dict[str, str], windows: StageWindows) -> None:
    """Observe each stage of ``untimed`` (stage -> its kill's landing) that has completed; drop it.

    Its duration is a whole stage's when the kill came after it (or it was never killed) or left
    nothing of it (the re-run redid it all); otherwise the re-run only finished it (not observed).
    """
    for stage, where in list(untimed.items()):
        if _completed(store, f"{RUN}.{stage}"):
            if where == MISSED or where in NOTHING_LEFT:
                windows.observe(stage, _stage_seconds(store, stage))
            del untimed[stage]
