"""The one ``--store`` option of every command that opens the store.

Every command reads the store root the same way: ``--store``, else ``AUTOLABEL_STORE_ROOT`` (the
variable the API and the flows read, flows.settings / api.settings), else ``./data/store``. So
``docker compose exec api autolabel keys create ...`` writes into the store the API serves.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from storage.layout import DEFAULT_STORE_ROOT

STORE_ROOT_VARIABLE = "AUTOLABEL_STORE_ROOT"

StoreRootOption = Annotated[
    Path,
    typer.Option(
        "--store",
        envvar=STORE_ROOT_VARIABLE,
        show_envvar=True,
        help=f"Store root folder or s3://bucket/prefix (default: {STORE_ROOT_VARIABLE}, else {DEFAULT_STORE_ROOT}).",
    ),
]
"""A command's ``store_root: StoreRootOption = DEFAULT_STORE_ROOT`` parameter."""
