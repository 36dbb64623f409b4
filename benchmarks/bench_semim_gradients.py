"""Why SEMIM's parts help or not at CPU budgets: the gradient each term of L_semi adds to a step,
set against the direction the hidden truth asks for, and how real delete-cut-paste's pasted
objects are. Runs on the label-efficiency benchmark's data and models (bench_label_efficiency.py:
its training sequences, one ratio's pre-trained model and offline pseudo labels, the tuned recipe).

Gradients, on mixed batches drawn as the mixed stage draws them (half labelled, lambda x
confidence per pseudo pair, delete-cut-paste with p = 0.5; no augmentation, so that a pseudo pair
and its truth twin hold the same sweeps), for each checkpoint given:

- g_labelled, g_pseudo, g_dcp: L_forward over the labelled pairs, the pseudo pairs left as they
  are, and the delete-cut-paste pairs, each as the step's per-set means weigh it;
- g_cycle: alpha x mean L_cycle over the cycle samples;
- g_truth: the supervised loss of other pseudo pairs (twice the batch's count, none of the
  batch's) with their ground-truth boxes: the step that fits the unlabelled set's truth.

Reported per part: its gradient norm, its share of the norm of the step's sum (clipped at 1), and
its cosine with g_truth (a part that helps points the same way). BatchNorm's running statistics
are left as they are (momentum 0).

Realism, per pseudo pair's reference frame with a source object drawn as delete-cut-paste draws
it: the share of the true object's points the delete leaves behind (outside the gamma-scaled
pseudo box: a ghost beside the pasted object), the pasted object's points over the true
object's, and the change of viewing angle (the face of the object that faces the sensor).

    .venv/bin/python benchmarks/bench_semim_gradients.py --threads 1
"""

from __future__ import annotations

import argparse
import math
import pickle
import statistics
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from bench_label_efficiency import CATEGORY, labelled_count, simulated  # this folder (run as a script)

from autolabel.data.types import LabelledSequence, Track
from autolabel.geometry import points_in_box
from autolabel.model.build import build_criterion
from autolabel.model.loss import TrackingCriterion
from autolabel.search_region import SearchRegionConfig
from autolabel.semi.config import semim_preset
from autolabel.semi.delete_cut_paste import MotionAugmentConfig, seen_face_turn
from autolabel.semi.mixed_dataset import MixedCollator, MixedPairDataset
from autolabel.semi.mixed_training import mixed_pair_dataset
from autolabel.semi.motion_augment import SourcePairSampler
from autolabel.semi.semim_objective import semim_loss
from autolabel.train.checkpoint import load_checkpoint
from autolabel.train.trainer import stage_config

PARTS = ("labelled", "pseudo", "dcp", "cycle")


def truth_twins(rest: list[LabelledSequence], pseudo: list[LabelledSequence]) -> list[LabelledSequence]:
    """The unlabelled sequences' ground truth with the pseudo tracks' order (track i = pseudo track i)."""
    twins = []
    for truth, labels in zip(rest, pseudo, strict=True):
        by_id = {track.track_id: track for track in truth.tracks}
        twins.append(LabelledSequence(truth.sequence, tuple(by_id[t.track_id] for t in labels.tracks)))
    return twins


def has_truth(twins: list[LabelledSequence], dataset: MixedPairDataset) -> np.ndarray:
    """(pseudo pairs,) bool: the truth boxes the pair on both of its frames."""
    keep = []
    for spec in dataset.pseudo_pairs.specs:
        track: Track = twins[spec.sequence_index].tracks[spec.track_index]
        keep.append(track.box_at(spec.prev_frame) is not None and track.box_at(spec.cur_frame) is not None)
    return np.array(keep)


def flat_gradient(loss: torch.Tensor, parameters: list[torch.Tensor]) -> torch.Tensor:
    grads = torch.autograd.grad(loss, parameters, retain_graph=True, allow_unused=True)
    flat = [(torch.zeros_like(p) if g is None else g).reshape(-1) for g, p in zip(grads, parameters, strict=True)]
    return torch.cat(flat)


def cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(torch.nn.functional.cosine_similarity(a, b, dim=0))


