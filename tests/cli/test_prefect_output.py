"""The environment a command runs Prefect in: offline, patient with a slow server start, quiet."""

from __future__ import annotations

import os

import pytest

from cli.prefect_output import prefect_output

NAMES = (
    "PREFECT_SERVER_ANALYTICS_ENABLED",
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS",
    "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL",
)


@pytest.fixture
def clean_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in NAMES:
        monkeypatch.delenv(name, raising=False)


def test_a_command_waits_two_minutes_for_the_server_and_restores_the_environment(clean_environment: None) -> None:
    with prefect_output(verbose=False):
        assert [os.environ[name] for name in NAMES] == ["false", "120", "CRITICAL"]
    assert not any(name in os.environ for name in NAMES)


def test_what_the_user_set_is_kept_and_verbose_prints(clean_environment: None, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "30")
    with prefect_output(verbose=True):
        assert os.environ["PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS"] == "30"
        assert "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL" not in os.environ
    assert os.environ["PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS"] == "30"
