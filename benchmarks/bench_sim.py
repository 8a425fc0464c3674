"""Environment steps per second: PyBullet (1 env; E envs in worker processes) vs the kinematic twin.

    .venv/bin/python benchmarks/bench_sim.py [--robot iiwa] [--repeats 5] [--device cpu]

Medians of ``repeats`` timings, all measured in this one run; the ratio column is against the
single PyBullet env measured here. The twin runs eager, then with ``compile=True`` (its compile
time is not counted: it is paid once per run).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from results import recorded

import envs
from envs import TrackingEnv
from envs.kinematic_env import KinematicTrackingVectorEnv


def rate(step, batch: int, steps: int, repeats: int, sync=lambda: None) -> float:
    step()
    out = []
    for _ in range(repeats):
        sync()
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        sync()
        out.append(batch * steps / (time.perf_counter() - t0))
    return statistics.median(out)


def pybullet_single(robot: str, repeats: int) -> float:
    env = TrackingEnv(robot)
    env.reset(seed=0)
    rng = np.random.default_rng(0)

    def step():
        *_, trunc, _ = env.step(rng.uniform(-1, 1, env.n))
        if trunc:
            env.reset()

    r = rate(step, 1, 200, repeats)
    env.close()
    return r


def pybullet_workers(robot: str, e: int, repeats: int) -> float:
    venv = gym.vector.AsyncVectorEnv([lambda: gym.make(envs.ENV_ID, robot=robot) for _ in range(e)])
    venv.reset(seed=0)
    n = venv.single_action_space.shape[0]
    rng = np.random.default_rng(0)
    r = rate(lambda: venv.step(rng.uniform(-1, 1, (e, n))), e, 100, repeats)
    venv.close()
    return r


def twin(robot: str, e: int, repeats: int, device: str, compile: bool = False) -> float:
    """200 steps per timing: one full episode of every copy, its autoresets included."""
    env = KinematicTrackingVectorEnv(robot, e, device, compile=compile)
    env.reset(seed=0)
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)
    a = torch.rand(e, env.n, device=device) * 2 - 1
    return rate(lambda: env.step(a), e, env.cfg.episode_steps, repeats, sync)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--robot", default="iiwa")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--workers", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--twin-envs", type=int, nargs="+", default=[1, 64, 1024, 4096])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile'd twin rows")
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    block = "bench_sim"
    with recorded(block, args.record):
        print(f"robot {args.robot}, torch threads {torch.get_num_threads()}, twin device {args.device}")
        print(f"{'simulator':<34}{'env steps/s':>14}{'× PyBullet':>12}")
        base = pybullet_single(args.robot, args.repeats)
        print(f"{'PyBullet, 1 env':<34}{base:>14,.0f}{1.0:>12.1f}")
        for e in args.workers:
            r = pybullet_workers(args.robot, e, args.repeats)
            print(f"{f'PyBullet, {e} envs in {e} processes':<34}{r:>14,.0f}{r / base:>12.1f}")
        for e in args.twin_envs:
            r = twin(args.robot, e, args.repeats, args.device)
            print(f"{f'kinematic twin, E = {e}':<34}{r:>14,.0f}{r / base:>12.1f}")
        for e in [] if args.no_compile else args.twin_envs:
            r = twin(args.robot, e, args.repeats, args.device, compile=True)
            print(f"{f'kinematic twin compiled, E = {e}':<34}{r:>14,.0f}{r / base:>12.1f}")


if __name__ == "__main__":
    main()
