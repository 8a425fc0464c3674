"""Cost of `train --rerun`: time spent inside the Rerun recorder as a share of the run, and the
wall time of the same training with and without the recording, alternated.

    .venv/bin/python benchmarks/bench_rerun.py [--actor gt] [--steps 3000] [--repeats 3]

Evaluations are frequent here (every 1000 steps, 5 episodes), so the recording's per-evaluation
work (biases, the first evaluation episode's rollout with joint transforms and attention maps)
weighs more than in a preset run; the share is an upper bound for the presets. On a shared VM the
wall-clock difference is noisy (±20 % between identical runs here); the recorder's own time is not.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from results import recorded

from tools.config import preset
from tools.trainer import build_trainer, resolve_config
from tools.viz_train import TrainingRecorder


class Timed:
    """A callback that passes every hook on to ``inner`` and adds up the seconds spent inside it."""

    HOOKS = ("start", "scalars", "evaluation", "close")

    def __init__(self, inner):
        self.inner, self.spent = inner, 0.0

    def __getattr__(self, name: str):
        if name not in self.HOOKS or not hasattr(self.inner, name):
            raise AttributeError(name)
        hook = getattr(self.inner, name)

        def timed(*args):
            t0 = time.perf_counter()
            try:
                return hook(*args)
            finally:
                self.spent += time.perf_counter() - t0

        return timed


def run(actor: str, steps: int, rerun: bool) -> tuple[float, float, int]:
    cfg = resolve_config(
        preset(
            "quick",
            actor=actor,
            device="cpu",
            total_steps=steps,
            warmup_steps=1000,
            eval_every=1000,
            eval_episodes=5,
            checkpoint_every=10**9,
        )
    )
    with tempfile.TemporaryDirectory() as d:
        timed = Timed(TrainingRecorder(Path(d), cfg))
        trainer = build_trainer(cfg, Path(d), [timed] if rerun else [])
        t0 = time.perf_counter()
        trainer.train()
        trainer.close()
        wall = time.perf_counter() - t0
        size = (Path(d) / "recording.rrd").stat().st_size if rerun else 0
    return wall, timed.spent, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--actor", default="gt")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    block = "bench_rerun"
    with recorded(block, args.record):
        plain, logged, spent, sizes = [], [], [], []
        for _ in range(args.repeats):
            plain.append(run(args.actor, args.steps, False)[0])
            wall, s, size = run(args.actor, args.steps, True)
            logged.append(wall)
            spent.append(s / wall)
            sizes.append(size)
        p, lg = statistics.median(plain), statistics.median(logged)
        print(f"\n{args.actor}, {args.steps} steps, evaluation every 1000 steps, median of {args.repeats}")
        print(f"time inside the recorder   {100 * statistics.median(spent):5.1f} % of the run")
        print(f"wall without / with --rerun {p:.1f} s / {lg:.1f} s ({100 * (lg / p - 1):+.1f} %)")
        print(f"recording size             {statistics.median(sizes) / 1e6:5.1f} MB")


if __name__ == "__main__":
    main()
