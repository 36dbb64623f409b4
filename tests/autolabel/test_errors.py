"""InputError: its message names the file and line, and it survives pickling (a Dask worker's task error)."""

from __future__ import annotations

import pickle

from autolabel.errors import InputError


def test_an_input_error_crosses_a_process_boundary_whole() -> None:
    error = InputError("labels/0000.txt", "expected 17 or 18 columns, got 15", line=12)
    copy = pickle.loads(pickle.dumps(error))
    assert type(copy) is InputError
    assert str(copy) == str(error) == "labels/0000.txt:12: expected 17 or 18 columns, got 15"
    assert (copy.path, copy.line, copy.reason) == ("labels/0000.txt", 12, "expected 17 or 18 columns, got 15")
    assert str(pickle.loads(pickle.dumps(InputError(None, "no tracks")))) == "<input>: no tracks"
