"""Ingest -> SEMIM -> API with the store on a real S3 endpoint (moto's server on loopback): the
flows read their data from the bucket and write their runs, models and tracks into it."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.main import create_app
from api.settings import Settings
from autolabel.train.checkpoint import load_checkpoint
from flows.semim import semim
from storage.api_keys import create_key
from storage.ingest import ingest_kitti
from storage.layout import open_store
from storage.models import get_model, list_models
from storage.runs import list_runs, read_run
from storage.s3_store import COMMITS_PREFIX, LEASES_PREFIX, S3Store
from tests.flows.conftest import LABELLED, UNLABELLED

pytestmark = pytest.mark.slow


def test_ingest_semim_and_the_api_on_object_storage(
    prefect_harness: None, sim_root: Path, s3_url: str, tmp_path: Path
) -> None:
    store = open_store(s3_url)
    assert isinstance(store, S3Store)
    ingest_kitti(store, sim_root, LABELLED, sequences=["0000"], progress=False)
    ingest_kitti(store, sim_root, UNLABELLED, sequences=["0001"], progress=False)
    result = semim(LABELLED, UNLABELLED, preset="tiny", run_id="s3-semim", store_root=s3_url)

    # Runs and models are records in the bucket; a model's checkpoint is uploaded beside its record.
    assert {run.run_id: run.status for run in list_runs(store)} == {
        "s3-semim": "completed", "s3-semim.pretrain": "completed", "s3-semim.pseudo": "completed",
        "s3-semim.mixed": "completed",
    }  # fmt: skip
    assert [m.model_id for m in list_models(store)] == ["s3-semim.pretrain", "s3-semim.mixed"]
    fresh = S3Store(tmp_path / "other-scratch", objects=store.objects)
    mixed = get_model(fresh, result.model_id)  # another machine: downloads the checkpoint
    assert mixed.checkpoint.is_relative_to(tmp_path / "other-scratch")
    assert load_checkpoint(mixed.checkpoint).meta.epoch == 1
    committed = {info.key.split("/", 1)[1] for info in store.objects.list(COMMITS_PREFIX)}
    assert committed == {
        f"dataset={LABELLED}/sequence=0000/unit=ingest.json", f"dataset={UNLABELLED}/sequence=0001/unit=ingest.json",
        f"dataset={UNLABELLED}/sequence=0001/unit=run-s3-semim.pseudo.json",
    }  # fmt: skip
    assert store.objects.list(LEASES_PREFIX) == []

    # The API over the bucket serves the pseudo labels and the run.
    settings = Settings(store_root=s3_url, data_roots=(tmp_path,))
    client = TestClient(create_app(settings), raise_server_exceptions=False)
    _, key = create_key(store, "read", "reader")
    headers = {"Authorization": f"Bearer {key}"}
    tracks = client.get(f"/sequences/{UNLABELLED}:0001/tracks?source=pseudo", headers=headers)
    assert tracks.status_code == 200
    assert tracks.json()["total"] > 0 and {t["run_id"] for t in tracks.json()["items"]} == {"s3-semim.pseudo"}
    run = client.get("/runs/s3-semim.pseudo", headers=headers)
    assert run.status_code == 200
    assert [s["sequence_id"] for s in run.json()["sequences"]] == [f"{UNLABELLED}:0001"]
    recorded = read_run(store, "s3-semim.pseudo")
    assert recorded is not None and recorded.metrics and run.json()["metrics"] == recorded.metrics
