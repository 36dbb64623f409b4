"""`autolabel track` and `autolabel eval`: single-object tracking on KITTI and its OPE scores.

track: every track of the init label file starts from its first labelled box and is followed
over the frames its labels span (the standard single-object-tracking protocol), or to the last
frame of the sequence with --to-end (then only each track's first box is read). A track of one
box (a "first boxes" file) has no span: it is followed to the last frame, and a note says so. Output:
PRED_DIR/SEQ.txt, KITTI label_02 lines with the same track ids and a score column.

eval: Success / Precision per category and the frame-weighted mean; a ground-truth track with
no prediction counts as failed on every frame.
"""

from __future__ import annotations

import json
import sys
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import torch
import typer

from autolabel.baselines import IcpTracker, ZeroMotionTracker
from autolabel.data.kitti import KittiFrames, read_calib, read_labels, write_labels
from autolabel.data.types import CATEGORIES, Sequence, Track
from autolabel.errors import InputError
from autolabel.metrics import aggregate, evaluate_sequence, format_table, plot_curves, report_to_dict
from autolabel.tracking import Tracker, TrackingConfig, TrackRequest, request_from_first_box, track

DEFAULT_THREADS = 2
"""Torch threads unless --threads says otherwise (fastest on the 2-core machines we target)."""
CATEGORY_CHOICES = (*CATEGORIES, "all")


class Baseline(StrEnum):
    zero = "zero"
    icp = "icp"


def _category_filter(category: str) -> tuple[str, ...]:
    if category not in CATEGORY_CHOICES:
        raise InputError(
            None, f"unknown category {category!r}; expected one of {', '.join(CATEGORY_CHOICES)}"
        )
    return CATEGORIES if category == "all" else (category,)


def _kitti_paths(data: Path, sequence: str) -> tuple[Path, Path]:
    return data / "label_02" / f"{sequence}.txt", data / "calib" / f"{sequence}.txt"


def build_requests(
    sequence: Sequence, init_tracks: list[Track], categories: tuple[str, ...], to_end: bool, init_path: Path
) -> list[TrackRequest]:
    """One request per init track of ``categories``: first labelled box, over its labelled span
    (to the sequence's last frame when ``to_end``, or when the track holds one box; a note on
    stderr says how many). InputError when none is left."""
    chosen = [t for t in init_tracks if t.category in categories and len(t)]
    if not chosen:
        raise InputError(init_path, f"no boxes of category {' / '.join(categories)} to start tracks from")
    single = sum(len(t) == 1 for t in chosen)
    if single and not to_end:
        typer.echo(
            f"note: {single} of {len(chosen)} tracks of {init_path} hold one box each: they are followed to "
            f"the sequence's last frame (--to-end does so for every track)",
            err=True,
        )
    return [request_from_first_box(sequence, t, to_end) for t in chosen]


def _make_tracker(checkpoint: Path | None, baseline: Baseline | None, device: str) -> Tracker:
    if (checkpoint is None) == (baseline is None):
        raise InputError(None, "give exactly one of --checkpoint CKPT or --baseline zero|icp")
    if baseline is Baseline.zero:
        return ZeroMotionTracker()
    if baseline is Baseline.icp:
        return IcpTracker()
    # Imported here: the training package is heavy and only this path needs it.
    from autolabel.train.checkpoint import load_tracker

    return load_tracker(checkpoint, device)


