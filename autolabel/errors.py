"""Errors that name the bad input, so the CLI can exit 2 and the API answer 4xx."""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad user input: a file that cannot be read as what it claims to be.

    The message always names the file, and the line where there is one:
    ``path/to/0000.txt:12: expected 17 or 18 columns, got 15``.
    """

    def __init__(self, path: str | Path | None, message: str, line: int | None = None) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        self.reason = message
        where = self.path or "<input>"
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {message}")

    def __reduce__(self) -> tuple[type[InputError], tuple[str | None, str, int | None]]:
        # Rebuilt from its parts, not its text: a task's error crosses to a Dask / Ray worker's caller.
        return (type(self), (self.path, self.reason, self.line))


class ConfigError(ValueError):
    """A configuration with an unknown key or a value of the wrong type."""
