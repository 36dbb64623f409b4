"""Every committed unit of a store, which of them are damaged, and moving damaged ones aside.

``check_store`` lists the unit folders (one directory read per dataset and sequence, one stat
per file) and checks each unit (storage.unit_health, cached by the files' stamps, so checking an
unchanged store again reads no Parquet). ``quarantine`` renames damaged units into
``ROOT/_quarantine/``: the store then serves cleanly, and re-running the ingest or the run that
wrote a unit writes it again (its slot is free).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from storage.layout import SEED_NAME, TABLE_FILES, Store
from storage.unit_health import FileStamp, UnitProblem, UnitRef, check_unit, unit_stamp

UnitListing = tuple[tuple[UnitRef, tuple[FileStamp, ...]], ...]
"""Every committed unit with its files' stamps, sorted by (dataset, sequence, unit)."""


def _hive_children(folder: Path, key: str) -> list[tuple[str, Path]]:
    """(value, path) of the ``key=value`` sub-folders of ``folder``, by value."""
    prefix = f"{key}="
    try:
        with os.scandir(folder) as entries:
            found = [
                (entry.name[len(prefix) :], Path(entry.path))
                for entry in entries
                if entry.name.startswith(prefix) and entry.is_dir(follow_symlinks=False)
            ]
    except (FileNotFoundError, NotADirectoryError):
        return []
    return sorted(found)


def list_store_units(store: Store) -> UnitListing:
    """Every committed unit of ``store`` (the zero-row seeds left out) and its file stamps."""
    listing = []
    for dataset, dataset_dir in _hive_children(store.sequences_dir, "dataset"):
        if dataset == SEED_NAME:
            continue
        for sequence, sequence_dir in _hive_children(dataset_dir, "sequence"):
            for unit, unit_dir in _hive_children(sequence_dir, "unit"):
                stamp = unit_stamp(unit_dir)
                if stamp is not None:  # None: renamed away since the folder was read
                    listing.append((UnitRef(dataset, sequence, unit, unit_dir), stamp))
    return tuple(listing)


@dataclass(frozen=True)
class StoreReport:
    """A store's units as listed once, and the problems of the damaged ones."""

    listing: UnitListing
    problems: tuple[UnitProblem, ...]

    @property
    def healthy(self) -> list[UnitRef]:
        damaged = {problem.unit for problem in self.problems}
        return [unit for unit, _ in self.listing if unit not in damaged]

    def healthy_files(self, table: str) -> list[Path]:
        """The ``table`` files of the healthy units (storage.layout TABLE_FILES names them)."""
        name = TABLE_FILES[table]
        damaged = {problem.unit for problem in self.problems}
        return [
            unit.folder / name
            for unit, stamp in self.listing
            if unit not in damaged and any(file == name for file, *_ in stamp)
        ]


def check_listing(
    listing: UnitListing, *, deep: bool = False, deep_units: frozenset[UnitRef] = frozenset()
) -> StoreReport:
    """Check every unit of ``listing``; units whose stamps were checked before are not read again.

    deep_units: units checked deep even when ``deep`` is False (those a query failed on).
    """
    problems = tuple(
        problem
        for unit, stamp in listing
        if (problem := check_unit(unit, stamp, deep=deep or unit in deep_units)) is not None
    )
    return StoreReport(listing, problems)


def check_store(store: Store, *, deep: bool = False) -> StoreReport:
    """List and check every unit of ``store`` (deep: read every row of every table too)."""
    return check_listing(list_store_units(store), deep=deep)


def quarantine(store: Store, problems: tuple[UnitProblem, ...]) -> list[Path]:
    """Move each damaged unit into ``ROOT/_quarantine/D/S/U-<UTC time>`` (one rename); the new paths.

    A rename is atomic, so readers see the unit whole-damaged or gone, never half moved. A unit
    already gone (another process quarantined or replaced it) is skipped.
    """
    moved = []
    when = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%f")
    for problem in problems:
        ref = problem.unit
        target = store.quarantine_dir / ref.dataset / ref.sequence / f"{ref.unit}-{when}"
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(ref.folder, target)
        except FileNotFoundError:
            continue
        moved.append(target)
    return moved
