"""Fixtures of the flow tests: small simulated stores (the Prefect harness and ``sim_root``: tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

from autolabel.model.build import build_model
from autolabel.semi.config import semim_preset
from autolabel.train.checkpoint import TrainingData, save_checkpoint
from storage.ingest import ingest_kitti
from storage.layout import Store, open_store
from storage.models import model_checkpoint_path, register_model

LABELLED, UNLABELLED = "lab", "unl"


def make_flow_store(folder: Path, sim_root: Path) -> Store:
    """A store with dataset "lab" (simulated sequence 0000) and "unl" (0001), both with ground truth."""
    store = open_store(folder / "store")
    ingest_kitti(store, sim_root, LABELLED, sequences=["0000"], progress=False)
    ingest_kitti(store, sim_root, UNLABELLED, sequences=["0001"], progress=False)
    return store


def register_untrained_model(store: Store, model_id: str) -> Path:
    """Register an untrained tiny-preset network (64 points per frame) as ``model_id``; -> its checkpoint."""
    config = semim_preset("tiny")
    checkpoint = save_checkpoint(
        model_checkpoint_path(store, model_id), build_model(config.model), config.model, config.train,
        epoch=0, data=TrainingData((), (), (), ""),
    )  # fmt: skip
    register_model(store, model_id, checkpoint, {"preset": "tiny"}, datasets=[LABELLED])
    return checkpoint


def store_listing(store: Store) -> dict[str, tuple[int, int]]:
    """Every file of the store: relative path -> (size, mtime in ns); equal listings = nothing written."""
    return {
        str(path.relative_to(store.root)): (path.stat().st_size, path.stat().st_mtime_ns)
        for path in sorted(store.root.rglob("*"))
        if path.is_file()
    }
