"""``autolabel store check``: find damaged write units, and move them aside with ``--quarantine``.

    autolabel store check [--store ./data/store]               exit 0: every unit whole; 1: damaged
    autolabel store check --quarantine                          move damaged units to ROOT/_quarantine/
    autolabel store compact [--store ./data/store] [--full]    write the store's index (storage.store_index)

Every unit's files are read whole (every row of every table, the points file's length), so this
finds what the API's quick check (footers, counts) finds and more. Each damaged unit is one line,
``DATASET:SEQUENCE:UNIT: FILE: what is wrong``. After ``--quarantine`` the store serves cleanly;
re-running the ingest (or the run) that wrote a quarantined unit writes it again.
"""

from __future__ import annotations

from pathlib import Path

import duckdb
import typer

from storage.layout import DEFAULT_STORE_ROOT, open_store
from storage.object_store import is_s3_url
from storage.s3_store import QUARANTINE_PREFIX, open_s3_store
from storage.s3_views import check_s3_store, quarantine_s3_units
from storage.store_check import check_store, quarantine
from storage.store_compaction import compact as compact_index
from storage.store_index import index_generations, load_index
from storage.unit_health import UnitProblem


def check(
    store_root: Path = typer.Option(
        DEFAULT_STORE_ROOT, "--store", envvar="AUTOLABEL_STORE_ROOT", help="Store root folder or s3://bucket/prefix."
    ),
    move_aside: bool = typer.Option(
        False, "--quarantine", help="Move damaged units into ROOT/_quarantine/ so the store serves cleanly."
    ),
) -> None:
    """Check every committed unit of the store; exit 1 and list the damaged ones."""
    if is_s3_url(store_root):  # every object against its manifest's size and SHA-256
        remote = open_s3_store(str(store_root))
        report = check_s3_store(remote, deep=True)

        def move(problems: tuple[UnitProblem, ...]) -> tuple[int, str]:
            return len(quarantine_s3_units(remote, problems)), f"{remote.location}/{QUARANTINE_PREFIX}"

    else:
        if not store_root.is_dir():
            typer.echo(f"error: {store_root}: no store here (not a folder)", err=True)
            raise typer.Exit(code=2)
        store = open_store(store_root)
        report = check_store(store, deep=True)

        def move(problems: tuple[UnitProblem, ...]) -> tuple[int, str]:
            return len(quarantine(store, problems)), str(store.quarantine_dir)

    for problem in report.problems:
        typer.echo(problem.describe())
    if not report.problems:
        typer.echo(f"store ok: {len(report.listing)} units, none damaged")
        return
    if move_aside:
        moved, where = move(report.problems)
        typer.echo(f"moved {moved} damaged units to {where}; re-run their ingest or run to repair")
        return
    typer.echo(f"{len(report.problems)} of {len(report.listing)} units damaged (--quarantine moves them aside)")
    raise typer.Exit(code=1)


def compact(
    store_root: Path = typer.Option(
        DEFAULT_STORE_ROOT, "--store", envvar="AUTOLABEL_STORE_ROOT", help="Store root folder or s3://bucket/prefix."
    ),
    full: bool = typer.Option(False, "--full", help="Rebuild from every unit, each checked, not only what changed."),
) -> None:
    """Write the store's compacted index (storage.store_index) unless it is current; safe to repeat."""
    if is_s3_url(store_root):
        typer.echo(f"error: {store_root}: a store on object storage has no compacted index (its readers list the "
                   "commit manifests instead)", err=True)  # fmt: skip
        raise typer.Exit(code=2)
    if not store_root.is_dir():
        typer.echo(f"error: {store_root}: no store here (not a folder)", err=True)
        raise typer.Exit(code=2)
    store = open_store(store_root)
    damaged_index = load_index(store) is None and bool(index_generations(store))
    try:
        index, written = compact_index(store, full=full)
    except (OSError, duckdb.Error) as error:  # a unit that vanished or broke mid-read: nothing was written
        typer.echo(f"error: {store_root}: the index could not be written: {str(error).splitlines()[0]}", err=True)
        raise typer.Exit(code=2) from None
    if damaged_index:
        typer.echo("the newest index could not be read and was replaced", err=True)
    indexed = sum(1 for _, whole, _ in index.covered.values() if whole)
    damaged = sum(1 for *_, damaged in index.covered.values() if damaged)
    state = "written" if written else "already current"
    typer.echo(f"index {index.generation} {state}: {indexed} sequences indexed, {damaged} with damaged units left out")


def register(app: typer.Typer) -> None:
    """Add the ``store`` group (``store check``, ``store compact``) to ``app``."""
    group = typer.Typer(
        help="Check the store for damaged units and move them aside; compact its index.", no_args_is_help=True
    )
    group.command("check")(check)
    group.command("compact")(compact)
    app.add_typer(group, name="store")
