"""cli.json_config: a ``--config FILE`` is a JSON object, or one InputError naming the file (and line)."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from autolabel.errors import InputError
from cli import BadInputExitsTwo
from cli.json_config import read_json_object


def test_a_json_object_comes_back_as_its_dict_nested_values_included(tmp_path: Path) -> None:
    path = tmp_path / "sim.json"
    path.write_text('{\n  "n_frames": 12,\n  "traffic": {"categories": ["Car", "Van"], "van_fraction": 0.5}\n}\n')
    assert read_json_object(path, "SimConfig") == {
        "n_frames": 12,
        "traffic": {"categories": ["Car", "Van"], "van_fraction": 0.5},
    }


def test_an_empty_object_is_no_overrides(tmp_path: Path) -> None:
    path = tmp_path / "none.json"
    path.write_text("{}")
    assert read_json_object(path, "SimConfig") == {}


@pytest.mark.parametrize(
    ("text", "line", "reason"),
    [
        ('{\n  "n_frames": 12,\n  "seed": ,\n}\n', 3, "Expecting value"),
        ('{\n  "n_frames": 12\n  "seed": 1\n}\n', 3, "Expecting ',' delimiter"),
        ("", 1, "Expecting value"),
        ('{"n_frames": 12}\n\n{"again": 1}\n', 3, "Extra data"),
    ],
)
def test_bad_json_names_the_file_and_the_line_of_the_fault(tmp_path: Path, text: str, line: int, reason: str) -> None:
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(InputError) as caught:
        read_json_object(path, "SimConfig")
    error = caught.value
    assert (error.path, error.line) == (str(path), line)
    assert str(error) == f"{path}:{line}: not JSON: {reason}"
    assert "\n" not in str(error)


@pytest.mark.parametrize("text", ["[1, 2]", "12", '"n_frames"', "null", "true"])
def test_json_that_is_not_an_object_names_the_file_and_what_was_expected(tmp_path: Path, text: str) -> None:
    path = tmp_path / "list.json"
    path.write_text(text)
    with pytest.raises(InputError) as caught:
        read_json_object(path, "SemimConfig")
    assert caught.value.line is None
    assert str(caught.value) == f"{path}: expected a JSON object of SemimConfig fields"


def test_a_missing_or_undecodable_file_is_bad_input_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "absent.json"
    with pytest.raises(InputError) as caught:
        read_json_object(missing, "SimConfig")
    assert caught.value.path == str(missing)
    assert str(caught.value).startswith(f"{missing}: cannot read config: ")
    binary = tmp_path / "binary.json"
    binary.write_bytes(b'{"n_frames": "\xff\xfe"}')
    with pytest.raises(InputError) as caught:
        read_json_object(binary, "SimConfig")
    assert str(caught.value).startswith(f"{binary}: cannot read config: ")
    folder = tmp_path / "folder.json"
    folder.mkdir()
    with pytest.raises(InputError, match="cannot read config"):
        read_json_object(folder, "SimConfig")


def test_the_cli_group_turns_the_error_into_one_line_and_exit_2(tmp_path: Path) -> None:
    """The error type is the one BadInputExitsTwo catches: every --config command exits 2, no traceback."""
    app = typer.Typer(cls=BadInputExitsTwo)

    @app.callback()
    def _group() -> None:
        """A group, as the real CLI is."""

    @app.command()
    def show(config: Path) -> None:
        typer.echo(sorted(read_json_object(config, "SimConfig")))

    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text('{"b": 1, "a": 2}')
    bad.write_text('{\n"a": 1,,\n}')
    runner = CliRunner()
    assert runner.invoke(app, ["show", str(good)]).output == "['a', 'b']\n"
    result = runner.invoke(app, ["show", str(bad)])
    assert result.exit_code == 2
    assert result.output == f"error: {bad}:2: not JSON: Expecting property name enclosed in double quotes\n"
    assert result.exception is not None and not isinstance(result.exception, InputError)
