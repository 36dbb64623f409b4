"""Which labeller labels the long-track domain-shift targets best, before any adaptation.

The targets of ``bench_domain_shift.py`` (154-frame sequences of a 32-beam and a 128-beam simulated
sensor, traffic seed 1000 + seed; only each object's first box given) labelled by the shipped
model, each object from its first box to the sequence's end, three ways, and scored against the
hidden truth (OPE Success / Precision per category, every truth box of each track):

- M²-Track: the network's frame-by-frame tracking (``SemimConfig.tracking``: what SEMIM's
  ``pseudo_labeller="forward"`` makes);
- offline (no model): the offline labeller's registration passes with the constant-velocity and
  stop priors only;
- offline + M²-Track: the offline labeller with the network as a third prior, the product's
  labeller (``auto-label``'s labels, and ``--adapt``'s pseudo labels and starting labels).

No adaptation runs, so a target takes minutes rather than the half hour of an ``--adapt`` run::

    .venv/bin/python benchmarks/bench_domain_shift_labellers.py [--seeds 3] [--sensors 32-beam 128-beam]

Targets are simulated under OUT/targets once (the same folders ``bench_domain_shift.py`` uses);
writes OUT/labellers.json and OUT/labellers.md.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from bench_domain_shift import TARGET_SENSORS, hidden_truth, score, summary_of, write_target

from autolabel.atomic_file import write_atomic
from autolabel.data.kitti import read_calib, read_labels
from autolabel.data.types import Track
from autolabel.metrics import OPEReport, aggregate, format_comparison
from autolabel.network_tracker import NetworkTracker
from autolabel.pretrained import shipped_checkpoint
from autolabel.refine.offline_labeller import label_offline
from autolabel.semi.config import semim_preset
from autolabel.tracking import TrackRequest, request_from_first_box, track
from autolabel.train.checkpoint import load_checkpoint

Labeller = Callable[[list[TrackRequest]], list[Track]]


def labellers(network: NetworkTracker, preset: str) -> dict[str, Labeller]:
    tracking = semim_preset(preset).tracking
    return {
        "M²-Track": lambda requests: track(requests, network, tracking, progress=False),
        "offline (no model)": lambda requests: label_offline(requests, None, progress=False),
        "offline + M²-Track": lambda requests: label_offline(requests, network, progress=False),
    }


def label_target(root: Path, sequence: str, network: NetworkTracker, args: argparse.Namespace) -> dict:
    """One target: each labeller's report against the hidden truth and its wall time (s)."""
    truth = hidden_truth(root, sequence)
    first = read_labels(root / f"first_{sequence}.txt", read_calib(root / "calib" / f"{sequence}.txt"))
    requests = [request_from_first_box(truth.sequence, t, to_end=True) for t in first if t.category in args.categories]
    reports: dict[str, OPEReport] = {}
    seconds: dict[str, float] = {}
    for name, labeller in labellers(network, args.preset).items():
        started = time.perf_counter()
        predicted = labeller(requests)
        seconds[name] = time.perf_counter() - started
        reports[name] = score(truth, predicted, args.categories, f"{root.name}/{sequence}")
        print(f"  {root.name} {sequence}: {name} {reports[name].mean.success:.1f} Success, {seconds[name]:.0f} s",
              flush=True)  # fmt: skip
    return {"reports": reports, "seconds": seconds, "tracks": len(requests)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/domain_shift"))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--sequences", type=int, default=1, help="target sequences per seed and sensor")
    parser.add_argument("--frames", type=int, default=154, help="sweeps per target sequence")
    parser.add_argument("--sensors", nargs="+", default=list(TARGET_SENSORS), choices=list(TARGET_SENSORS))
    parser.add_argument("--preset", default="cpu", help="the SEMIM preset whose tracking loop M²-Track runs")
    parser.add_argument("--categories", nargs="+", default=["Car", "Van", "Pedestrian", "Cyclist"])
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    loaded = load_checkpoint(shipped_checkpoint())
    network = NetworkTracker(loaded.model, loaded.search_config)
    rows = []
    for sensor in args.sensors:
        for seed in range(args.seeds):
            root = args.out / "targets" / f"{sensor}-s{seed}-{args.sequences}x{args.frames}"
            for sequence in write_target(root, TARGET_SENSORS[sensor], args.sequences, args.frames, 1000 + seed):
                rows.append({"sensor": sensor, "seed": seed, "sequence": sequence,
                             **label_target(root, sequence, network, args)})  # fmt: skip
    names = list(rows[0]["reports"])
    lines = ["| target | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 1)]
    for row in rows:
        cells = [f"{row['reports'][n].mean.success:.1f} / {row['reports'][n].mean.precision:.1f}" for n in names]
        lines.append(f"| {row['sensor']} seed {row['seed']} {row['sequence']} ({row['tracks']} tracks) | "
                     + " | ".join(cells) + " |")  # fmt: skip
    pooled = {n: aggregate([t for row in rows for t in row["reports"][n].tracks]) for n in names}
    gaps = [row["reports"]["M²-Track"].mean.success - row["reports"]["offline + M²-Track"].mean.success for row in rows]
    summary = (
        "Success / Precision per target (each object from its first box to the end)\n\n" + "\n".join(lines)
        + f"\n\npooled over {len(rows)} targets\n{format_comparison(pooled)}\n\n"
        + f"M²-Track - offline + M²-Track Success: mean {np.mean(gaps):+.1f}, "
        + f"range {min(gaps):+.1f} to {max(gaps):+.1f}"
    )  # fmt: skip
    print(summary)
    record = {
        "settings": {k: str(v) for k, v in vars(args).items()},
        "targets": [{"sensor": r["sensor"], "seed": r["seed"], "sequence": r["sequence"], "tracks": r["tracks"],
                     "seconds": r["seconds"], "reports": {n: summary_of(rep) for n, rep in r["reports"].items()}}
                    for r in rows],
        "pooled": {n: summary_of(rep) for n, rep in pooled.items()},
    }  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    write_atomic(args.out / "labellers.json", json.dumps(record, indent=2))
    write_atomic(args.out / "labellers.md", summary + "\n")


if __name__ == "__main__":
    main()