def batch_gradients(network: torch.nn.Module, criterion: TrackingCriterion, mixed: MixedPairDataset,
                    truth: MixedPairDataset, indices: np.ndarray, reference: np.ndarray, alpha: float,
                    search: SearchRegionConfig) -> dict[str, torch.Tensor]:  # fmt: skip
    """The parts' gradients (flattened over the parameters) on one batch of dataset ``indices``, and
    "truth": the supervised loss's on the ground truth of other pseudo pairs (``reference``)."""
    parameters = [p for p in network.parameters() if p.requires_grad]
    collate = MixedCollator(search)
    batch = collate([mixed[i] for i in indices])
    masks = {"labelled": ~batch.unlabelled, "pseudo": batch.unlabelled & ~batch.augmented,
             "dcp": batch.unlabelled & batch.augmented}  # fmt: skip
    grads = {}
    for part, keep in masks.items():
        part_batch = replace(batch, targets=replace(batch.targets, weight=batch.targets.weight * keep))
        grads[part] = flat_gradient(semim_loss(network, criterion, part_batch, 0.0, search)["forward"], parameters)
    terms = semim_loss(network, criterion, batch, alpha, search)
    grads["cycle"] = flat_gradient(alpha * terms["cycle"], parameters) if "cycle" in terms else grads["pseudo"] * 0
    # Other pairs than the batch's, so that no part shares samples (and their noise) with the reference.
    twin = collate([truth[i] for i in reference])
    grads["truth"] = flat_gradient(semim_loss(network, criterion, twin, 0.0, search)["forward"], parameters)
    return grads


def mean_and_error(values: list[float]) -> str:
    return f"{statistics.fmean(values):+.2f} ± {statistics.stdev(values) / math.sqrt(len(values)):.2f}"


def gradient_table(rows: dict[str, list[dict[str, torch.Tensor]]]) -> str:
    lines = ["| model | part | gradient norm | share of the step's norm | cosine with g_truth |",
             "|---|---|---|---|---|"]  # fmt: skip
    for model, batches in rows.items():
        steps = [sum(b[p] for p in PARTS) for b in batches]
        for part in PARTS:
            norm = statistics.median(float(b[part].norm()) for b in batches)
            share = statistics.median(float(b[part].norm() / s.norm()) for b, s in zip(batches, steps, strict=True))
            agreement = mean_and_error([cosine(b[part], b["truth"]) for b in batches])
            lines.append(f"| {model} | {part} | {norm:.3f} | {share:.2f} | {agreement} |")
        norm = statistics.median(float(s.norm()) for s in steps)
        agreement = mean_and_error([cosine(s, b["truth"]) for s, b in zip(steps, batches, strict=True)])
        lines.append(f"| {model} | sum (the step) | {norm:.3f} | 1 | {agreement} |")
    return "\n".join(lines)


def realism(twins: list[LabelledSequence], dataset: MixedPairDataset, pairs: np.ndarray, gamma: float,
            candidates: int, rng: np.random.Generator) -> dict[str, list[float]]:  # fmt: skip
    """Per reference frame of ``pairs`` (pseudo pair indices), with a labelled source object of the
    same interval drawn as delete-cut-paste draws it (the best of ``candidates``): ghost share,
    pasted / true point count, |change of viewing angle| in degrees, and which source object it was."""
    sources = SourcePairSampler(dataset.labelled_pairs.sequences)
    out: dict[str, list[float]] = {"ghost": [], "density": [], "view": [], "source": []}
    for j in pairs:
        spec = dataset.pseudo_pairs.specs[j]
        labels = dataset.pseudo_pairs.sequences[spec.sequence_index].tracks[spec.track_index]
        pseudo_box = labels.box_at(spec.prev_frame)
        true_box = twins[spec.sequence_index].tracks[spec.track_index].box_at(spec.prev_frame)
        points = twins[spec.sequence_index].sequence.frames[spec.prev_frame].points[:, :3]
        inside = points_in_box(points, true_box)
        source = sources.sample(spec.cur_frame - spec.prev_frame, rng, category=CATEGORY, like=pseudo_box,
                                candidates=candidates)  # fmt: skip
        if inside.sum() < 5 or source is None:
            continue
        pair = sources.load(source)
        pasted = int(points_in_box(pair.points_1[:, :3], pair.box_1).sum())
        out["ghost"].append(float((inside & ~points_in_box(points, pseudo_box, scale=gamma)).sum() / inside.sum()))
        out["density"].append(pasted / float(inside.sum()))
        out["view"].append(math.degrees(seen_face_turn(pseudo_box, pair.box_1)))
        out["source"].append(source.sequence_index * 100_000 + source.track_index)
    return out


