"""`autolabel serve` and `autolabel keys create|list|revoke`."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import typer
import uvicorn
from typer.testing import CliRunner

from api.main import create_app
from cli import serve_command
from storage.api_keys import KeyRing
from storage.layout import open_store

runner = CliRunner()


@pytest.fixture()
def app() -> typer.Typer:
    app = typer.Typer()
    serve_command.register(app)
    return app


def test_keys_create_prints_the_key_last_and_once(app: typer.Typer, tmp_path: Path) -> None:
    result = runner.invoke(app, ["keys", "create", "--scope", "read", "--name", "viewer", "--store", str(tmp_path)])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    key = lines[-1]
    assert result.output.count(key) == 1
    record = KeyRing(open_store(tmp_path)).verify(key)
    assert record is not None and (record.scope, record.name) == ("read", "viewer")
    listed = runner.invoke(app, ["keys", "list", "--store", str(tmp_path)])
    assert record.key_id in listed.output and key not in listed.output
    revoked = runner.invoke(app, ["keys", "revoke", record.key_id, "--store", str(tmp_path)])
    assert revoked.exit_code == 0
    assert KeyRing(open_store(tmp_path)).verify(key) is None
    assert runner.invoke(app, ["keys", "revoke", record.key_id, "--store", str(tmp_path)]).exit_code == 2


def test_keys_create_refuses_unknown_scopes_and_bad_names(app: typer.Typer, tmp_path: Path) -> None:
    assert runner.invoke(app, ["keys", "create", "--scope", "admin", "--store", str(tmp_path)]).exit_code == 2
    result = runner.invoke(app, ["keys", "create", "--scope", "write", "--name", "a/b", "--store", str(tmp_path)])
    assert result.exit_code == 2 and "key name" in result.output


def test_serve_runs_uvicorn_on_the_app_factory(app: typer.Typer, tmp_path: Path, monkeypatch) -> None:
    calls: list[tuple[tuple, dict]] = []
    monkeypatch.setattr(uvicorn, "run", lambda *args, **kwargs: calls.append((args, kwargs)))
    monkeypatch.setenv("AUTOLABEL_STORE_ROOT", "unset")  # so the value serve sets is undone after the test
    result = runner.invoke(app, ["serve", "--host", "127.0.0.1", "--port", "8123", "--store", str(tmp_path)])
    assert result.exit_code == 0, result.output
    ((args, kwargs),) = calls
    assert args == (create_app,)
    assert kwargs["factory"] is True and (kwargs["host"], kwargs["port"]) == ("127.0.0.1", 8123)
    assert os.environ["AUTOLABEL_STORE_ROOT"] == str(tmp_path)
