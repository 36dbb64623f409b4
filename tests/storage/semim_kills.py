"""kill -9 of each SEMIM stage (pre-train, pseudo-label, mixed) of a real ``autolabel semim`` process.

Used by tests/storage/test_fault_kills.py (one chain on every test run) and by
benchmarks/bench_fault_kills.py (>= 20 chains). A chain copies a small simulated store and runs
``autolabel semim --preset tiny --pretrain --run-id R`` (the real CLI, in a child process, on a
Prefect server shared by all children) three times, killing it with SIGKILL inside one stage each
time, in order: the first run in pre-training, its re-run in pseudo-labelling, the next in mixed
training; a last re-run must complete. A stage starts when its run record appears (the file
``runs/run=R.<step>/run.parquet`` that begin_run writes) and ends when that run is completed; the
kill comes a seeded random delay after the start, drawn from [0, window): the benchmark's window
is the stage's duration in an uninterrupted run (stage_durations), the test's a fraction of it,
and ``landing`` records where each kill fell. After every kill nothing partial may be visible
(``assert_semim_whole``) and each re-run must first finish what the killed one left.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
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


@dataclass
class StageKills:
    """Where the kills of each stage landed: stage -> landing -> count (see ``landing``)."""

    landed: dict[str, Counter[str]] = field(default_factory=lambda: {stage: Counter() for stage in STAGES})
    reruns_completed: int = 0

    def kills(self, stage: str) -> int:
        return sum(self.landed[stage].values())

    def missed(self, stage: str) -> int:
        """Kills meant for ``stage`` that came after it had completed (they landed in a later stage)."""
        return self.landed[stage]["after the stage"]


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


def _started(store: Store, stage: str) -> bool:
    return (run_dir(store, f"{RUN}.{stage}") / RUN_FILE).is_file()


def _completed(store: Store, run_id: str) -> bool:
    record = read_run(store, run_id)
    return record is not None and record.status == "completed"


def _pseudo_units(store: Store) -> list[str]:
    return [s for s in UNLABELLED_SEQUENCES if store.unit_dir(UNLABELLED, s, f"run-{RUN}.pseudo").is_dir()]


def landing(store: Store, stage: str) -> str:
    """Where in ``stage`` a kill landed, read from what the store holds after it."""
    if _completed(store, f"{RUN}.{stage}"):
        return "after the stage"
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
    child = _semim_child(store, api_url)
    deadline = time.monotonic() + CHAIN_TIMEOUT_S
    try:
        while not _started(store, stage):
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
    template: Store, root: Path, chains: int, seed: int, windows_s: dict[str, float], api_url: str
) -> StageKills:
    """``chains`` times: copy ``template``, kill semim once in each stage (checking after each), re-run."""
    rng = random.Random(seed)
    kills = StageKills()
    for c in range(chains):
        store = open_store(shutil.copytree(template.root, root / f"semim-{c}"))
        for stage in STAGES:
            landed = _kill_in_stage(store, stage, rng.uniform(0, windows_s[stage]), api_url)
            kills.landed[stage][landed] += 1
            assert_semim_whole(store)
        if _finish(_semim_child(store, api_url)) != 0:
            raise _failed(store, "the re-run after the kills failed")
        assert all(_completed(store, run_id) for run_id in (RUN, *(f"{RUN}.{stage}" for stage in STAGES)))
        assert_semim_whole(store)
        kills.reruns_completed += 1
        shutil.rmtree(store.root)
        _log(store).unlink()
    return kills
