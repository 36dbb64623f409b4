"""The path guard: every path a request names resolves inside the data roots, or is refused."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from api.errors import PathRefused
from api.paths import check_run_parameters, resolve_inside


@pytest.fixture()
def roots(tmp_path: Path) -> list[Path]:
    first, second = tmp_path / "data", tmp_path / "more"
    (first / "kitti").mkdir(parents=True)
    second.mkdir()
    return [first.resolve(), second.resolve()]


def test_relative_paths_resolve_in_the_first_root(roots: list[Path]) -> None:
    assert resolve_inside("kitti/training", roots) == roots[0] / "kitti" / "training"
    assert resolve_inside("./kitti", roots) == roots[0] / "kitti"


def test_absolute_paths_inside_any_root_are_kept(roots: list[Path]) -> None:
    assert resolve_inside(str(roots[1] / "x.txt"), roots) == roots[1] / "x.txt"
    assert resolve_inside(str(roots[0]), roots) == roots[0]


@pytest.mark.parametrize(
    ("value", "reason"),
    [
        ("..", "'..'"),
        ("kitti/../../x", "'..'"),
        ("/etc/passwd", "outside the data roots"),
        ("file:///etc/passwd", "URLs"),
        ("http://example.com/x", "URLs"),
        ("s3://bucket/key", "URLs"),
        ("C:/Windows", "drive letters"),
        ("~root/.ssh", "'~'"),
        ("kitti\\..\\..\\x", "backslashes"),
        ("a\x00b", "NUL"),
        ("", "non-empty"),
    ],
)
def test_refused_paths(roots: list[Path], value: str, reason: str) -> None:
    with pytest.raises(PathRefused, match=reason):
        resolve_inside(value, roots)


def test_symlinks_that_leave_the_roots_are_refused(roots: list[Path], tmp_path: Path) -> None:
    (tmp_path / "secret").mkdir()
    (roots[0] / "escape").symlink_to(tmp_path / "secret", target_is_directory=True)
    (roots[0] / "inside").symlink_to(roots[0] / "kitti", target_is_directory=True)
    with pytest.raises(PathRefused, match="symlink"):
        resolve_inside("escape/file", roots)
    assert resolve_inside("inside/x", roots) == roots[0] / "kitti" / "x"


def _expected(value: str, root: Path) -> Path | None:
    """Where ``value`` should land, by the documented rules (no symlinks under ``root``), or None
    when it must be refused: empty, a backslash, a URL scheme or drive letter, a leading '~', a
    '..' component, or a location outside ``root``."""
    if not value or "\\" in value or value.startswith("~") or ".." in value.split("/"):
        return None
    if re.match(r"[A-Za-z][A-Za-z0-9+.-]*:", value):
        return None
    target = Path(os.path.normpath(value if value.startswith("/") else os.path.join(root, value)))
    return target if target == root or target.is_relative_to(root) else None


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.sampled_from(["a", "b", ".", "/", "~", ":", "\\", "..", "//", "file:", "/etc", "-"]), max_size=12).map(
        "".join
    )
)
def test_a_path_is_accepted_exactly_when_it_lies_inside_a_root(
    tmp_path_factory: pytest.TempPathFactory, value: str
) -> None:
    root = tmp_path_factory.getbasetemp().resolve() / "hypothesis-root"
    root.mkdir(exist_ok=True)
    expected = _expected(value, root)
    try:
        resolved = resolve_inside(value, [root])
    except PathRefused:
        assert expected is None, f"{value!r} refused, expected {expected}"
        return
    assert resolved == expected, value


@pytest.mark.parametrize("value", ["a", "a/./b//", ".", "-", "b-a", "/ROOT/x", "/ROOT"])
def test_the_oracle_and_the_resolver_agree_on_accepted_paths(tmp_path: Path, value: str) -> None:
    """Paths the property test's alphabet can build that must be accepted (so neither the
    property nor its oracle can pass by refusing everything)."""
    root = tmp_path.resolve()
    value = value.replace("/ROOT", str(root))
    expected = _expected(value, root)
    assert expected is not None and resolve_inside(value, [root]) == expected


def test_run_parameters_are_checked_where_they_name_paths(roots: list[Path]) -> None:
    parameters = {
        "sequence_id": "kitti:0000",  # not a path: left as it is
        "rounds": 3,
        "dataset_root": "kitti",
        "inputs": {"labels_path": "kitti/labels.txt", "threshold": 0.5},
        "extra": ["a/b", "plain"],
    }
    checked = check_run_parameters(parameters, roots)
    assert checked == {
        "sequence_id": "kitti:0000",
        "rounds": 3,
        "dataset_root": str(roots[0] / "kitti"),
        "inputs": {"labels_path": str(roots[0] / "kitti" / "labels.txt"), "threshold": 0.5},
        "extra": [str(roots[0] / "a" / "b"), "plain"],
    }
    with pytest.raises(PathRefused, match=r"parameter inputs\.labels_path"):
        check_run_parameters({"inputs": {"labels_path": "/etc/shadow"}}, roots)
