"""The shipped model: registered on first use (once), and used when no model is named."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from autolabel.data.kitti import read_calib, read_labels
from autolabel.errors import InputError
from autolabel.model.build import build_model
from autolabel.pretrained import shipped_checkpoint
from autolabel.semi.config import semim_preset
from autolabel.train.checkpoint import TrainingData, save_checkpoint
from cli import build_app
from flows.pretrained import shipped_model, shipped_model_id
from storage.layout import Store, open_store
from storage.models import get_model, list_models
from tests.flows.conftest import LABELLED, make_flow_store, store_listing

SHIPPED_ID = re.compile(r"pretrained-cpu-wide-[0-9a-f]{12}")


@pytest.fixture
def tiny_checkpoint(tmp_path: Path) -> Path:
    """A small stand-in for the shipped file (an untrained tiny network): registration is what is tested."""
    config = semim_preset("tiny")
    return save_checkpoint(tmp_path / "shipped.pt", build_model(config.model), config.model, config.train, epoch=0,
                           data=TrainingData((), (), (), ""), metrics={"heldout_success": 12.5})  # fmt: skip


def test_registering_twice_gives_one_model_row_and_the_same_content_named_id(tmp_path: Path, tiny_checkpoint: Path):
    store = open_store(tmp_path / "store")
    first = shipped_model(store, tiny_checkpoint)
    assert first == f"pretrained-cpu-wide-{hashlib.sha256(tiny_checkpoint.read_bytes()).hexdigest()[:12]}"
    before = store_listing(store)
    assert shipped_model(store, tiny_checkpoint) == first
    assert store_listing(store) == before  # nothing written the second time
    [model] = list_models(store)
    assert (model.model_id, model.parent, model.run_id, model.metrics) == (first, None, None, {"heldout_success": 12.5})
    # The store holds its own copy: the row never points into the source tree.
    assert model.checkpoint.is_relative_to(store.root.resolve()) and model.checkpoint != tiny_checkpoint
    assert model.checkpoint.read_bytes() == tiny_checkpoint.read_bytes()
    assert model.config["source"] == "shipped" and model.config["model"]["points_per_frame"] == 64


def test_a_missing_shipped_file_is_one_clear_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no shipped model: build it with `make pretrained`"):
        shipped_model(open_store(tmp_path / "store"), tmp_path / "absent.pt")


def test_the_shipped_file_is_named_pretrained_cpu_wide_and_its_hash() -> None:
    assert SHIPPED_ID.fullmatch(shipped_model_id(shipped_checkpoint()))


@pytest.fixture(scope="module")
def store(prefect_harness: None, sim_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Store:
    return make_flow_store(tmp_path_factory.mktemp("shipped"), sim_root)


def run_cli(store: Store, *args: str | Path) -> tuple[int, str, str]:
    import prefect.main  # noqa: F401  (bind Prefect's log handler before CliRunner swaps stderr)

    result = CliRunner().invoke(build_app(), [*map(str, args), "--store", str(store.root)])
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise result.exception
    return result.exit_code, result.stdout, result.stderr


@pytest.mark.slow
def test_auto_label_a_kitti_sequence_without_a_model_uses_the_shipped_one(
    store: Store, sim_root: Path, tmp_path: Path
) -> None:
    init = sim_root / "label_02" / "0001.txt"
    args = ("auto-label", "--data", sim_root, "--sequence", "0001", "--init", init, "--out", tmp_path / "pred")
    code, out, err = run_cli(store, *args, "--run-id", "shipped-kitti")
    assert code == 0, err
    model_id = shipped_model_id(shipped_checkpoint())
    assert f"labels of run shipped-kitti.label (model {model_id})" in out
    calib = read_calib(sim_root / "calib" / "0001.txt")
    labels = read_labels(tmp_path / "pred" / "0001.txt", calib)
    assert sorted({t.track_id for t in labels}) == sorted(t.track_id for t in read_labels(init, calib))
    assert get_model(store, model_id).config["source"] == "shipped"
    # Another run, the other form (a stored dataset): the same model, still registered once.
    code, out, err = run_cli(store, "auto-label", "--dataset", LABELLED, "--run-id", "shipped-dataset")
    assert code == 0 and "run shipped-dataset: auto-labelled 0000 of lab" in out, err
    assert [m.model_id for m in list_models(store) if m.model_id.startswith("pretrained-")] == [model_id]


def test_a_model_and_a_checkpoint_together_exit_2(store: Store, sim_root: Path, tmp_path: Path) -> None:
    code, _, err = run_cli(store, "auto-label", "--dataset", LABELLED, "--model", "m", "--checkpoint", tmp_path)
    assert code == 2 and "give at most one of model_id" in err
