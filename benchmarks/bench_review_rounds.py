"""Review rounds close the loop: auto-label, correct the worst-ranked frames, run SEMIM again.

On simulated data with hidden ground truth (Cars):

1. round 1: the ``semim`` flow in offline mode (cpu preset, short stages as in ``autolabel
   demo``): pre-train on the labelled set, pseudo-label the unlabelled set from each object's
   first box, fine-tune on both, label the unlabelled set (run r1.label);
2. review: the store's review queue (storage.review_queue, what the review page lists) over
   r1.label, worst confidence first; the worst ``--review-share`` of its labelled frames are
   "corrected" from the hidden truth: the box the queue names is set to the true box, and each
   touched track is saved through storage.corrections.write_correction as the page's save does
   (the corrected boxes reviewed, the others keeping their scores);
3. round 2: SEMIM again from round 1's model, the corrections in place of their objects' pseudo tracks
   (run r2), and a control with the same steps that leaves them out (run r2-control).

Each label run is scored against the hidden truth by the ``evaluate`` flow (OPE Success /
Precision of the stored tracks) and by mean IoU. The review's own figures say whether the queue
found the mistakes: the mean IoU of the boxes it named before correction, against all boxes.

    .venv/bin/python benchmarks/bench_review_rounds.py [--out benchmarks/out/review] [--seed 0]

Writes OUT/review_rounds.json and prints the table. The simulated sets are fixed (seeds 11, 12);
``--seed`` seeds the training.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from autolabel.data.types import Track
from autolabel.iou import iou_3d
from autolabel.sim.simulate import simulate_dataset
from storage.connection import connect
from storage.corrections import write_correction
from storage.ingest import ingest_kitti
from storage.layout import Store, open_store, run_unit
from storage.review_queue import review_queue
from storage.tracks import read_tracks

LABELLED, UNLABELLED, CATEGORY = "rr-labelled", "rr-unlabelled", "Car"


def semim_overrides(args: argparse.Namespace, fine_tune: bool) -> dict[str, object]:
    """The demo's short cpu stages; round 2 fine-tunes round 1's model rather than starting over."""
    return {
        "mode": "offline",
        "categories": [CATEGORY],
        "mixed_init": "parent",
        "pretrain_epochs": args.epochs,
        "mixed_epochs": args.epochs,
        "train": {"max_steps_per_epoch": args.steps_per_epoch, "lr_decay_epochs": max(1, args.epochs * 2 // 3),
                  "seed": args.seed, **({"lr": args.fine_tune_lr} if fine_tune else {})},
    }  # fmt: skip


def simulated_store(out: Path, args: argparse.Namespace) -> Store:
    """A fresh store holding the labelled and the unlabelled simulated sets (both with their truth)."""
    shutil.rmtree(out / "store", ignore_errors=True)
    store = open_store(out / "store")
    for dataset, sequences, seed in ((LABELLED, args.labelled, 11), (UNLABELLED, args.unlabelled, 12)):
        folder = out / "kitti" / dataset
        if not folder.is_dir():
            simulate_dataset(folder, sequences, args.frames, seed)
        ingest_kitti(store, folder, dataset, progress=False)
    return store


def truth_by_track(store: Store, sequence: str) -> dict[int, Track]:
    return {t.track_id: t for t in read_tracks(connect(store), UNLABELLED, sequence, source="ground_truth")}


def label_quality(store: Store, run_id: str, sequences: list[str]) -> dict[str, float]:
    """Mean IoU of run ``run_id``'s Car boxes with the truth, and the share above 0.5."""
    ious = []
    for sequence in sequences:
        truth = truth_by_track(store, sequence)
        for label in read_tracks(connect(store), UNLABELLED, sequence, run_id=run_id):
            gt = truth.get(label.track_id)
            if gt is None or gt.category != CATEGORY:
                continue
            common, at_label, at_truth = np.intersect1d(label.frames, gt.frames, return_indices=True)
            if len(common):
                ious.append(iou_3d(label.boxes[at_label], gt.boxes[at_truth]))
    values = np.concatenate(ious) if ious else np.zeros(0)
    return {"mean_iou": float(values.mean()) if len(values) else math.nan,
            "share_iou_above_0.5": float((values > 0.5).mean()) if len(values) else math.nan,
            "boxes": float(len(values))}  # fmt: skip


