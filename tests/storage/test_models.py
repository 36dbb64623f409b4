"""The models registry: one immutable row per model, written once, queried with DuckDB."""

from __future__ import annotations

from pathlib import Path

import duckdb
import pytest

from autolabel import atomic_file as atomic_file_module  # does the commit's hard link
from storage.layout import MissingFromStore, Store, open_store
from storage.models import (
    MODEL_SCHEMA,
    create_models_view,
    get_model,
    list_models,
    model_checkpoint_path,
    model_lineage,
    register_model,
)


@pytest.fixture
def store(tmp_path: Path) -> Store:
    return open_store(tmp_path / "store")


def checkpoint(store: Store, model_id: str) -> Path:
    path = model_checkpoint_path(store, model_id)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"weights")
    return path


def test_a_registered_model_reads_back_with_all_its_fields(store: Store) -> None:
    path = checkpoint(store, "pre")
    assert register_model(store, "pre", path, {"epochs": 3, "model": {"points": 64}}, datasets=["kitti"],
                          metrics={"loss": 0.25}, run_id="run-1")  # fmt: skip
    model = get_model(store, "pre")
    assert (model.model_id, model.checkpoint, model.parent, model.run_id) == ("pre", path.resolve(), None, "run-1")
    assert model.config == {"epochs": 3, "model": {"points": 64}}
    assert (model.datasets, model.metrics) == (("kitti",), {"loss": 0.25})
    assert model.created_at.tzinfo is not None


def test_registering_an_id_again_writes_nothing(store: Store) -> None:
    path = checkpoint(store, "m")
    assert register_model(store, "m", path, {"a": 1}, metrics={"loss": 1.0})
    first = get_model(store, "m")
    files = sorted(p.name for p in path.parent.iterdir())
    assert not register_model(store, "m", path, {"a": 2}, metrics={"loss": 0.1})
    assert get_model(store, "m") == first
    assert sorted(p.name for p in path.parent.iterdir()) == files
    assert [m.model_id for m in list_models(store)] == ["m"]


def test_lineage_and_listing_by_dataset(store: Store) -> None:
    register_model(store, "pre", checkpoint(store, "pre"), {}, datasets=["kitti"])
    register_model(store, "mixed", checkpoint(store, "mixed"), {}, parent="pre", datasets=["kitti", "waymo"])
    register_model(store, "next", checkpoint(store, "next"), {}, parent="mixed", datasets=["kitti", "waymo"])
    assert [m.model_id for m in model_lineage(store, "next")] == ["next", "mixed", "pre"]
    assert [m.model_id for m in list_models(store)] == ["pre", "mixed", "next"]  # oldest first
    assert [m.model_id for m in list_models(store, dataset="waymo")] == ["mixed", "next"]
    assert list_models(store, dataset="nuscenes") == []


def test_bad_registrations_are_refused(store: Store, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no checkpoint file"):
        register_model(store, "m", tmp_path / "absent.pt", {})
    with pytest.raises(ValueError, match="parent model 'ghost' is not registered"):
        register_model(store, "m", checkpoint(store, "m"), {}, parent="ghost")
    with pytest.raises(ValueError, match="not allowed"):
        register_model(store, "../escape", checkpoint(store, "m"), {})
    assert list_models(store) == []


def test_an_unknown_model_names_the_registered_ones(store: Store) -> None:
    register_model(store, "a", checkpoint(store, "a"), {})
    with pytest.raises(MissingFromStore, match=r"no model 'b'.*registered: a"):
        get_model(store, "b")


def test_a_writer_killed_before_its_commit_leaves_no_model_visible(
    store: Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    class Killed(BaseException):
        """The process dies between writing the row and committing it."""

    def killed(source: str, target: str) -> None:
        raise Killed

    path = checkpoint(store, "m")
    monkeypatch.setattr(atomic_file_module.os, "link", killed)
    with pytest.raises(Killed):
        register_model(store, "m", path, {})
    monkeypatch.undo()
    assert list_models(store) == []
    with pytest.raises(MissingFromStore):
        get_model(store, "m")
    assert sorted(p.name for p in path.parent.iterdir()) == ["checkpoint.pt"]  # no temporary file left
    assert register_model(store, "m", path, {})  # the re-run registers it


def test_the_models_view_has_its_columns_on_an_empty_store(store: Store) -> None:
    conn = duckdb.connect(":memory:")
    create_models_view(conn, store)
    assert conn.execute("SELECT count(*) FROM models").fetchone() == (0,)
    assert [row[0] for row in conn.execute("DESCRIBE models").fetchall()] == MODEL_SCHEMA.names
    register_model(store, "m", checkpoint(store, "m"), {}, metrics={"loss": 0.5})
    assert conn.execute("SELECT model_id, metrics['loss'] FROM models").fetchall() == [("m", 0.5)]
