"""`autolabel semim` and `autolabel auto-label`: the SEMIM and auto-labelling Prefect flows from the shell.

    autolabel semim --labeled DATASET --unlabeled DATASET --preset cpu [--pretrained MODEL_ID | --pretrain]
    autolabel auto-label --dataset NAME [--model MODEL_ID | --checkpoint CKPT] [--keyframes K]
    autolabel auto-label --data KITTI_ROOT --sequence SEQ --init LABEL_FILE --out PRED_DIR
                         [--adapt [--pretrain] [--no-select]] [--keyframes K] [--to-end]
                         [--model MODEL_ID | --checkpoint CKPT]

Each command runs the same flow a deployment runs (flows.semim.semim, flows.auto_label.auto_label,
flows.auto_label_kitti.auto_label_kitti), in this process: without PREFECT_API_URL Prefect starts
its temporary local server, nothing is set up by hand. Datasets are datasets of the store
(--store, default AUTOLABEL_STORE_ROOT or data/store); models are ids of its models table.
--keyframes K: the boxes of every K-th labelled frame of each track of the init labels (counting
from its first) and its last box are kept as they are and every frame between is filled (a file
holding only keyframes: --keyframes 1). --adapt first adapts a model to the sequence with SEMIM
in offline mode (its unlabelled set: the sequence with only the first box of each init track;
its labelled set: --labeled, or a simulated dataset generated for it), starting from --model;
the starting model labels the sequence too and the adapted model's labels are kept only when
they score better on the sequence alone (--no-select: always the adapted model's); one line
says which model labelled the data and why.
Without --model / --checkpoint (semim: --pretrained) the shipped model is used, registered in
the store on first use (flows.pretrained); --pretrain pre-trains on the labelled set instead.
"""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from autolabel.errors import InputError
from cli.json_config import read_json_object
from cli.store_root import StoreRootOption
from storage.layout import DEFAULT_STORE_ROOT
from storage.runs import RunConflict


class PresetOption(StrEnum):
    cpu = "cpu"
    paper = "paper"
    tiny = "tiny"


class LabellerOption(StrEnum):
    offline = "offline"
    registration = "registration"
    online = "online"


RunIdOption = Annotated[
    str | None, typer.Option("--run-id", help="Run id (default: the Prefect flow run id); a re-run adds nothing.")
]
ConfigOption = Annotated[
    Path | None, typer.Option("--config", help="JSON file of SemimConfig overrides (nested keys).")
]


def split_names(values: list[str] | None) -> list[str] | None:
    """Repeated and comma-separated names -> one list (None when none is given)."""
    names = [n.strip() for value in values or [] for n in value.split(",") if n.strip()]
    return names or None


def read_overrides(path: Path | None) -> dict[str, Any] | None:
    """The JSON object of a --config file; InputError naming the file (and line) otherwise."""
    if path is None:
        return None
    return read_json_object(path, "SemimConfig")


def _metrics_line(metrics: dict[str, float]) -> str:
    return ", ".join(f"{name} {value:.4g}" for name, value in metrics.items())


def semim_command(
    labeled: Annotated[str, typer.Option("--labeled", help="Dataset whose ground truth trains.")],
    unlabeled: Annotated[str, typer.Option("--unlabeled", help="Dataset used with only each track's first box.")],
    preset: Annotated[PresetOption, typer.Option("--preset", help="cpu, paper or tiny (tests).")] = PresetOption.cpu,
    labeled_sequences: Annotated[list[str] | None, typer.Option("--labeled-sequences")] = None,
    unlabeled_sequences: Annotated[list[str] | None, typer.Option("--unlabeled-sequences")] = None,
    pretrained: Annotated[
        str | None, typer.Option("--pretrained", help="Registered model to start from (default: the shipped model).")
    ] = None,
    pretrain: Annotated[bool, typer.Option("--pretrain", help="Pre-train on --labeled instead.")] = False,
    to_end: Annotated[bool, typer.Option("--to-end", help="Pseudo-label each object to the last frame.")] = False,
    corrections: Annotated[
        bool, typer.Option("--corrections/--no-corrections", help="Train on --unlabeled's corrected tracks too.")
    ] = True,
    config: ConfigOption = None,
    store: StoreRootOption = DEFAULT_STORE_ROOT,
    run_id: RunIdOption = None,
) -> None:
    """SEMIM: pre-train on --labeled, pseudo-label --unlabeled, train a new model on both (and on the
    tracks of --unlabeled that review corrected)."""
    from flows.pretrained import default_model
    from flows.semim import semim  # imported here: Prefect and the flows load in seconds

    try:
        if pretrain and pretrained is not None:
            raise InputError(None, "give --pretrained MODEL or --pretrain, not both")
        # The flow pre-trains when given no model; the command starts from the shipped one.
        pretrained = None if pretrain else default_model(pretrained, None, str(store))
        result = semim(
            labeled, unlabeled, preset.value, read_overrides(config), split_names(labeled_sequences),
            split_names(unlabeled_sequences), to_end=to_end, pretrained_model=pretrained,
            corrections=corrections, run_id=run_id, store_root=str(store),
        )  # fmt: skip
    except RunConflict as error:
        raise InputError(None, str(error)) from error
    typer.echo(f"run {result.run_id}: model {result.model_id} (from {result.pretrained_model}), "
               f"pseudo labels in run {result.pseudo_run_id}")  # fmt: skip
    typer.echo(_metrics_line(result.metrics))


