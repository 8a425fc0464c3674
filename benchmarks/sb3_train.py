"""An independent learner on our task: Stable-Baselines3's TD3 with its default MLP and settings.

    .venv/bin/python benchmarks/sb3_train.py --robot iiwa --task tracking --steps 60000 --seed 0 --out DIR

SB3 defaults (lr 1e-3, buffer 10⁶, 100 warm-up steps, batch 256, τ = 0.005, γ = 0.99, one update
per step, policy delay 2, target noise 0.2 clipped at 0.5, 400-300 ReLU networks) plus the Gaussian
exploration noise of SB3's own TD3 example, σ = 0.1·a_max (SB3's default is none). It trains in
PyBullet (SB3 steps one env) and, every ``--eval-every`` steps, evaluates the deterministic policy
on our held-out targets with our metrics. DIR gets ``config.json``, ``reference.json`` (DLS on
the same targets) and ``metrics.jsonl`` rows like ``train``'s (``wall_s`` = wall-clock since the
start, evaluations included, as in ``train``; ``train_s`` the same without them), so ``tools.plot`` draws both side by side.
Needs the ``bench`` extra: ``.venv/bin/pip install -e ".[bench]"``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

import robots
from envs import TASKS, TrackingEnv
from envs.dls import DLSController
from envs.evaluation import evaluate_policy
from tools.trainer import summary_row


class SB3Policy:
    name = "sb3_td3"

    def __init__(self, model):
        self.model = model

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.model.predict(obs, deterministic=True)[0]


def main() -> None:
    from stable_baselines3 import TD3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="iiwa")
    ap.add_argument("--task", choices=list(TASKS), default="tracking")
    ap.add_argument("--steps", type=int, default=60_000)
    ap.add_argument("--eval-every", type=int, default=5_000)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=False)
    spec = robots.resolve(args.robot)
    env, eval_env = TrackingEnv(spec, TASKS[args.task]), TrackingEnv(spec, TASKS[args.task])
    cfg = {"actor": "sb3_td3", "sim": "pybullet", "seed": args.seed, "robot": spec.name, "task": args.task}
    (args.out / "config.json").write_text(json.dumps(cfg | {"steps": args.steps}, indent=1))
    ref = evaluate_policy(eval_env, DLSController.for_env(eval_env), args.eval_episodes)[0]
    (args.out / "reference.json").write_text(json.dumps({"policy": "dls", **ref}, indent=1))
    noise = NormalActionNoise(np.zeros(env.n), 0.1 * env.a_max * np.ones(env.n))
    model = TD3("MlpPolicy", env, action_noise=noise, seed=args.seed, device="cpu", verbose=0)
    t0 = time.perf_counter()
    eval_s = [0.0]  # evaluation seconds so far: train_s = wall_s − this, as `train` writes it

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % args.eval_every == 0:
                t_eval = time.perf_counter()
                summary, _ = evaluate_policy(eval_env, SB3Policy(self.model), args.eval_episodes)
                eval_s[0] += time.perf_counter() - t_eval
                wall = time.perf_counter() - t0
                row = summary_row(self.num_timesteps, summary) | {"wall_s": wall, "train_s": wall - eval_s[0]}
                with (args.out / "metrics.jsonl").open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                print(
                    f"step {self.num_timesteps}  {row['wall_s']:.0f} s  success {row['success']:.2f}  "
                    f"RMSE {row['rmse'] * 1000:.1f} mm",
                    flush=True,
                )
            return True

    model.learn(total_timesteps=args.steps, callback=Evaluate())
    env.close()
    eval_env.close()


if __name__ == "__main__":
    main()
