"""Our TD3 loop vs Stable-Baselines3's TD3 on the same PyBullet env, same MLP sizes and settings.

    .venv/bin/pip install stable-baselines3   # benchmark-only extra: pip install -e ".[bench]"
    .venv/bin/python benchmarks/bench_sb3.py [--steps 4000] [--warmup 1000] [--repeats 3]

Both: actor and critics 256-256 ReLU, batch 256, one update per environment step, policy delay 2,
Gaussian exploration 0.1·a_max, target noise 0.2·a_max clipped at 0.5·a_max, lr 1e-3, τ = 0.005,
γ = 0.99. Reports environment steps per second over the whole run (warm-up included), the median
of ``repeats`` runs, alternating the two.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from results import recorded

from envs import TrackingEnv
from tools.config import preset
from tools.trainer import build_trainer, resolve_config


def ours(steps: int, warmup: int) -> float:
    cfg = preset(
        "quick",
        actor="mlp",
        eval_episodes=1,
        eval_every=10**9,
        checkpoint_every=10**9,
        device="cpu",
        total_steps=steps,
        warmup_steps=warmup,
        batch_size=256,
        train_every=1,
        buffer_size=steps,
    )
    with tempfile.TemporaryDirectory() as d:
        trainer = build_trainer(resolve_config(cfg), Path(d))
        trainer.reference_fn = None  # time the loop, not the DLS reference
        t0 = time.perf_counter()
        trainer.train()  # includes one 1-episode evaluation at the end
        rate = trainer.step / (time.perf_counter() - t0)
        trainer.close()
    return rate


def sb3(steps: int, warmup: int) -> float:
    from stable_baselines3 import TD3
    from stable_baselines3.common.noise import NormalActionNoise

    env = TrackingEnv("iiwa")
    a_max, n = env.a_max, env.n
    model = TD3(
        "MlpPolicy",
        env,
        learning_rate=1e-3,
        buffer_size=steps,
        learning_starts=warmup,
        batch_size=256,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        policy_delay=2,
        target_policy_noise=0.2,
        target_noise_clip=0.5,
        action_noise=NormalActionNoise(np.zeros(n), 0.1 * a_max * np.ones(n)),
        policy_kwargs={"net_arch": [256, 256]},
        device="cpu",
        verbose=0,
        seed=0,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--warmup", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    block = "bench_sb3"
    with recorded(block, args.record):
        torch.manual_seed(0)
        r_ours, r_sb3 = [], []
        for _ in range(args.repeats):
            r_ours.append(ours(args.steps, args.warmup))
            r_sb3.append(sb3(args.steps, args.warmup))
        mo, ms = statistics.median(r_ours), statistics.median(r_sb3)
        print(
            f"{args.steps} steps ({args.warmup} warm-up), torch threads {torch.get_num_threads()}, "
            f"median of {args.repeats}"
        )
        print(f"{'loop':<26}{'env steps/s':>12}")
        print(f"{'structprior TD3 (MLP)':<26}{mo:>12.1f}")
        print(f"{'Stable-Baselines3 TD3':<26}{ms:>12.1f}")
        print(f"ratio ours / SB3: {mo / ms:.2f}")


if __name__ == "__main__":
    main()
