"""Stable-Baselines3's TD3 and SAC as independent learners on our task, for `structprior-tune` and the
tuned report (issue 26, item 3): the same env (PyBullet, one env, the search's robot and task), the
same validation targets and metrics, the same clock (``train_s``: training seconds, evaluations not
counted) as our own learners.

A search names ``algo = "sb3_td3"`` or ``"sb3_sac"`` (SB3's MLP policy) or ``"sb3_td3_gt"`` / ``"sb3_sac_gt"``
(our GT as SB3's actor, agents.sb3); its ``[space]`` and ``set`` keys are ``sb3.NAME``
for the SB3 constructor arguments below (each with its allowed range), plus ``sb3.action_noise``
(TD3: the σ of Gaussian exploration noise as a fraction of the velocity bound; SB3's default is none,
its TD3 example uses 0.1). The networks are SB3's defaults (400-300 for TD3, 256-256 for SAC).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from structprior.errors import StructPriorError, printable

ALGOS = {"sb3_td3": "TD3", "sb3_sac": "SAC", "sb3_td3_gt": "TD3", "sb3_sac_gt": "SAC"}
GT_POLICIES = {"sb3_td3_gt": "GTPolicy", "sb3_sac_gt": "GTSACPolicy"}  # our GT actor inside SB3 (agents.sb3)
# (low, high, integer?) of every setting a search may give; the SB3 defaults apply to the rest
SETTINGS = {
    "learning_rate": (1e-7, 1.0, False),
    "batch_size": (1, 65_536, True),
    "gamma": (0.0, 1.0, False),
    "tau": (0.0, 1.0, False),
    "learning_starts": (0, 10**7, True),
    "train_freq": (1, 10_000, True),
    "gradient_steps": (1, 10_000, True),
    "buffer_size": (1_000, 10**7, True),
    "action_noise": (0.0, 1.0, False),  # TD3 only
    "policy_delay": (1, 100, True),  # TD3 only
    "target_policy_noise": (0.0, 1.0, False),  # TD3 only
}
TD3_ONLY = {"action_noise", "policy_delay", "target_policy_noise"}
DEFAULTS = {"sb3_td3": {"action_noise": 0.1}, "sb3_sac": {}, "sb3_td3_gt": {"action_noise": 0.1}, "sb3_sac_gt": {}}  # SB3's TD3 example's exploration noise


def check_settings(algo: str, params: dict) -> dict:
    """``{"sb3.NAME": value}`` → SB3 keyword values, or one line naming the first bad one."""
    out = dict(DEFAULTS[algo])
    for key, value in params.items():
        name = key[4:] if key.startswith("sb3.") else None
        if name not in SETTINGS:
            raise StructPriorError(f"{printable(key, 80)}: not a setting of the SB3 learners; known: "
                                   + ", ".join(f"sb3.{k}" for k in SETTINGS))
        if ALGOS[algo] == "SAC" and name in TD3_ONLY:
            raise StructPriorError(f"{key}: a TD3 setting; sb3_sac has none of {', '.join(sorted(TD3_ONLY))}")
        lo, hi, integer = SETTINGS[name]
        ok = isinstance(value, int | float) and not isinstance(value, bool) and lo <= value <= hi
        if not ok or (integer and float(value) != int(value)):
            raise StructPriorError(f"{key} must be {'an integer' if integer else 'a number'} in [{lo:g}, {hi:g}], "
                                   f"got {printable(repr(value), 80)}")
        out[name] = int(value) if integer else float(value)
    return out


class SB3Policy:
    """A trained SB3 model as a policy of envs.evaluation: the deterministic action."""

    def __init__(self, model):
        self.model = model

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.model.predict(obs, deterministic=True)[0]


def train_sb3(algo: str, params: dict, robot: str, task: str, seed: int, minutes: float, eval_every: int,
              eval_episodes: int, run_dir: Path, report=None, eval_every_s: float = 0.0):
    """Train for ``minutes`` of training time, evaluating on the validation targets every ``eval_every``
    steps — or every ``eval_every_s`` training seconds when that is > 0, as our loop does (a metrics.jsonl
    row each, and ``report(row)``); returns the model (also saved as model.zip)."""
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    import robots
    from agents.loop import SecondsSchedule
    from envs import TASKS, TrackingEnv
    from envs.evaluation import evaluate_policy
    from tools.trainer import summary_row

    kw = check_settings(algo, params)
    torch.set_num_threads(1)
    spec = robots.resolve(robot)
    env, eval_env = TrackingEnv(spec, TASKS[task]), TrackingEnv(spec, TASKS[task])
    sigma = kw.pop("action_noise", None)
    if sigma:
        kw["action_noise"] = NormalActionNoise(np.zeros(env.n), sigma * env.a_max * np.ones(env.n))
    policy = "MlpPolicy"
    if algo in GT_POLICIES:  # the GT with the env's prior as SB3's actor; SB3's MLP critics
        from agents import sb3 as gt

        policy, kw["policy_kwargs"] = getattr(gt, GT_POLICIES[algo]), gt.gt_policy_kwargs(env)
    model = getattr(sb3, ALGOS[algo])(policy, env, seed=seed, device="cpu", verbose=0, **kw)
    t0, eval_s = time.perf_counter(), [0.0]
    budget = 60.0 * minutes
    seconds = SecondsSchedule(eval_every_s) if eval_every_s > 0 else None
    if seconds is not None:
        seconds.due(0.0)  # the clock starts with the training

    def due(steps: int, train_s: float) -> bool:
        return steps % eval_every == 0 if seconds is None else seconds.due(train_s)

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            train_s = time.perf_counter() - t0 - eval_s[0]
            done = train_s >= budget
            if due(self.num_timesteps, train_s) or done:
                t_eval = time.perf_counter()
                summary, _ = evaluate_policy(eval_env, SB3Policy(self.model), eval_episodes)
                eval_s[0] += time.perf_counter() - t_eval
                row = summary_row(self.num_timesteps, summary) | {"train_s": train_s}
                with (run_dir / "metrics.jsonl").open("a") as fh:
                    fh.write(json.dumps(row) + "\n")
                # saved at every evaluation, before its report: Ray Tune may end the trial at any report
                # (ASHA stops a weak trial early), and the trial's latest model must survive that
                self.model.save(run_dir / "model.zip")
                if report is not None:
                    report(row)
            return not done

    try:
        model.learn(total_timesteps=10**12, callback=Evaluate())
    finally:
        env.close()
        eval_env.close()
    return model
