"""The reader fuzzing of tests/autolabel/data/test_fuzz_readers.py, for longer: --cases damaged or
generated inputs per reader and source (seeded), each either read or refused with InputError in
one line, nothing written. Prints the counts; any other outcome is listed and exits 1.

    .venv/bin/python benchmarks/bench_fuzz_readers.py [--cases 2000] [--seed 0] [--reader mcap-ros2]

Sources: "written" (the project's writers), "real" (../shared/data, when present), "generated"
(random bytes, or random lines of text for the text formats).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.autolabel.data.fuzz_targets import (  # noqa: E402 (after the path is set)
    TARGETS,
    Mutation,
    Target,
    check_reader,
    prepare_folder,
    real_seed,
    written_seed,
)

KINDS = ("truncate", "bytes", "bits", "splice")
TOKENS = ("Car", "Van", "DontCare", "P2:", "Tr_velo_cam", "R_rect", "nan", "inf", "-1", "0", "1e308", "x", "")


def random_mutation(rng: np.random.Generator) -> Mutation:
    n = int(rng.integers(1, 9))
    return Mutation(
        kind=str(rng.choice(KINDS)),
        where=tuple(float(f) for f in rng.random(n)),
        values=rng.integers(0, 256, int(rng.integers(1, 17)), dtype=np.uint8).tobytes(),
    )


def random_input(rng: np.random.Generator, text: bool) -> bytes:
    if not text:
        return rng.integers(0, 256, int(rng.integers(0, 4097)), dtype=np.uint8).tobytes()
    lines = []
    for _ in range(int(rng.integers(0, 13))):
        words = [str(rng.choice(TOKENS)) if rng.random() < 0.5 else f"{rng.normal() * 10 ** rng.integers(0, 6):g}"
                 for _ in range(int(rng.integers(0, 21)))]  # fmt: skip
        lines.append(" ".join(words))
    return "\n".join(lines).encode()


def fuzz(target: Target, source: str, cases: int, rng: np.random.Generator, folder: Path) -> tuple[Counter, list[str]]:
    """Run ``cases`` inputs of ``source`` through ``target``; -> (outcome counts, failures)."""
    path = folder / "input" / target.name
    path.parent.mkdir(parents=True, exist_ok=True)
    if source == "written":
        seed = written_seed(target.reader, folder).read_bytes()
    elif source == "real":
        real = real_seed(target.reader)
        if real is None:
            return Counter(), []
        seed = real.read_bytes()
        prepare_folder(target.reader, path.parent.parent if target.reader == "av2-annotations" else path.parent)
    counts: Counter = Counter()
    failures: list[str] = []
    for _ in range(cases):
        data = random_input(rng, target.text) if source == "generated" else random_mutation(rng).apply(seed)
        try:
            counts[check_reader(target, path, data)] += 1
        except Exception as error:  # the finding: anything but InputError
            counts["failure"] += 1
            where = f"{target.reader}/{source}: {type(error).__name__}: {error}"
            failures.append(f"{where}\n{traceback.format_exc(limit=3)}")
    return counts, failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", type=int, default=2000, help="inputs per reader and source")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reader", choices=[t.reader for t in TARGETS], action="append")
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    chosen = [t for t in TARGETS if args.reader is None or t.reader in args.reader]
    total: Counter = Counter()
    failures: list[str] = []
    print(f"{'reader':16} {'source':10} {'cases':>6} {'read':>6} {'refused':>8} {'other':>6} {'s':>7}")
    for target in chosen:
        for source in ("written", "real", "generated"):
            if target.reader == "av2-annotations" and source != "real":
                continue  # no project writer makes an AV2 log
            with tempfile.TemporaryDirectory(prefix="fuzz-") as folder:
                start = time.perf_counter()
                counts, found = fuzz(target, source, args.cases, rng, Path(folder))
                seconds = time.perf_counter() - start
            if not counts:
                print(f"{target.reader:16} {source:10} {'skipped (no real file)':>30}")
                continue
            total += counts
            failures += found
            print(f"{target.reader:16} {source:10} {sum(counts.values()):6} {counts['ok']:6} "
                  f"{counts['input-error']:8} {counts['failure']:6} {seconds:7.1f}")  # fmt: skip
    print(f"total: {sum(total.values())} cases, {total['ok']} read, {total['input-error']} refused with InputError, "
          f"{total['failure']} other outcomes")  # fmt: skip
    for failure in failures[:20]:
        print(failure, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
