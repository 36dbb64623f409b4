"""Pseudo-label quality of each SEMIM pseudo labeller on a simulated unlabelled set, against its hidden truth.

The unlabelled set is SEMIM's: simulated sequences (seed 303, the label-efficiency benchmark's
training seed) of which only each object's first box is given (``first_boxes_of``, over the
object's labelled span). Each labeller of ``SemimConfig.pseudo_labeller`` labels them, as
SEMIM's pseudo-label stage does (``autolabel.semi.pseudo_label.pseudo_label``, the cpu preset's
tracking and offline-labeller settings):

- offline: the offline labeller with the network as its motion prior (SEMIM's default);
- registration: the offline labeller without the network;
- forward: the network's own frame-by-frame tracking (the paper's pseudo labels).

Per labeller (autolabel.semi.pseudo_quality; each track's given first box left out): boxes,
mean 3D IoU, share of boxes with IoU > 0.5, mean confidence, Spearman's rho of confidence with
IoU, the confidence-weighted mean IoU, wall time; and per confidence floor of the confident
prefixes (``SemimConfig.pseudo_min_confidence``) the share of boxes kept, their mean IoU and
share above 0.5.

    .venv/bin/python benchmarks/bench_pseudo_labels.py [--checkpoint CKPT] [--sequences 2 --frames 60]

The network is the shipped checkpoint (autolabel/pretrained/m2track_cpu_wide.pt) unless --checkpoint
names another. Writes OUT/pseudo_labels.json (atomically).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from autolabel.atomic_file import write_atomic
from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import LabelledSequence
from autolabel.pretrained import shipped_checkpoint
from autolabel.semi.config import PSEUDO_LABELLERS, semim_preset
from autolabel.semi.pseudo_label import FirstBoxes, first_boxes_of, keep_categories, pseudo_label
from autolabel.semi.pseudo_quality import pseudo_label_quality, score_pseudo_boxes
from autolabel.sim.simulate import simulate_dataset
from autolabel.train.checkpoint import load_checkpoint

FLOORS: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5)


def unlabelled_set(root: Path, sequences: int, frames: int, seed: int) -> list[LabelledSequence]:
    """The simulated sequences with their ground truth (simulated once under ``root``)."""
    if not (root / "label_02").is_dir() or len(list_kitti_sequences(root)) < sequences:
        simulate_dataset(root, sequences, frames, seed=seed)
    return [read_kitti_sequence(root, name) for name in list_kitti_sequences(root)[:sequences]]


def measure(checkpoint: Path, truth: list[LabelledSequence], unlabelled: list[FirstBoxes]) -> dict[str, dict]:
    """labeller -> {"seconds", "all": quality, "floor F": quality of the prefixes kept at F}."""
    config = semim_preset("cpu")
    loaded = load_checkpoint(checkpoint)
    results: dict[str, dict] = {}
    for labeller in PSEUDO_LABELLERS:
        started = time.perf_counter()
        pseudo = pseudo_label(loaded.model, loaded.search_config, unlabelled, progress=False,
                              tracking_config=config.tracking, labeller=labeller,
                              offline_config=config.offline_labeller)  # fmt: skip
        row: dict = {"seconds": time.perf_counter() - started}
        row["all"] = pseudo_label_quality(score_pseudo_boxes(truth, pseudo))
        for floor in FLOORS:
            row[f"floor {floor}"] = pseudo_label_quality(score_pseudo_boxes(truth, pseudo, floor))
        results[labeller] = row
        print(f"  {labeller}: {row['seconds']:.1f} s", flush=True)
    return results


def table(results: dict[str, dict]) -> str:
    """Two markdown tables: quality per labeller, and what each confidence floor keeps."""
    lines = [
        "labeller | boxes | mean IoU | IoU > 0.5 | mean conf. | Spearman (conf., IoU) | conf.-weighted IoU | s",
        "---|---|---|---|---|---|---|---",
    ]
    for labeller, row in results.items():
        q = row["all"]
        cells = (f"{q['boxes']:.0f}", f"{q['mean_iou']:.3f}", f"{q['share_good']:.1%}", f"{q['mean_score']:.3f}",
                 f"{q['spearman']:.2f}", f"{q['weighted_iou']:.3f}", f"{row['seconds']:.1f}")  # fmt: skip
        lines.append(" | ".join((labeller, *cells)))
    lines += ["", "labeller | " + " | ".join(f"floor {f}: kept / IoU / > 0.5" for f in FLOORS),
              "---|" + "---|" * len(FLOORS)]  # fmt: skip
    for labeller, row in results.items():
        kept = [row[f"floor {f}"] for f in FLOORS]
        cells = (f"{c['kept_share']:.1%} / {c['kept_mean_iou']:.3f} / {c['kept_share_good']:.1%}" for c in kept)
        lines.append(" | ".join((labeller, *cells)))
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, default=None, help="the network (default: the shipped one)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/pseudo_labels"))
    parser.add_argument("--sequences", type=int, default=2)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--seed", type=int, default=303)
    parser.add_argument("--categories", nargs="+", default=["Car"])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    checkpoint = args.checkpoint or shipped_checkpoint()
    truth = unlabelled_set(args.out / f"sim-{args.seed}-{args.frames}", args.sequences, args.frames, args.seed)
    unlabelled = keep_categories([first_boxes_of(s) for s in truth], args.categories)
    print(f"{sum(len(u.tracks) for u in unlabelled)} {'/'.join(args.categories)} tracks in {len(truth)} sequences "
          f"x {args.frames} frames (seed {args.seed}); network {checkpoint}", flush=True)  # fmt: skip
    results = measure(checkpoint, truth, unlabelled)
    print(table(results))
    summary = {"checkpoint": str(checkpoint), "sequences": args.sequences, "frames": args.frames, "seed": args.seed,
               "categories": args.categories, "labellers": results}  # fmt: skip
    write_atomic(args.out / "pseudo_labels.json", json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
