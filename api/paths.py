"""Which files and folders a request may name: only ones inside the configured data roots.

Refused, with 400 and the reason: URL schemes (``file:``, ``s3://``, ``http://``, ``C:``), ``~``,
``..`` anywhere, backslashes, NUL bytes, absolute paths outside every root, and paths whose
real location (symlinks resolved) leaves the roots. Relative paths are taken relative to the
first root. This is the guard MLflow lacked (CVE-2023-6977: a path in a request read any file).

Run parameters are free-form, so check_run_parameters treats a string as a path when its key
says so (``..._path``, ``..._dir``, ``root``, ``checkpoint``, ...) or when the value looks like
one (contains ``/``, starts with ``.`` or ``~``, or carries a URL scheme).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from typing import Any

from api.errors import PathRefused

MAX_PATH_CHARS = 1024
MAX_NAME_BYTES = 255  # NAME_MAX of Linux file systems
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")
_PATH_KEY = re.compile(r"(^|_)(path|paths|dir|dirs|root|roots|file|files|src|out|output|target|config|checkpoint)$")


def resolve_inside(value: str, roots: Sequence[Path], what: str = "path") -> Path:
    """The absolute, symlink-free location of ``value``; PathRefused unless it is in ``roots``.

    roots: absolute, resolved folders. The path need not exist yet (an export target).
    """
    if not isinstance(value, str) or not value:
        raise PathRefused(f"{what}: expected a non-empty path")
    if "\x00" in value or "\\" in value:
        raise PathRefused(f"{what} {value!r}: NUL bytes and backslashes are not allowed in paths")
    if _SCHEME.match(value):
        raise PathRefused(f"{what} {value!r}: URLs and drive letters are not allowed, only paths in the data roots")
    if value.startswith("~"):
        raise PathRefused(f"{what} {value!r}: '~' is not expanded; give a path inside the data roots")
    parts = PurePosixPath(value).parts
    if ".." in parts:
        raise PathRefused(f"{what} {value!r}: '..' is not allowed in paths")
    if len(value) > MAX_PATH_CHARS or any(len(part.encode()) > MAX_NAME_BYTES for part in parts):
        raise PathRefused(f"{what}: paths are at most {MAX_PATH_CHARS} characters, names {MAX_NAME_BYTES} bytes")
    candidate = Path(value) if value.startswith("/") else roots[0] / value
    real = candidate.resolve(strict=False)
    for root in roots:
        if real == root or real.is_relative_to(root):
            return real
    listed = ", ".join(str(root) for root in roots)
    if candidate.absolute() != real and any(candidate.absolute().is_relative_to(r) for r in roots):
        raise PathRefused(f"{what} {value!r}: a symlink leads outside the data roots ({listed})")
    raise PathRefused(f"{what} {value!r}: outside the data roots ({listed})")


def _looks_like_path(key: str, value: str) -> bool:
    return bool(
        _PATH_KEY.search(key.lower())
        or "/" in value
        or "\\" in value
        or value.startswith((".", "~"))
        or (_SCHEME.match(value) and "//" in value)
        or value.lower().startswith("file:")
    )


def check_run_parameters(parameters: dict[str, Any], roots: Sequence[Path]) -> dict[str, Any]:
    """``parameters`` with every path-like string replaced by its resolved location in ``roots``.

    Nested dicts and lists are walked; PathRefused names the parameter of the first bad path.
    """

    def walk(value: Any, key: str, where: str) -> Any:
        if isinstance(value, dict):
            return {k: walk(v, k, f"{where}.{k}") for k, v in value.items()}
        if isinstance(value, list):
            return [walk(v, key, f"{where}[{i}]") for i, v in enumerate(value)]
        if isinstance(value, str) and _looks_like_path(key, value):
            return str(resolve_inside(value, roots, what=f"parameter {where}"))
        return value

    return {k: walk(v, k, k) for k, v in parameters.items()}
