"""Reading a ``--config FILE`` option: a JSON object of configuration overrides."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from autolabel.errors import InputError


def read_json_object(path: Path, what: str) -> dict[str, Any]:
    """The JSON object in ``path``; InputError naming the file (and line) when it is not one.

    what: the configuration the object overrides, for the message (e.g. "SimConfig").
    """
    try:
        values = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, f"cannot read config: {error}") from error
    except json.JSONDecodeError as error:
        raise InputError(path, f"not JSON: {error.msg}", line=error.lineno) from error
    if not isinstance(values, dict):
        raise InputError(path, f"expected a JSON object of {what} fields")
    return values
