"""`autolabel demo`, the whole SEMIM job, at the smallest sizes, under Prefect's harness."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from autolabel.metrics import aggregate, evaluate_sequence
from autolabel.train.checkpoint import load_checkpoint
from cli import build_app
from cli.demo_command import MODEL_FREE_ROWS as ROWS
from storage.connection import connect
from storage.layout import open_store
from storage.models import get_model
from storage.runs import read_run
from storage.tracks import read_tracks

TINY = ["--labelled-sequences", "1", "--unlabelled-sequences", "1", "--test-sequences", "1", "--frames", "10",
        "--epochs", "1", "--steps-per-epoch", "2"]  # fmt: skip


def _scores(out: str) -> dict[str, list[float]]:
    """The table rows: model -> [success, precision] per dataset column."""
    rows = {}
    for name in (*ROWS, "pre-trained (supervised)", "SEMIM"):
        line = next(line for line in out.splitlines() if line.startswith(name + " "))
        rows[name] = [float(x) for x in re.findall(r"\d+\.\d", line[len(name) :])]
    return rows


@pytest.mark.slow
def test_demo_runs_semim_labels_the_unlabelled_set_and_reruns_idempotently(
    prefect_harness: None, tmp_path: Path
) -> None:
    import prefect.main  # noqa: F401  (bind Prefect's log handler before CliRunner swaps stderr)

    app, runner = build_app(), CliRunner()
    first = runner.invoke(app, ["demo", "--root", str(tmp_path), *TINY])
    assert first.exit_code == 0, first.output
    scores = _scores(first.stdout)
    store = open_store(tmp_path / "store")
    # Each cell is the evaluation run the demo recorded for that model and dataset, rounded.
    models = {"pre-trained (supervised)": "demo-semim-0.pretrain", "SEMIM": "demo-semim-0.mixed", **ROWS}
    assert set(ROWS.values()) == {"zero-motion", "icp", "registration"}
    for name, model_id in models.items():
        recorded = []
        for dataset in ("demo-unlabelled", "demo-test"):
            run = read_run(store, f"demo-semim-0-eval-{dataset}-{model_id}")
            assert run is not None and run.status == "completed" and run.metrics["tracks"] > 0
            recorded += [run.metrics["success"], run.metrics["precision"]]
        assert scores[name] == pytest.approx(recorded, abs=0.051), name
    assert "auto-labels of demo-unlabelled: run 'demo-semim-0.label'" in first.stdout

    assert read_run(store, "demo-semim-0").status == "completed"
    assert get_model(store, "demo-semim-0.mixed").parent == "demo-semim-0.pretrain"
    # The SEMIM model is the pre-trained one fine-tuned: the same network, trained on.
    tuned = load_checkpoint(get_model(store, "demo-semim-0.mixed").checkpoint)
    assert tuned.meta.provenance["semim_config"]["mixed_init"] == "parent"
    gt = read_tracks(connect(store), "demo-unlabelled", "0000", source="ground_truth")
    labels = read_tracks(connect(store), "demo-unlabelled", "0000", run_id="demo-semim-0.label")
    assert {t.track_id for t in gt if t.category == "Car"} <= {t.track_id for t in labels}
    assert labels and all(t.source == "auto" and t.model_id == "demo-semim-0.mixed" for t in labels)
    # On the unlabelled set the models' cells score the stored labels: the auto-labels for SEMIM,
    # the pseudo labels for the pre-trained model (no second labelling pass).
    pseudo = read_tracks(connect(store), "demo-unlabelled", "0000", run_id="demo-semim-0.pseudo")
    assert pseudo and all(t.source == "pseudo" and t.model_id == "demo-semim-0.pretrain" for t in pseudo)
    for name, stored in (("SEMIM", labels), ("pre-trained (supervised)", pseudo)):
        report = aggregate(evaluate_sequence("0000", gt, stored, ["Car"]))
        assert scores[name][:2] == pytest.approx([report.mean.success, report.mean.precision], abs=0.051), name

    again = runner.invoke(app, ["demo", "--root", str(tmp_path), *TINY])
    assert again.exit_code == 0, again.output
    assert _scores(again.stdout) == scores  # the completed runs answer from the store
    relabelled = read_tracks(connect(store), "demo-unlabelled", "0000", run_id="demo-semim-0.label")
    assert len(relabelled) == len(labels)  # nothing duplicated
