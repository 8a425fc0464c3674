"""Cost of `train --rerun`: the same training with and without the recording, alternated.

    .venv/bin/python benchmarks/bench_rerun.py [--actor gt] [--steps 3000] [--repeats 2]

Evaluations are frequent here (every 1000 steps, 5 episodes), so the recording's per-evaluation
work (biases, one extra rollout with joint transforms and attention maps) weighs more than in a
real run; the figure is an upper bound for the presets.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from tools.train import main as train


def run(actor: str, steps: int, rerun: bool) -> tuple[float, int]:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        args = [
            "--actor",
            actor,
            "--device",
            "cpu",
            "--out",
            str(out),
            "--steps",
            str(steps),
            "--warmup",
            "1000",
            "--eval-every",
            "1000",
            "--eval-episodes",
            "5",
        ] + (["--rerun"] if rerun else [])
        t0 = time.perf_counter()
        assert train(args) == 0
        wall = time.perf_counter() - t0
        size = (out / "recording.rrd").stat().st_size if rerun else 0
    return wall, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--actor", default="gt")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    plain, logged, sizes = [], [], []
    for _ in range(args.repeats):
        plain.append(run(args.actor, args.steps, False)[0])
        wall, size = run(args.actor, args.steps, True)
        logged.append(wall)
        sizes.append(size)
    p, lg = statistics.median(plain), statistics.median(logged)
    print(f"\n{args.actor}, {args.steps} steps, evaluation every 1000 steps, median of {args.repeats}")
    print(f"without --rerun {p:8.1f} s\nwith --rerun    {lg:8.1f} s   overhead {100 * (lg / p - 1):+.1f} %")
    print(f"recording size  {statistics.median(sizes) / 1e6:8.1f} MB")


if __name__ == "__main__":
    main()
