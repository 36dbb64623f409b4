"""Learning curve of the trackers: accuracy against training samples seen, on held-out sequences.

Training sequences (seed 101) and test sequences (seed 202; other streets and traffic, all four
categories) are simulated once and cached under benchmarks/out/ (git-ignored); sweeps are kept in
memory (xyz only) so that training is not bound by re-reading files. One model (``--preset``,
``--model``) is trained with its training preset's batch size and learning rate; the rate decays
by the preset's factor after each third of ``--max-samples`` (the preset's 30 epochs decayed every
10, in samples). At every budget (1k, 2k, 4k, ... samples seen) it records:

- the median one-step centre error (m) and yaw error (deg) on a fixed subset of held-out gap-1
  test pairs, the reference box being the ground-truth t-1 box (overall and per category);
- OPE Success / Precision tracking capped test tracks (``--eval-tracks`` per category, the first
  ``--eval-frames`` frames of each), and ICP's on the same tracks;
- the training loss terms (means over the samples since the previous budget).

    .venv/bin/python benchmarks/bench_learning_curve.py --preset cpu --minutes 12 --out benchmarks/out/lc/cpu

``--checkpoint CKPT`` trains nothing: it scores a trained checkpoint (for example the shipped
``autolabel/pretrained/m2track_cpu.pt``) on the same test protocol, beside ICP and zero motion, and
writes ``checkpoint.json``: the figures the issue's target is stated in.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from autolabel.baselines import IcpTracker
from autolabel.data.kitti import list_kitti_sequences, read_kitti_sequence
from autolabel.data.types import CATEGORIES, Frame, LabelledSequence, Sequence, Track
from autolabel.geometry_torch import wrap_angle
from autolabel.metrics import OPEReport
from autolabel.model.build import build_criterion, build_model
from autolabel.model.config import PRESETS, model_preset
from autolabel.network_tracker import NetworkTracker
from autolabel.search_region import SearchRegionConfig
from autolabel.sim.simulate import simulate_dataset
from autolabel.tracking import TrackingConfig
from autolabel.train.checkpoint import TrainingData, load_checkpoint, save_checkpoint
from autolabel.train.config import TrainConfig, train_preset
from autolabel.train.dataset import PairCollator, PairDataset, collate_pairs
from autolabel.train.engine import evaluate_tracker, train_one_epoch
from autolabel.train.objective import SupervisedObjective
from autolabel.train.pairs import PairConfig, build_pair_specs
from autolabel.train.precision import autocast_dtype

TRAIN_SEED, TEST_SEED = 101, 202


class MemoryFrames:
    """A FrameSource that reads each sweep once and keeps its (N, 3) xyz in memory.

    The xyz arrays are also saved as .npy under ``folder``: the KITTI reader's ~0.1 s per sweep
    made every run start minutes late; a .npy loads in milliseconds.
    """

    def __init__(self, frames: object, folder: Path) -> None:
        self.frames = frames
        self.folder = folder
        self.cache: dict[int, Frame] = {}

    def __len__(self) -> int:
        return len(self.frames)  # type: ignore[arg-type]

    def __getitem__(self, index: int) -> Frame:
        if index not in self.cache:
            path = self.folder / f"{index:06d}.npy"
            if path.is_file():
                self.cache[index] = Frame(index, np.load(path), 0.1 * index)
            else:
                frame = self.frames[index]  # type: ignore[index]
                points = np.ascontiguousarray(frame.points[:, :3])
                self.folder.mkdir(parents=True, exist_ok=True)
                np.save(path, points)
                self.cache[index] = Frame(frame.index, points, frame.timestamp, frame.pose, frame.missing)
        return self.cache[index]


def simulated(root: Path, sequences: int, frames: int, seed: int) -> list[LabelledSequence]:
    """Simulate once (cached between runs), then read through the KITTI reader into memory."""
    if not (root / "label_02").is_dir() or len(list_kitti_sequences(root)) < sequences:
        simulate_dataset(root, sequences, frames, seed)
    out = []
    for name in list_kitti_sequences(root)[:sequences]:
        labelled = read_kitti_sequence(root, name)
        frames = MemoryFrames(labelled.sequence.frames, root / "xyz" / name)
        out.append(LabelledSequence(Sequence(name, frames), labelled.tracks))
    return out


def capped_tracks(sequences: list[LabelledSequence], per_category: int, frames: int) -> list[LabelledSequence]:
    """The first ``per_category`` tracks of each category (>= 10 frames), cut to ``frames`` frames."""
    taken: dict[str, int] = {}
    out = []
    for labelled in sequences:
        kept = []
        for t in labelled.tracks:
            if len(t) < 10 or taken.get(t.category, 0) >= per_category:
                continue
            taken[t.category] = taken.get(t.category, 0) + 1
            kept.append(Track(t.track_id, t.category, t.frames[:frames], t.boxes[:frames]))
        out.append(LabelledSequence(labelled.sequence, tuple(kept)))
    return [labelled for labelled in out if labelled.tracks]


def one_step_batches(sequences: list[LabelledSequence], search: SearchRegionConfig, n: int, seed: int):
    """A fixed subset of ``n`` un-augmented gap-1 test pairs, batched: [(inputs, targets, categories)]."""
    specs = build_pair_specs(sequences, PairConfig(max_gap=1))
    pick = np.random.default_rng(seed).choice(len(specs), size=min(n, len(specs)), replace=False)
    dataset = PairDataset(sequences, [specs[i] for i in sorted(pick)], None, search, seed)
    batches = []
    for start in range(0, len(dataset), 250):
        samples = [dataset[i] for i in range(start, min(start + 250, len(dataset)))]
        cats = [sequences[s.sequence_index].tracks[s.track_index].category for s in dataset.specs[start:start + 250]]
        batches.append((*collate_pairs(samples, search), cats))
    return batches


@torch.no_grad()
def one_step_errors(model: torch.nn.Module, batches: list, batch_stats: bool = False) -> dict[str, dict[str, float]]:
    """Median centre error (m, 3D) and |yaw error| (deg) of the final box; per category and "all".

    batch_stats: run BatchNorm on each batch's own statistics (train mode, running stats kept).
    """
    state = {k: v.clone() for k, v in model.state_dict().items()} if batch_stats else None
    model.train(batch_stats)
    centre, yaw, cats = [], [], []
    for inputs, targets, categories in batches:
        pose = model(inputs).box.float()
        centre.append(torch.linalg.vector_norm(pose[:, :3] - targets.cur_pose[:, :3], dim=1))
        yaw.append(wrap_angle(pose[:, 3] - targets.cur_pose[:, 3]).abs().rad2deg())
        cats += categories
    if state is not None:
        model.load_state_dict(state)
    model.eval()
    centre_all, yaw_all, cat_array = torch.cat(centre).numpy(), torch.cat(yaw).numpy(), np.array(cats)
    out = {"all": {"centre_m": float(np.median(centre_all)), "yaw_deg": float(np.median(yaw_all)), "n": len(cats)}}
    for c in sorted(set(cats)):
        keep = cat_array == c
        out[c] = {"centre_m": float(np.median(centre_all[keep])), "yaw_deg": float(np.median(yaw_all[keep])),
                  "n": int(keep.sum())}  # fmt: skip
    return out


def ope(report: OPEReport) -> dict[str, float]:
    return {"success": report.mean.success, "precision": report.mean.precision, "frames": report.mean.frames}


def infinite_batches(dataset: PairDataset, config: TrainConfig, search: SearchRegionConfig):
    """Shuffled batches epoch after epoch (the augmentation reseeded per epoch), in this process."""
    collate, epoch = PairCollator(search), 0
    while True:
        epoch += 1
        dataset.set_epoch(epoch)
        order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(config.seed + epoch))
        for start in range(0, len(order) - config.batch_size + 1, config.batch_size):
            yield collate([dataset[int(i)] for i in order[start:start + config.batch_size]])


def budgets(max_samples: int, first: int) -> list[int]:
    out, b = [], first
    while b < max_samples:
        out.append(b)
        b *= 2
    return [*out, max_samples]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/lc/run"))
    parser.add_argument("--data", type=Path, default=Path("benchmarks/out/lc"), help="simulated data cache")
    parser.add_argument("--preset", default="cpu", choices=PRESETS)
    parser.add_argument("--model", default="m2track", choices=["m2track", "mvanilla"])
    parser.add_argument("--max-samples", type=int, default=64_000)
    parser.add_argument("--first-budget", type=int, default=1000)
    parser.add_argument("--minutes", type=float, default=15.0, help="wall-time cap of training (evaluations excluded)")
    parser.add_argument("--train-sequences", type=int, default=8)
    parser.add_argument("--test-sequences", type=int, default=3)
    parser.add_argument("--eval-pairs", type=int, default=1500)
    parser.add_argument("--eval-tracks", type=int, default=6, help="test tracks per category")
    parser.add_argument("--eval-frames", type=int, default=40)
    parser.add_argument("--overfit", action="store_true",
                        help="train and test on the first --eval-frames frames of the first test sequence")
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument("--amp", choices=["auto", "on", "off"], default="auto",
                        help="bf16 autocast on CPU (auto: the preset's cpu_bf16)")
    parser.add_argument("--no-ego-augment", action="store_true", help="turn the ego-motion augmentation off")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--checkpoint", type=Path, default=None, help="score this trained checkpoint; train nothing")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)

    test_set = simulated(args.data / "test", args.test_sequences, 60, TEST_SEED)
    if args.checkpoint is not None:
        score_checkpoint(args, test_set)
        return
    if args.overfit:  # the pipeline check: train and evaluate on the first frames of one test sequence
        test_set = capped_tracks(test_set[:1], 1000, args.eval_frames)
    train_set = test_set if args.overfit else simulated(args.data / "train", args.train_sequences, 80, TRAIN_SEED)
    model_config = model_preset(args.preset, args.model)
    config = train_preset(args.preset)
    bf16 = config.cpu_bf16 if args.amp == "auto" else args.amp == "on"
    config = replace(config, seed=args.seed, threads=args.threads, lr=args.lr or config.lr, cpu_bf16=bf16)
    if args.no_ego_augment:
        config = replace(config, augment=replace(config.augment, ego_probability=0.0))
    n = model_config.points_per_frame
    search = replace(config.search, n_prev=n, n_cur=n)
    started = time.perf_counter()
    specs = build_pair_specs(train_set, config.pairs)
    dataset = PairDataset(train_set, specs, config.augment, search, config.seed, config.pairs.min_prev_points)
    eval_set = capped_tracks(test_set, args.eval_tracks, args.eval_frames)
    step_batches = one_step_batches(test_set, search, args.eval_pairs, seed=1)
    print(f"{len(specs)} training pairs, data ready in {time.perf_counter() - started:.0f} s", flush=True)
    single = TrackingConfig(ensemble_frames=2)
    icp_started = time.perf_counter()
    icp = ope(evaluate_tracker(IcpTracker(), eval_set, tracking_config=single))
    print(f"ICP on the eval tracks: {icp} ({time.perf_counter() - icp_started:.0f} s)", flush=True)

    torch.manual_seed(config.seed)
    model, criterion = build_model(model_config), build_criterion(model_config)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    device = torch.device("cpu")
    amp_dtype = autocast_dtype(config, device)
    scaler = torch.amp.GradScaler("cpu", enabled=False)
    batches = infinite_batches(dataset, config, search)
    decay_every = args.max_samples / 3
    rows: list[dict] = []
    seen, train_seconds = 0, 0.0
    for budget in budgets(args.max_samples, args.first_budget):
        losses: dict[str, float] = {}
        chunk_samples = 0
        while seen < budget and train_seconds < args.minutes * 60:
            lr = config.lr * config.lr_decay_rate ** math.floor(seen / decay_every)
            for group in optimizer.param_groups:
                group["lr"] = lr
            next_decay = (math.floor(seen / decay_every) + 1) * decay_every
            # At most 40 steps per call, so that --minutes is checked every ~20 s.
            steps = min(40, max(1, math.ceil((min(budget, next_decay) - seen) / config.batch_size)))
            tick = time.perf_counter()
            stats = train_one_epoch(model, SupervisedObjective(criterion), batches, optimizer, device, scaler, 0, False,
                                    amp_dtype=amp_dtype, max_steps=steps)  # fmt: skip
            train_seconds += time.perf_counter() - tick
            for name, value in stats.losses.items():
                losses[name] = losses.get(name, 0.0) + value * stats.samples
            seen += stats.samples
            chunk_samples += stats.samples
        if chunk_samples == 0:
            break
        tick = time.perf_counter()
        errors = one_step_errors(model, step_batches)
        report = evaluate_tracker(NetworkTracker(model, search), eval_set, tracking_config=single)
        row = {"samples": seen, "train_minutes": train_seconds / 60, "lr": lr, "one_step": errors,
               "tracking": ope(report), "losses": {k: v / chunk_samples for k, v in losses.items()},
               "eval_seconds": time.perf_counter() - tick}  # fmt: skip
        rows.append(row)
        print(f"{seen:7d} samples {train_seconds / 60:5.1f} min: centre {errors['all']['centre_m']:.3f} m, "
              f"yaw {errors['all']['yaw_deg']:.1f} deg, success {row['tracking']['success']:.1f} / "
              f"precision {row['tracking']['precision']:.1f}, loss {row['losses']['loss']:.3f} "
              f"(eval {row['eval_seconds']:.0f} s)", flush=True)  # fmt: skip
    bn = {"eval_mode": one_step_errors(model, step_batches)["all"],
          "batch_stats": one_step_errors(model, step_batches, batch_stats=True)["all"]}  # fmt: skip
    summary = {"settings": {k: str(v) for k, v in vars(args).items()}, "seeds": {"train": TRAIN_SEED, "test": TEST_SEED,
               "model": config.seed, "one_step_subset": 1}, "amp_dtype": str(amp_dtype), "icp": icp,
               "zero_motion_centre_m": zero_motion(step_batches), "batchnorm_check": bn, "curve": rows}  # fmt: skip
    (args.out / "curve.json").write_text(json.dumps(summary, indent=2))
    plot(rows, icp, args.out / "curve.png", f"{args.model} {args.preset}")
    print(table(rows, icp))
    # Self-describing (autolabel.train.checkpoint): --checkpoint here, bench_offline_labeller and the CLI load it.
    names = tuple(s.sequence.name for s in train_set)
    data = TrainingData(names, CATEGORIES, (), f"simulate_dataset seed {TRAIN_SEED}")
    last = {"centre_m": rows[-1]["one_step"]["all"]["centre_m"], **rows[-1]["tracking"]} if rows else {}
    save_checkpoint(args.out / "model.pt", model, model_config, config, epoch=0, data=data, metrics=last)


def score_checkpoint(args: argparse.Namespace, test_set: list[LabelledSequence]) -> None:
    """One row of the curve for a trained checkpoint: one-step errors and OPE, ICP and zero motion beside."""
    loaded = load_checkpoint(args.checkpoint)
    search = loaded.search_config
    eval_set = capped_tracks(test_set, args.eval_tracks, args.eval_frames)
    step_batches = one_step_batches(test_set, search, args.eval_pairs, seed=1)
    single = TrackingConfig(ensemble_frames=2)
    icp = ope(evaluate_tracker(IcpTracker(), eval_set, tracking_config=single))
    errors = one_step_errors(loaded.model, step_batches)
    tracking = ope(evaluate_tracker(NetworkTracker(loaded.model, search), eval_set, tracking_config=single))
    summary = {"checkpoint": str(args.checkpoint), "model_id_sha256": loaded.meta.data.fingerprint,
               "seeds": {"test": TEST_SEED, "one_step_subset": 1}, "icp": icp,
               "zero_motion_centre_m": zero_motion(step_batches), "one_step": errors, "tracking": tracking,
               "success_over_icp": tracking["success"] - icp["success"]}  # fmt: skip
    (args.out / "checkpoint.json").write_text(json.dumps(summary, indent=2))
    per_category = ", ".join(f"{c} {e['centre_m']:.3f}" for c, e in errors.items() if c != "all")
    print(f"{args.checkpoint}: one-step centre {errors['all']['centre_m']:.3f} m ({per_category}), "
          f"yaw {errors['all']['yaw_deg']:.2f} deg; Success / Precision {tracking['success']:.1f} / "
          f"{tracking['precision']:.1f}; ICP {icp['success']:.1f} / {icp['precision']:.1f} "
          f"(+{summary['success_over_icp']:.1f}); zero motion {summary['zero_motion_centre_m']:.3f} m")


def zero_motion(batches: list) -> float:
    """Median centre error (m) of predicting no motion: what the network must beat."""
    return float(torch.cat([torch.linalg.vector_norm(t.cur_pose[:, :3], dim=1) for _, t, _ in batches]).median())


def table(rows: list[dict], icp: dict[str, float]) -> str:
    lines = ["samples  centre_m  yaw_deg  success  precision  loss", "-" * 52]
    for r in rows:
        step, ope_row = r["one_step"]["all"], r["tracking"]
        lines.append(f"{r['samples']:7d}  {step['centre_m']:8.3f}  {step['yaw_deg']:7.2f}  {ope_row['success']:7.1f}  "
                     f"{ope_row['precision']:9.1f}  {r['losses']['loss']:.3f}")  # fmt: skip
    lines.append(f"ICP on the same tracks: success {icp['success']:.1f} / precision {icp['precision']:.1f}")
    return "\n".join(lines)


def plot(rows: list[dict], icp: dict[str, float], path: Path, title: str) -> None:
    """Centre error, Success / Precision and the loss terms against samples seen (log x)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(15, 4.5))
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, 3)
    x = [r["samples"] for r in rows]
    for cat in sorted({c for r in rows for c in r["one_step"]}):
        axes[0].plot(x, [r["one_step"].get(cat, {}).get("centre_m", np.nan) for r in rows], marker="o", label=cat)
    axes[0].set(xscale="log", yscale="log", xlabel="samples seen", ylabel="median one-step centre error (m)")
    axes[1].plot(x, [r["tracking"]["success"] for r in rows], marker="o", label="Success")
    axes[1].plot(x, [r["tracking"]["precision"] for r in rows], marker="o", label="Precision")
    axes[1].axhline(icp["success"], ls="--", c="C0", label="ICP Success")
    axes[1].axhline(icp["precision"], ls="--", c="C1", label="ICP Precision")
    axes[1].set(xscale="log", xlabel="samples seen", ylabel="OPE")
    for name in sorted(rows[0]["losses"]) if rows else []:
        axes[2].plot(x, [r["losses"][name] for r in rows], marker=".", label=name)
    axes[2].set(xscale="log", yscale="log", xlabel="samples seen", ylabel="training loss")
    for ax in axes:
        ax.legend(fontsize=7)
    figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=90)


if __name__ == "__main__":
    main()
