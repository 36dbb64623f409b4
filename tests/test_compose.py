"""docker-compose.yml, the Dockerfile and .env.example, checked without Docker (no engine runs here).

The compose file must parse, hold the four services with health checks and the shared data
volume, and every command must name a real entry point: the project's ``autolabel`` console
script with a registered subcommand and its options, or Prefect's CLI (asked for ``--help``).
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
import typer.main
import yaml

from cli import build_app

REPO = Path(__file__).resolve().parents[1]
SERVICES = {"postgres", "prefect-server", "prefect-worker", "api"}


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((REPO / "docker-compose.yml").read_text())


def _env_names(text: str) -> set[str]:
    return set(re.findall(r"\$\{([A-Z0-9_]+)", text))


def test_compose_has_the_services_health_checks_and_shared_volume(compose: dict) -> None:
    services = compose["services"]
    assert set(services) == SERVICES
    for name, service in services.items():
        assert service["healthcheck"]["test"], name
    assert {"postgres-data", "autolabel-data"} <= set(compose["volumes"])
    for name in ("api", "prefect-worker"):
        assert "autolabel-data:/data" in services[name]["volumes"]
        assert services[name]["environment"]["AUTOLABEL_STORE_ROOT"] == "/data/store"
    assert services["prefect-server"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert "postgresql+asyncpg://" in services["prefect-server"]["environment"]["PREFECT_API_DATABASE_CONNECTION_URL"]
    for name in ("api", "prefect-worker"):
        assert services[name]["environment"]["PREFECT_API_URL"] == "http://prefect-server:4200/api"


def test_autolabel_commands_name_registered_subcommands(compose: dict) -> None:
    scripts = {ep.name: ep.value for ep in metadata.entry_points(group="console_scripts")}
    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert declared["autolabel"] == "cli:main" == scripts["autolabel"]
    group = typer.main.get_command(build_app())
    commands = [s["command"] for s in compose["services"].values() if s.get("command", [""])[0] == "autolabel"]
    assert commands, "the api service runs the autolabel CLI"
    for command in commands:
        assert command[1] in group.commands, f"`autolabel {command[1]}` is not registered in cli"
        options = {opt for param in group.commands[command[1]].params for opt in param.opts}
        assert {arg for arg in command[2:] if arg.startswith("--")} <= options


def test_prefect_commands_exist(compose: dict) -> None:
    assert "prefect" in {ep.name for ep in metadata.entry_points(group="console_scripts")}
    commands = [s["command"] for s in compose["services"].values() if s.get("command", [""])[0] == "prefect"]
    assert {tuple(c[:3]) for c in commands} == {
        ("prefect", "server", "start"),
        ("prefect", "worker", "start"),
    }
    prefect = str(Path(sys.executable).parent / "prefect")
    runs = [subprocess.Popen([prefect, *c[1:3], "--help"], stdout=subprocess.PIPE, text=True) for c in commands]
    for command, run in zip(commands, runs, strict=True):
        help_text, _ = run.communicate(timeout=60)
        assert run.returncode == 0, command
        for option in (arg for arg in command[3:] if arg.startswith("--")):
            assert option in help_text, (command, option)


def test_health_checks_call_real_routes(compose: dict, tmp_path: Path) -> None:
    from api.main import create_app
    from api.settings import Settings

    services = compose["services"]
    api_check = " ".join(services["api"]["healthcheck"]["test"])
    assert "http://localhost:8000/health" in api_check
    app = create_app(Settings(store_root=tmp_path / "store", data_roots=(tmp_path,)))
    assert "/health" in app.openapi()["paths"]
    assert "/api/health" in " ".join(services["prefect-server"]["healthcheck"]["test"])
    assert "--with-healthcheck" in services["prefect-worker"]["command"]


def test_env_example_sets_every_variable_compose_uses(compose: dict) -> None:
    text = (REPO / "docker-compose.yml").read_text()
    example = (REPO / ".env.example").read_text()
    defined = {line.split("=", 1)[0] for line in example.splitlines() if "=" in line and not line.startswith("#")}
    assert _env_names(text) <= defined
    settings_fields = {
        f"AUTOLABEL_{name.upper()}" for name in __import__("api.settings").settings.Settings.model_fields
    }
    assert {
        name for name in defined if name.startswith("AUTOLABEL_") and name != "AUTOLABEL_WORK_POOL"
    } <= settings_fields


def test_dockerfile_installs_the_project_and_serves_the_api() -> None:
    dockerfile = (REPO / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11", dockerfile, re.MULTILINE)
    assert 'CMD ["autolabel", "serve", "--host", "0.0.0.0", "--port", "8000"]' in dockerfile
    for package in ("autolabel", "storage", "flows", "api"):
        assert f"COPY {package} ./{package}" in dockerfile
    assert "USER autolabel" in dockerfile


def _image_files(dockerfile: str) -> tuple[Path, set[str]]:
    """(WORKDIR, the repository paths the Dockerfile copies into the image, as given)."""
    workdir = Path(re.search(r"^WORKDIR (\S+)", dockerfile, re.MULTILINE).group(1))
    copied: set[str] = set()
    for line in re.findall(r"^COPY (.+)$", dockerfile, re.MULTILINE):
        *sources, _target = line.split()
        copied.update(source for source in sources if not source.startswith("--"))
    return workdir, copied


def _in_image(path: str, copied: set[str]) -> bool:
    """Whether repository file ``path`` is copied, itself or as part of a copied folder."""
    return any(path == source or path.startswith(source.rstrip("/") + "/") for source in copied)


def _requirement_names(pyproject: dict) -> set[str]:
    return {re.split(r"[<>=!~\[ ;]", req, maxsplit=1)[0].lower() for req in pyproject["project"]["dependencies"]}


def test_every_service_command_exists_in_the_image(compose: dict) -> None:
    """Each command is a console script the image's `pip install .` puts on PATH: the project's own
    (pyproject's [project.scripts]) or a declared dependency's (prefect), or the Dockerfile's python."""
    dockerfile = (REPO / "Dockerfile").read_text()
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text())
    installed = dict.fromkeys(pyproject["project"]["scripts"], "autolabel")
    dependencies = _requirement_names(pyproject)
    for ep in metadata.entry_points(group="console_scripts"):
        package = ep.dist.name.lower() if ep.dist is not None else ""
        if package in dependencies:
            installed.setdefault(ep.name, package)
    assert re.search(r"pip install \. ", dockerfile) and "pip install --no-deps ." in dockerfile
    cmd = re.search(r'^CMD \[(.+)\]$', dockerfile, re.MULTILINE).group(1)
    commands = [[part.strip().strip('"') for part in cmd.split(",")]]
    for name, service in compose["services"].items():
        if service.get("image", "").startswith("postgres"):
            continue  # the official Postgres image, not ours
        assert service["image"] == "autolabel:latest" and service["build"]["context"] == ".", name
        commands.append(service["command"])
        commands.append(service["healthcheck"]["test"][1:])  # ["CMD", program, ...]
    for command in commands:
        program = command[0]
        assert program in installed or program == "python", f"{program!r} is not installed in the image"


def test_prefect_yaml_and_its_entry_points_are_in_the_image() -> None:
    dockerfile = (REPO / "Dockerfile").read_text()
    workdir, copied = _image_files(dockerfile)
    assert _in_image("prefect.yaml", copied), "the Dockerfile must COPY prefect.yaml (prefect deploy reads it)"
    deploy = yaml.safe_load((REPO / "prefect.yaml").read_text())
    (step,) = [s["prefect.deployments.steps.set_working_directory"] for s in deploy["pull"]]
    assert Path(step["directory"]) == workdir  # the worker runs the flows where the files are
    import importlib

    for deployment in deploy["deployments"]:
        file, function = deployment["entrypoint"].split(":")
        assert (REPO / file).is_file() and _in_image(file, copied), deployment["entrypoint"]
        module = importlib.import_module(file.removesuffix(".py").replace("/", "."))
        assert callable(getattr(module, function)), deployment["entrypoint"]