def track_command(
    data: Annotated[Path, typer.Option("--data", help="KITTI tracking root (velodyne/, label_02/, calib/).")],
    sequence: Annotated[str, typer.Option("--sequence", help="Sequence name, e.g. 0000.")],
    init: Annotated[
        Path, typer.Option("--init", help="KITTI label file whose first box per track starts it.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Folder for the predictions, written as OUT/SEQ.txt.")],
    checkpoint: Annotated[
        Path | None, typer.Option("--checkpoint", help="Trained tracker checkpoint.")
    ] = None,
    baseline: Annotated[
        Baseline | None, typer.Option("--baseline", help="Model-free tracker instead.")
    ] = None,
    category: Annotated[
        str, typer.Option("--category", help="Car, Van, Pedestrian, Cyclist or all.")
    ] = "all",
    to_end: Annotated[bool, typer.Option("--to-end", help="Track to the sequence's last frame.")] = False,
    ensemble: Annotated[
        bool, typer.Option("--ensemble/--no-ensemble", help="Multi-frame ensembling.")
    ] = True,
    device: Annotated[str, typer.Option("--device", help="Torch device for a network.")] = "cpu",
    threads: Annotated[int, typer.Option("--threads", help="Torch CPU threads.")] = DEFAULT_THREADS,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Progress bar on stderr.")
    ] = True,
) -> None:
    """Track every object of the init file through one KITTI sequence."""
    categories = _category_filter(category)
    # Keep the BLAS-free hot loop on a fixed torch pool instead of one thread per core.
    torch.set_num_threads(max(1, threads))
    tracker = _make_tracker(checkpoint, baseline, device)
    velodyne = data / "velodyne" / sequence
    if not velodyne.is_dir():
        raise InputError(velodyne, "no sweeps for this sequence")
    calib = read_calib(_kitti_paths(data, sequence)[1])
    init_tracks = read_labels(init, calib)
    frames = KittiFrames(data, sequence)
    last_label = max(int(t.frames[-1]) for t in init_tracks) if init_tracks else -1
    if last_label >= len(frames):
        frames = KittiFrames(data, sequence, n_frames=last_label + 1)  # sweeps past the end read as missing
    requests = build_requests(Sequence(sequence, frames), init_tracks, categories, to_end, init)
    config = TrackingConfig(ensemble_frames=3 if ensemble else 2)
    predicted = track(requests, tracker, config, progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    write_labels(out / f"{sequence}.txt", predicted, calib)
    n_boxes = sum(len(t) for t in predicted)
    typer.echo(f"{out / f'{sequence}.txt'}: {len(predicted)} tracks, {n_boxes} boxes", err=True)


def _evaluate_sequence(data: Path, pred_dir: Path, sequence: str, categories: tuple[str, ...]) -> list:
    label_path, calib_path = _kitti_paths(data, sequence)
    calib = read_calib(calib_path)
    truth = read_labels(label_path, calib)
    pred_path = pred_dir / f"{sequence}.txt"
    predicted: list[Track] = []
    if pred_path.is_file():
        predicted = read_labels(pred_path, calib)
    else:
        typer.echo(
            f"warning: {pred_path} does not exist; every track of {sequence} counts as failed", err=True
        )
    return evaluate_sequence(sequence, truth, predicted, categories)


def eval_command(
    data: Annotated[Path, typer.Option("--data", help="KITTI tracking root holding the ground truth.")],
    pred: Annotated[Path, typer.Option("--pred", help="Folder of predicted SEQ.txt label files.")],
    sequence: Annotated[
        list[str] | None, typer.Option("--sequence", help="Sequence(s) to score; default: every PRED/*.txt.")
    ] = None,
    category: Annotated[
        str, typer.Option("--category", help="Car, Van, Pedestrian, Cyclist or all.")
    ] = "all",
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON object instead of a table.")
    ] = False,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Write the success/precision curves here (PNG).")
    ] = None,
) -> None:
    """Score predictions against the KITTI ground truth (OPE Success / Precision)."""
    categories = _category_filter(category)
    if not pred.is_dir():
        raise InputError(pred, "no such prediction folder")
    sequences = sequence or sorted(p.stem for p in pred.glob("*.txt"))
    if not sequences:
        raise InputError(pred, "no SEQ.txt prediction files to score")
    evaluations = [e for seq in sequences for e in _evaluate_sequence(data, pred, seq, categories)]
    if not evaluations:
        raise InputError(
            data / "label_02", f"no ground-truth tracks of {' / '.join(categories)} in {', '.join(sequences)}"
        )
    report = aggregate(evaluations)
    if as_json:
        sys.stdout.write(json.dumps(report_to_dict(report), indent=2) + "\n")
    else:
        typer.echo(format_table(report))
    if plot is not None:
        plot_curves(report, plot)
        typer.echo(f"curves: {plot}", err=True)


def register(app: typer.Typer) -> None:
    """Add `track` and `eval` to ``app``."""
    app.command("track")(track_command)
    app.command("eval")(eval_command)