def realism_table(by_candidates: dict[int, dict[str, list[float]]]) -> str:
    rows = (
        ("ghost", "true object's points left by the delete", "{:.2f}", lambda v: v > 0.2, "leave more than 20 %"),
        ("density", "pasted points / true object's points", "{:.2f}", lambda v: (v > 2) | (v < 0.5),
         "off by more than 2x"),
        ("view", "change of viewing angle (degrees)", "{:.0f}", lambda v: v > 45, "turn more than 45 degrees"),
    )  # fmt: skip
    lines = ["| source draw | measure | median | quartiles | share |", "|---|---|---|---|---|"]
    for candidates, stats in by_candidates.items():
        draw = "uniform (the paper)" if candidates == 1 else f"best of {candidates}"
        for key, label, number, flagged, says in rows:
            values = np.array(stats[key])
            low, median, high = (number.format(q) for q in np.quantile(values, [0.25, 0.5, 0.75]))
            share = f"{np.mean(flagged(values)) * 100:.0f} % {says}"
            lines.append(f"| {draw} | {label} | {median} | {low} - {high} | {share} |")
        _, uses = np.unique(stats["source"], return_counts=True)
        lines.append(f"| {draw} | source objects pasted | {len(uses)} distinct | – | "
                     f"the most used one in {uses.max() / uses.sum() * 100:.0f} % of frames |")  # fmt: skip
    return "\n".join(lines) + f"\n\n{len(next(iter(by_candidates.values()))['ghost'])} reference frames each."


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/label_efficiency"))
    parser.add_argument("--ratio", type=float, default=0.05)
    parser.add_argument("--seed", type=int, default=0, help="the training seed whose models and pseudo labels to use")
    parser.add_argument("--models", nargs="+", default=["supervised", "semim"], help="checkpoints of the folder")
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--tuned-weight", type=float, default=1.0)
    parser.add_argument("--source-candidates", type=int, nargs="+", default=[1, 8],
                        help="delete-cut-paste's source draws of the realism table (1: the paper's)")  # fmt: skip
    parser.add_argument("--realism-only", action="store_true", help="skip the gradients")
    parser.add_argument("--results", type=Path, default=Path("benchmarks/results/semim_gradients.md"))
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)

    folder = args.out / f"seed-{args.seed}" / f"ratio-{round(args.ratio * 100):03d}"
    train_set = simulated(args.out / "train", 20, 60, seed=303)
    n_labelled = labelled_count(args.ratio, len(train_set))
    labelled, rest = train_set[:n_labelled], train_set[n_labelled:]
    tracks = pickle.loads((folder / "pseudo-offline.pkl").read_bytes())
    pseudo = [LabelledSequence(s.sequence, t) for s, t in zip(rest, tracks, strict=True)]
    twins = truth_twins(rest, pseudo)

    base = semim_preset("cpu")
    semim = replace(base, categories=(CATEGORY,), unlabelled_weight=args.tuned_weight)
    config = replace(stage_config(base.train, (CATEGORY,), base.model), use_augmentation=False, seed=args.seed)
    mixed = mixed_pair_dataset(labelled, pseudo, config, semim)
    truth = MixedPairDataset(
        labelled, twins, mixed.labelled_pairs.specs, [replace(s, weight=1.0) for s in mixed.pseudo_pairs.specs],
        None, config.search, MotionAugmentConfig(probability=0.0), seed=config.seed,
        min_ref_points=config.pairs.min_prev_points,
    )  # fmt: skip
    rng = np.random.default_rng(args.seed)
    valid = np.flatnonzero(has_truth(twins, mixed))
    half = config.batch_size // 2
    batches, references = [], []
    for _ in range(args.batches):
        drawn = rng.choice(valid, half, replace=False)
        batches.append(np.concatenate([rng.choice(mixed.n_labelled, half), mixed.n_labelled + drawn]))
        references.append(mixed.n_labelled + rng.choice(np.setdiff1d(valid, drawn), 2 * half, replace=False))
    rows = {}
    for name in [] if args.realism_only else args.models:
        loaded = load_checkpoint(folder / f"{name}.pt")
        network = loaded.model.train()
        for module in network.modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                module.momentum = 0.0  # measure without moving the running statistics
        criterion = build_criterion(loaded.model_config)
        rows[name] = [batch_gradients(network, criterion, mixed, truth, b, r, semim.cycle_weight, config.search)
                      for b, r in zip(batches, references, strict=True)]  # fmt: skip
        print(f"{name}: {len(batches)} batches", flush=True)
    frames = rng.choice(valid, 400)
    gamma = semim.motion_augment.gamma
    stats = {k: realism(twins, mixed, frames, gamma, k, np.random.default_rng(args.seed))
             for k in args.source_candidates}  # fmt: skip
    text = (
        f"Mixed batches of {config.batch_size} ({half} labelled, {half} pseudo-labelled; {args.batches} batches), "
        f"{round(args.ratio * 100)} % labelled, seed {args.seed}, lambda {args.tuned_weight} x confidence, "
        f"alpha {semim.cycle_weight}; median norm and share, mean cosine ± SE over batches\n\n"
        + (gradient_table(rows) if rows else "(gradients not measured: --realism-only)")
        + "\n\nDelete-cut-paste realism (reference frames of pseudo pairs, the truth's points)\n\n"
        + realism_table(stats)
    )  # fmt: skip
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
