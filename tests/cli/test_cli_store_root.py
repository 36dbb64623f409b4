"""Every command family reads the store root from one setting: ``--store``, else
``AUTOLABEL_STORE_ROOT``, else ./data/store (cli.store_root) - keys, ingest, serve, store
check and the flow commands - and a flow command's bad input is one line on stderr, exit 2.

The flow command runs as the real console script in a subprocess (Prefect's temporary server,
nothing in this process), as a user runs it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import uvicorn
from typer.testing import CliRunner

from cli import build_app
from storage.api_keys import KeyRing
from storage.ingest import ingest_kitti
from storage.layout import open_store

runner = CliRunner()
AUTOLABEL = str(Path(sys.executable).parent / "autolabel")


@pytest.fixture()
def env_root(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """AUTOLABEL_STORE_ROOT set to a fresh folder, the working directory elsewhere (so ./data/store is wrong)."""
    root = tmp_path / "env-store"
    monkeypatch.setenv("AUTOLABEL_STORE_ROOT", str(root))
    (tmp_path / "cwd").mkdir()
    monkeypatch.chdir(tmp_path / "cwd")
    return root


def invoke(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(build_app(), list(args))
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stdout, result.stderr


def test_keys_commands_use_the_setting(env_root: Path) -> None:
    code, out, err = invoke("keys", "create", "--scope", "read", "--name", "viewer")
    assert code == 0, err
    record = KeyRing(open_store(env_root)).verify(out.strip().splitlines()[-1])
    assert record is not None and record.name == "viewer"
    assert record.key_id in invoke("keys", "list")[1]
    assert invoke("keys", "revoke", record.key_id)[0] == 0
    assert not Path("data").exists()


def test_ingest_uses_the_setting_and_store_wins_over_it(env_root: Path, sim_root: Path, tmp_path: Path) -> None:
    code, _, err = invoke("ingest", "--format", "kitti", "--src", str(sim_root), "--dataset", "sim",
                          "--sequence", "0000", "--no-progress")  # fmt: skip
    assert code == 0, err
    assert (env_root / "sequences" / "dataset=sim" / "sequence=0000" / "unit=ingest").is_dir()
    other = tmp_path / "other-store"
    code, _, err = invoke("ingest", "--format", "kitti", "--src", str(sim_root), "--dataset", "sim",
                          "--sequence", "0000", "--no-progress", "--store", str(other))  # fmt: skip
    assert code == 0 and (other / "sequences" / "dataset=sim").is_dir()
    assert not Path("data").exists()


def test_serve_hands_the_setting_to_the_app(env_root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    served: list[object] = []

    def run(app_factory: Callable[[], object], **options: object) -> None:  # what uvicorn's factory mode does
        assert options["factory"] is True
        served.append(app_factory())

    monkeypatch.setattr(uvicorn, "run", run)
    code, _, err = invoke("serve", "--port", "8123")
    assert code == 0, err
    (app,) = served
    assert app.state.autolabel.store.root == env_root.resolve()
    assert os.environ["AUTOLABEL_STORE_ROOT"] == str(env_root)


def test_store_check_uses_the_setting(env_root: Path, sim_root: Path) -> None:
    ingest_kitti(open_store(env_root), sim_root, "sim", sequences=["0000"], progress=False)
    code, out, err = invoke("store", "check")
    assert code == 0, err
    assert "store ok" in out and "0 units" not in out


@pytest.mark.slow
def test_a_flow_command_uses_the_setting_and_bad_input_is_one_line(env_root: Path, sim_root: Path) -> None:
    """auto-label on the stored dataset with a missing model file: one line, exit 2, no Prefect output."""
    ingest_kitti(open_store(env_root), sim_root, "sim", sequences=["0000"], progress=False)
    missing = env_root.parent / "no-such-model.pt"
    environment = {k: v for k, v in os.environ.items() if not k.startswith("PREFECT_")}
    environment |= {"AUTOLABEL_STORE_ROOT": str(env_root), "OMP_NUM_THREADS": "1"}
    args = [AUTOLABEL, "auto-label", "--dataset", "sim", "--checkpoint", str(missing)]
    quiet = subprocess.run(args, env=environment, capture_output=True, text=True, timeout=300)
    assert quiet.returncode == 2, quiet.stderr[-3000:]
    lines = quiet.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(missing) in lines[0], quiet.stderr[-3000:]
    assert "telemetry" not in quiet.stderr and quiet.stdout == ""
    # --verbose shows Prefect's own logs again; the one line is still the last.
    verbose = subprocess.run([args[0], "--verbose", *args[1:]], env=environment, capture_output=True, text=True,
                             timeout=300)  # fmt: skip
    assert verbose.returncode == 2 and "Beginning flow run" in verbose.stderr
    assert "telemetry" not in verbose.stderr
    assert lines[0] in verbose.stderr
