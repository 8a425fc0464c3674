"""Control steps per second of the PyBullet tracking env, per robot (median of several runs).

.venv/bin/python benchmarks/bench_env.py [--runs 5] [--steps 400]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from results import recorded

import robots
from envs import TrackingEnv


def bench(robot: str, runs: int, steps: int) -> tuple[float, float]:
    env = TrackingEnv(robot)
    rng = np.random.default_rng(0)
    rates = []
    for r in range(runs):
        env.reset(seed=r)
        actions = rng.uniform(-env.a_max, env.a_max, (steps, env.n))
        t0 = time.perf_counter()
        for i, a in enumerate(actions):
            *_, trunc, _ = env.step(a)
            if trunc or (i + 1) % env.cfg.episode_steps == 0:
                env.reset()
        rates.append(steps / (time.perf_counter() - t0))
    env.close()
    return statistics.median(rates), min(rates)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    block = "bench_env"
    with recorded(block, args.record):
        print(f"{'robot':<8}{'N':>3}{'median steps/s':>16}{'min steps/s':>14}{'physics steps/s':>17}")
        for name in robots.names():
            med, lo = bench(name, args.runs, args.steps)
            n = len(robots.get(name).home)
            print(f"{name:<8}{n:>3}{med:>16.0f}{lo:>14.0f}{med * 10:>17.0f}")


if __name__ == "__main__":
    main()
