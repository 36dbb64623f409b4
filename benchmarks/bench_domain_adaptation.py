"""Domain adaptation, simulated -> real: a model trained on simulated sweeps labels the real KITTI
sweeps of ../shared/data/kitti-tracking-mini before and after ``autolabel auto-label --adapt``.

1. register a model trained on simulated data only (default: the cpu M²-Track of
   benchmarks/bench_tracker_table.py) in a fresh store;
2. before: ``auto_label_kitti`` with that model labels sequence 0000 from the first box of each
   track of its real label file;
3. after: the same with ``adapt=True`` (SEMIM offline mode: the real sequence, first boxes only, is
   the unlabelled set, a simulated dataset generated for it the labelled set, starting from the
   registered model), with the `cpu` preset;
4. both label files are read back through the KITTI reader and scored against the real labels
   (OPE Success / Precision over every labelled frame, per category), and the --adapt wall time
   is reported (the bar: 60 minutes on this machine).

    .venv/bin/python benchmarks/bench_domain_adaptation.py --out benchmarks/out/domain_adaptation
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

from autolabel.data.kitti import read_kitti_sequence, read_labels
from autolabel.data.kitti_calib import read_calib
from autolabel.metrics import aggregate, evaluate_predicted_track, format_comparison, report_to_dict
from storage.layout import open_store
from storage.models import register_model

KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "kitti-tracking-mini" / "training"
SEQUENCE = "0000"


def score(predicted_file: Path, categories: list[str]):
    """OPE of the tracks in ``predicted_file`` against the real labels of SEQUENCE."""
    truth = read_kitti_sequence(KITTI, SEQUENCE)
    predicted = {t.track_id: t for t in read_labels(predicted_file, read_calib(KITTI / "calib" / f"{SEQUENCE}.txt"))}
    evaluations = [
        evaluate_predicted_track(t, predicted.get(t.track_id), SEQUENCE)
        for t in truth.tracks
        if t.category in categories and len(t) > 1
    ]
    return aggregate(evaluations)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/out/domain_adaptation"))
    parser.add_argument("--checkpoint", type=Path, default=Path("benchmarks/out/table/m2track-cpu.ckpt"),
                        help="a model trained on simulated data only")  # fmt: skip
    parser.add_argument("--config", type=Path, default=None, help="SemimConfig overrides (JSON) for --adapt")
    parser.add_argument("--categories", nargs="+", default=["Car"], help="scored (SEMIM's default trains Cars)")
    args = parser.parse_args()
    if not args.checkpoint.is_file():
        raise SystemExit(f"{args.checkpoint} missing: run benchmarks/bench_tracker_table.py first")
    if not (KITTI / "velodyne" / SEQUENCE).is_dir():
        raise SystemExit(f"real KITTI sweeps not found at {KITTI}")
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    from cli.json_config import read_json_object
    from flows.auto_label_kitti import auto_label_kitti  # Prefect loads in seconds

    shutil.rmtree(args.out / "store", ignore_errors=True)
    store = open_store(args.out / "store")
    register_model(store, "sim-source", args.checkpoint, {"trained_on": "simulated"}, datasets=["simulated"])
    init = KITTI / "label_02" / f"{SEQUENCE}.txt"
    overrides = read_json_object(args.config, "SemimConfig") if args.config else None
    common = dict(data=str(KITTI), sequence=SEQUENCE, init=str(init), model_id="sim-source",
                  store_root=str(store.root))  # fmt: skip

    before = auto_label_kitti(out=str(args.out / "before"), run_id="before", **common)
    started = time.perf_counter()
    after = auto_label_kitti(out=str(args.out / "after"), adapt=True, preset="cpu", config=overrides,
                             run_id="after", **common)  # fmt: skip
    adapt_minutes = (time.perf_counter() - started) / 60

    reports = {
        "sim-trained (before)": score(before.path, args.categories),
        "after --adapt": score(after.path, args.categories),
    }
    table = format_comparison(reports)
    print(table)
    print(f"--adapt took {adapt_minutes:.1f} min")
    summary = {
        "settings": {k: str(v) for k, v in vars(args).items()},
        "adapt_minutes": adapt_minutes,
        "adapted_model": after.model_id,
        "reports": {name: report_to_dict(r)["mean"] for name, r in reports.items()},
    }
    (args.out / "domain_adaptation.json").write_text(json.dumps(summary, indent=2))
    (args.out / "domain_adaptation.md").write_text(table + f"\n\n--adapt: {adapt_minutes:.1f} min\n")


if __name__ == "__main__":
    main()
