"""Strict config construction: unknown keys and wrong types are errors, nesting works."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from autolabel.config import config_from_dict, config_to_dict
from autolabel.errors import ConfigError, InputError


@dataclass(frozen=True)
class Inner:
    width: int = 64
    scale: float = 1.0


@dataclass(frozen=True)
class Outer:
    name: str = "m2track"
    sizes: tuple[int, ...] = (64, 128)
    inner: Inner = field(default_factory=Inner)


def test_defaults_and_overrides() -> None:
    config = config_from_dict(Outer, {"name": "cpu", "inner": {"width": 16}})
    assert config == Outer(name="cpu", inner=Inner(width=16, scale=1.0))


def test_round_trip_through_dict() -> None:
    config = Outer(name="x", sizes=(1, 2, 3), inner=Inner(width=8, scale=0.5))
    assert config_from_dict(Outer, config_to_dict(config)) == config


def test_list_becomes_tuple_and_int_becomes_float() -> None:
    config = config_from_dict(Outer, {"sizes": [8, 16], "inner": {"scale": 2}})
    assert config.sizes == (8, 16)
    assert isinstance(config.inner.scale, float) and config.inner.scale == 2.0


def test_unknown_key_names_the_key_and_the_valid_ones() -> None:
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['widht'\].*'width'"):
        config_from_dict(Outer, {"inner": {"widht": 3}})


def test_wrong_type_is_an_error() -> None:
    with pytest.raises(ConfigError, match="Inner.width: expected int"):
        config_from_dict(Outer, {"inner": {"width": "wide"}})


def test_input_error_names_file_and_line() -> None:
    error = InputError("label_02/0000.txt", "expected 17 or 18 columns, got 3", line=12)
    assert str(error) == "label_02/0000.txt:12: expected 17 or 18 columns, got 3"
    assert error.path == "label_02/0000.txt" and error.line == 12