def review_worst_frames(store: Store, run_id: str, sequences: list[str], share: float) -> dict[str, float]:
    """Correct the queue's worst ``share`` of run ``run_id``'s frames from the truth; -> what it did."""
    conn = connect(store)
    # Each sequence's labels and truth, read once (not once per queued frame and edited track).
    labels = {s: {t.track_id: t for t in read_tracks(conn, UNLABELLED, s, run_id=run_id)} for s in sequences}
    truth = {s: truth_by_track(store, s) for s in sequences}
    frames = {(s, int(f)) for s in sequences for t in labels[s].values() for f in t.frames}
    queue = review_queue(conn, math.ceil(share * len(frames)), dataset=UNLABELLED, category=CATEGORY, run_id=run_id,
                         store=store)  # fmt: skip
    edits: dict[tuple[str, int], dict[int, np.ndarray]] = defaultdict(dict)
    before = []
    for item in queue:
        gt = truth[item.sequence].get(item.lowest_track_id)
        if gt is None or item.frame not in gt.frames:
            continue  # the object is not there in the truth: a person would delete the box (not done here)
        edits[(item.sequence, item.lowest_track_id)][item.frame] = gt.boxes[np.searchsorted(gt.frames, item.frame)]
    for (sequence, track_id), boxes in edits.items():
        original = labels[sequence][track_id]
        corrected, reviewed = original.boxes.copy(), np.zeros(len(original), dtype=bool)
        for frame, box in boxes.items():
            at = int(np.searchsorted(original.frames, frame))
            before.append(float(iou_3d(original.boxes[at], box)))
            corrected[at], reviewed[at] = box, True
        # As the page saves: the corrected boxes are reviewed, the rest keep their scores.
        write_correction(store, UNLABELLED, sequence, original, run_unit(run_id), original.frames, corrected,
                         reviewer="bench_review_rounds (hidden truth)", reviewed=reviewed)  # fmt: skip
    return {"queued_frames": float(len(queue)), "labelled_frames": float(len(frames)),
            "corrected_boxes": float(len(before)), "corrected_tracks": float(len(edits)),
            "iou_before_correction": float(np.mean(before)) if before else math.nan}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/review"))
    parser.add_argument("--labelled", type=int, default=2, help="labelled simulated sequences")
    parser.add_argument("--unlabelled", type=int, default=3, help="unlabelled simulated sequences")
    parser.add_argument("--frames", type=int, default=50)
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--steps-per-epoch", type=int, default=50)
    parser.add_argument("--fine-tune-lr", type=float, default=1e-3, help="round 2's learning rate")
    parser.add_argument("--review-share", type=float, default=0.05, help="share of frames corrected")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    from flows.evaluate import evaluate  # Prefect loads here, not at --help
    from flows.semim import semim

    started = time.perf_counter()
    store = simulated_store(args.out, args)
    root = str(store.root)
    sequences = [f"{i:04d}" for i in range(args.unlabelled)]
    rows: dict[str, dict[str, float]] = {}

    def score(name: str, label_run: str) -> None:
        ope = evaluate(UNLABELLED, predictions_run_id=label_run, category=CATEGORY, run_id=f"eval-{label_run}",
                       store_root=root).metrics  # fmt: skip
        rows[name] = {"success": ope["success"], "precision": ope["precision"],
                      **label_quality(store, label_run, sequences), "minutes": (time.perf_counter() - started) / 60}

    first = semim(LABELLED, UNLABELLED, "cpu", semim_overrides(args, False), run_id="r1", store_root=root)
    score("round 1", "r1.label")
    review = review_worst_frames(store, "r1.label", sequences, args.review_share)
    for name, corrections in (("round 2 (with corrections)", True), ("round 2 control (without)", False)):
        run_id = "r2" if corrections else "r2-control"
        semim(LABELLED, UNLABELLED, "cpu", semim_overrides(args, True), pretrained_model=first.model_id,
              corrections=corrections, run_id=run_id, store_root=root)  # fmt: skip
        score(name, f"{run_id}.label")
    print(f"review of r1.label: {review}")
    print(f"{'labels':<28}{'Success':>9}{'Precision':>11}{'mean IoU':>10}{'IoU>0.5':>9}")
    for name, row in rows.items():
        print(f"{name:<28}{row['success']:>9.1f}{row['precision']:>11.1f}{row['mean_iou']:>10.3f}"
              f"{row['share_iou_above_0.5']:>9.3f}")  # fmt: skip
    result = {"settings": {k: str(v) for k, v in vars(args).items()}, "review": review, "rows": rows,
              "minutes": (time.perf_counter() - started) / 60}  # fmt: skip
    (args.out / "review_rounds.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out / 'review_rounds.json'} in {result['minutes']:.1f} min")


if __name__ == "__main__":
    main()