def auto_label_command(
    dataset: Annotated[str | None, typer.Option("--dataset", help="Stored dataset to label.")] = None,
    model: Annotated[str | None, typer.Option("--model", help="Registered model id.")] = None,
    checkpoint: Annotated[Path | None, typer.Option("--checkpoint", help="Tracker checkpoint file.")] = None,
    keyframes: Annotated[
        int | None, typer.Option("--keyframes", min=1, help="Keep every K-th labelled box and the last; fill between.")
    ] = None,
    to_end: Annotated[bool, typer.Option("--to-end", help="Follow each object to the last frame.")] = False,
    sequences: Annotated[list[str] | None, typer.Option("--sequences", help="Of --dataset (default: all).")] = None,
    init_run: Annotated[str | None, typer.Option("--init-run", help="Start from this run's tracks.")] = None,
    data: Annotated[Path | None, typer.Option("--data", help="KITTI tracking root.")] = None,
    sequence: Annotated[str | None, typer.Option("--sequence", help="Sequence of --data, e.g. 0000.")] = None,
    init: Annotated[Path | None, typer.Option("--init", help="KITTI label file of the init boxes.")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Folder for OUT/SEQ.txt.")] = None,
    adapt: Annotated[bool, typer.Option("--adapt", help="First adapt the model to the sequence (SEMIM).")] = False,
    labeled: Annotated[str | None, typer.Option("--labeled", help="--adapt: labelled dataset.")] = None,
    preset: Annotated[PresetOption, typer.Option("--preset", help="--adapt: SEMIM preset.")] = PresetOption.cpu,
    config: ConfigOption = None,
    sim_sequences: Annotated[int, typer.Option("--sim-sequences", min=1, help="--adapt: simulated sequences.")] = 3,
    sim_frames: Annotated[int, typer.Option("--sim-frames", min=2, help="--adapt: sweeps per one.")] = 60,
    seed: Annotated[int, typer.Option("--seed", help="--adapt: seed of the simulation.")] = 0,
    pretrain: Annotated[
        bool, typer.Option("--pretrain", help="--adapt: pre-train on the labelled set, not the shipped model.")
    ] = False,
    labeller: Annotated[
        LabellerOption,
        typer.Option("--labeller", help="offline: registration passes with the model's motion prior, fused and "
                     "smoothed; registration: the same with no model; online: the model frame by frame."),
    ] = LabellerOption.offline,
    select: Annotated[
        bool,
        typer.Option("--select/--no-select", help="--adapt: label with the starting model too and keep the adapted "
                     "model's labels only when they score better on the sequence alone (label-free)."),
    ] = True,
    store: StoreRootOption = DEFAULT_STORE_ROOT,
    run_id: RunIdOption = None,
) -> None:
    """Auto-label a stored dataset (--dataset) or one KITTI sequence (--data --sequence --init --out)."""
    try:
        if data is None:
            if dataset is None:
                raise InputError(None, "give --dataset NAME, or --data KITTI_ROOT --sequence SEQ --init FILE --out DIR")
            if adapt or sequence or init or out:
                raise InputError(None, "--adapt, --sequence, --init and --out go with --data, not --dataset")
            names = split_names(sequences)
            _label_dataset(
                dataset, model, checkpoint, keyframes, to_end, names, init_run, labeller.value, store, run_id
            )
        else:
            if dataset is not None or sequence is None or init is None or out is None:
                raise InputError(data, "--data needs --sequence, --init and --out (and no --dataset)")
            from flows.auto_label_kitti import auto_label_kitti

            result = auto_label_kitti(
                str(data), sequence, str(init), str(out), adapt, keyframes, to_end, model,
                None if checkpoint is None else str(checkpoint), labeled, preset.value, read_overrides(config),
                sim_sequences, sim_frames, seed, pretrain, labeller.value, select, run_id=run_id,
                store_root=str(store),
            )  # fmt: skip
            typer.echo(f"{result.path}: labels of run {result.label_run_id} (model {result.model_id}), "
                       f"dataset {result.dataset}")  # fmt: skip
            if result.selection is not None:
                typer.echo(result.selection)
            typer.echo(_metrics_line(result.metrics))
    except RunConflict as error:
        raise InputError(None, str(error)) from error


def _label_dataset(
    dataset: str, model: str | None, checkpoint: Path | None, keyframes: int | None, to_end: bool,
    sequences: list[str] | None, init_run: str | None, labeller: str, store: Path, run_id: str | None,
) -> None:  # fmt: skip
    from flows.auto_label import auto_label

    result = auto_label(
        dataset, model_id=model, checkpoint=None if checkpoint is None else str(checkpoint), sequences=sequences,
        keyframes=keyframes, to_end=to_end, init_run_id=init_run, labeller=labeller, run_id=run_id,
        store_root=str(store),
    )  # fmt: skip
    typer.echo(f"run {result.run_id}: auto-labelled {', '.join(result.sequences)} of {result.dataset}")
    typer.echo(_metrics_line(result.metrics))


def register(app: typer.Typer) -> None:
    """Add `semim` and `auto-label` to ``app``."""
    app.command("semim")(semim_command)
    app.command("auto-label")(auto_label_command)
