"""The training loop as a library: one collection loop over a Gymnasium vector env, TD3 updates on a
schedule, held-out evaluation, checkpoints and exact resume. ``tools.train`` is its command line.

The loop, per vector step of E envs (``step`` counts real transitions, k ≤ E per vector step):

1. act: ``agent.random_actions`` while ``step < warmup_steps``, else ``agent.explore(obs)``;
2. step the vector env; store the transitions of envs that were not autoresetting;
3. updates: ⌊step/train_every⌋ − ⌊before/train_every⌋ rounds of ``updates_per_round`` TD3 updates,
   once ``step > warmup_steps`` — the same updates per transition for any E and either simulator;
4. evaluate when ``step`` crosses a multiple of ``eval_every`` (and at the end);
5. when every env's episode has just ended, checkpoint if one is due and reset all envs (the
   twin may also checkpoint mid-episode, ``env.checkpoint_anytime``).

Next-step autoreset (Gymnasium's convention): an env whose episode ended on one step is reset by
the next, which returns its first observation; the loop tracks that mask itself (``autoreset``) and
stores no transition for it. A run killed at any moment and resumed from its last checkpoint ends
bit-identical to an uninterrupted one (same device): the checkpoint holds networks, optimisers,
buffer, every random state, the loop's own state and the env's (:mod:`envs.vector`).

Callbacks: a :class:`TrainLogger` sees scalars and evaluations (the Rerun recorder is one).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

import robots
from agents import TD3, ReplayBuffer, TwinCritic, make_actor
from agents.policy import ActorPolicy
from envs.dls import DLSController
from envs.evaluation import run_episodes, summarize
from envs.task import observation_layout
from envs.tracking_env import TrackingEnv
from envs.vector import make_vector_env
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text
from structprior.layout import ObsLayout
from structprior.prior import StructuralPrior
from tools.checkpoint import CHECKPOINT_NAME, save_checkpoint
from tools.common import spec_chain_and_prior
from tools.config import RunConfig

TRAIN_SEED_OFFSET = 2**32  # training resets never use the held-out seeds (10⁶ + i)


class TrainLogger(Protocol):
    """Callbacks of a training run (all optional to act on; ``tools.viz.TrainingRecorder`` is one)."""

    def start(self, trainer: Trainer) -> None: ...

    def scalars(self, step: int, row: dict) -> None: ...

    def evaluation(self, step: int, trainer: Trainer, row: dict, episode) -> None: ...

    def close(self) -> None: ...


def train_seed(run_seed: int) -> int:
    """The seed of a run's first reset, far from the held-out seeds."""
    return TRAIN_SEED_OFFSET + int(np.random.SeedSequence([run_seed, 0]).generate_state(1)[0])


def summary_row(step: int, summary: dict) -> dict:
    row = {"step": step}
    for k, v in summary.items():
        row[k] = v["mean"]
        row[f"{k}_std"] = v["std"]
    return row


def append_jsonl(path: Path, row: dict) -> None:
    with path.open("a") as fh:
        fh.write(json.dumps(row) + "\n")


def truncate_jsonl(path: Path, step: int) -> None:
    """Drop log lines written after the checkpoint we resume from (they will be written again)."""
    if not path.exists():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln)["step"] <= step]
    atomic_write_text(path, "".join(ln + "\n" for ln in keep))


class Trainer:
    """The mutable state of one run. ``cfg`` is immutable; env, agent, buffer and evaluation are
    injected (``build_trainer`` wires the real ones), so the schedule is testable with fakes.

    ``evaluate_fn(policy) → list of episode recorders`` (``.metrics()`` each) runs the held-out
    episodes; ``reference_fn() → dict`` the reference controller on the same targets.
    """

    def __init__(
        self,
        cfg: RunConfig,
        run_dir: Path,
        env,
        agent: TD3,
        buffer: ReplayBuffer,
        evaluate_fn: Callable[[ActorPolicy], list],
        reference_fn: Callable[[], dict] | None = None,
        logger: TrainLogger | None = None,
        extra_payload: dict | None = None,
        spec: robots.RobotSpec | None = None,
        prior: StructuralPrior | None = None,
        eval_env: TrackingEnv | None = None,
    ):
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.spec, self.prior, self.eval_env = spec, prior, eval_env  # context for loggers (Rerun)
        self.env, self.agent, self.buffer, self.logger = env, agent, buffer, logger
        self.evaluate_fn, self.reference_fn = evaluate_fn, reference_fn
        self.extra_payload = extra_payload or {}
        self.device = agent.device
        self.E = env.num_envs
        self.n = env.single_action_space.shape[0]
        self.gen = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.step = 0  # transitions collected
        self.episode = 0  # episodes finished
        self.obs: torch.Tensor | None = None  # None: the envs must be reset before the next step
        self.autoreset = torch.zeros(self.E, dtype=torch.bool, device=self.device)
        self.returns = torch.zeros(self.E, device=self.device)
        self.last_eval: dict = {}
        self.last_losses: dict = {}
        self.stop_requested = False
        self.t_start = time.perf_counter()
        self.wall_before = 0.0  # wall seconds of earlier sessions of this run (resume)
        self.bar = None

    # --- env boundary: numpy or torch in, torch out ------------------------------------------------
    def _tensor(self, x, dtype=torch.float32) -> torch.Tensor:
        return torch.as_tensor(x, dtype=dtype, device=self.device)

    def _reset(self, seed: int | None = None) -> None:
        obs, _ = self.env.reset(seed=seed)
        self.obs = self._tensor(obs)
        self.autoreset[:] = False
        self.returns[:] = 0.0

    def _env_step(self, a: torch.Tensor):
        a_env = a if getattr(self.env, "torch_native", False) else a.cpu().numpy()
        obs2, r, term, trunc, _ = self.env.step(a_env)
        return self._tensor(obs2), self._tensor(r), self._tensor(term, torch.bool), self._tensor(trunc, torch.bool)

    # --- one vector step ---------------------------------------------------------------------------
    def behaviour_action(self) -> torch.Tensor:
        if self.step < self.cfg.td3.warmup_steps:
            return self.agent.random_actions(self.E, self.n, self.gen)
        return self.agent.explore(self.obs, self.gen)

    def collect_step(self) -> int:
        """Act, step, store; returns the number of real transitions (envs not autoresetting)."""
        a = self.behaviour_action()
        obs2, r, term, trunc = self._env_step(a)
        live = ~self.autoreset
        k = int(live.sum())
        if k:
            self.buffer.add_batch(self.obs[live], a[live], r[live], obs2[live], term[live])
        self.step += k
        self.returns = torch.where(live, self.returns + r, torch.zeros_like(r))
        done = (term | trunc) & live
        if done.any():
            self.episode_finished(self.returns[done])
        self.autoreset = term | trunc
        self.obs = obs2
        return k

    def episode_finished(self, returns: torch.Tensor) -> None:
        self.episode += len(returns)
        row = {"step": self.step, "episode": self.episode, "return": float(returns.mean()), "episodes": len(returns)}
        row |= self.last_losses
        append_jsonl(self.run_dir / "episodes.jsonl", row)
        if self.logger:
            self.logger.scalars(self.step, row)

    def update(self, before: int) -> None:
        td = self.cfg.td3
        if self.step <= td.warmup_steps:
            return
        rounds = self.step // td.train_every - before // td.train_every
        for _ in range(rounds * td.updates_per_round):
            losses = self.agent.update(self.buffer.sample(td.batch_size, self.gen), self.gen)
            self.last_losses |= losses  # actor loss only on delayed updates: keep the newest one

    # --- evaluation ---------------------------------------------------------------------------------
    def evaluate(self) -> dict:
        policy = ActorPolicy(self.agent.actor, self.device)
        episodes = self.evaluate_fn(policy)
        self.agent.actor.train()
        row = summary_row(self.step, summarize(r.metrics() for r in episodes))
        row["wall_s"] = self.wall_s()
        append_jsonl(self.run_dir / "metrics.jsonl", row)
        self.last_eval = {"success": row["success"], "rmse": row["rmse"]}
        if self.logger:  # the first held-out episode doubles as the recorded rollout
            self.logger.evaluation(self.step, self, row, episodes[0])
        return row

    def evaluated_at(self, step: int) -> bool:
        path = self.run_dir / "metrics.jsonl"
        return path.exists() and any(json.loads(ln)["step"] == step for ln in path.read_text().splitlines() if ln)

    def write_reference(self) -> None:
        path = self.run_dir / "reference.json"
        if self.reference_fn is None or path.exists():
            return
        atomic_write_text(path, json.dumps(self.reference_fn(), indent=1))

    # --- persistence --------------------------------------------------------------------------------
    def wall_s(self) -> float:
        return self.wall_before + time.perf_counter() - self.t_start

    def payload(self) -> dict:
        mid_episode = self.obs is not None
        return self.extra_payload | {
            "config": self.cfg.to_dict(),
            "step": self.step,
            "episode": self.episode,
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "torch_gen": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "env": self.env.state_dict(),
            "loop": {
                "mid_episode": mid_episode,
                "obs": self.obs.cpu() if mid_episode else None,
                "autoreset": self.autoreset.cpu(),
                "returns": self.returns.cpu(),
                "last_losses": dict(self.last_losses),
            },
            "last_eval": self.last_eval,
            "wall_s": self.wall_s(),
        }

    def save(self) -> None:
        save_checkpoint(self.run_dir / CHECKPOINT_NAME, self.payload())

    def restore(self, ck: dict) -> None:
        self.agent.load_state_dict(ck["agent"])
        self.buffer.load_state_dict(ck["buffer"])
        self.gen.set_state(ck["torch_gen"])
        torch.set_rng_state(ck["torch_rng"])
        self.step, self.episode = int(ck["step"]), int(ck["episode"])
        self.env.load_state_dict(ck["env"])
        loop = ck["loop"]
        self.obs = self._tensor(loop["obs"]) if loop["mid_episode"] else None
        self.autoreset = loop["autoreset"].to(self.device)
        self.returns = loop["returns"].to(self.device)
        self.last_losses = dict(loop["last_losses"])
        self.last_eval = dict(ck.get("last_eval", {}))
        self.wall_before = float(ck.get("wall_s", 0.0))
        self.t_start = time.perf_counter()

    # --- the loop -----------------------------------------------------------------------------------
    def checkpoint_due(self, next_ckpt: int) -> bool:
        return self.step >= next_ckpt or self.step >= self.cfg.td3.total_steps or self.stop_requested

    def train(self) -> None:
        cfg, total = self.cfg, self.cfg.td3.total_steps
        self.write_reference()
        if self.logger:
            self.logger.start(self)
        if self.step == 0 and self.obs is None and self.episode == 0:
            self._reset(seed=train_seed(cfg.seed))
        if self.step >= total:
            return
        next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        self.bar = tqdm(total=total, initial=self.step, desc=f"{cfg.actor}/{Path(cfg.robot).stem}", unit="step")
        with self.bar:
            while True:
                if self.obs is None:  # every episode ended at the last boundary: start the next ones
                    self._reset()
                before = self.step
                self.collect_step()
                self.update(before)
                if self.step // cfg.eval_every > before // cfg.eval_every:
                    self.evaluate()
                    self.bar.set_postfix(self.last_eval, refresh=False)
                self.bar.update(self.step - before)
                at_boundary = bool(self.autoreset.all())
                if at_boundary:
                    self.obs = None
                if (at_boundary or self.env.checkpoint_anytime) and self.checkpoint_due(next_ckpt):
                    if self.step >= total and not self.evaluated_at(self.step):
                        self.evaluate()
                    self.save()
                    next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                    if self.step >= total or self.stop_requested:
                        return

    def close(self) -> None:
        self.env.close()
        if self.eval_env is not None:
            self.eval_env.close()
        if self.logger:
            self.logger.close()


# --- wiring: the real env, agent and evaluation of a RunConfig ----------------------------------------
def resolve_spec(cfg: RunConfig, robot_overrides: dict | None = None) -> robots.RobotSpec:
    """The run's robot: the spec recorded in its config, else resolved from ``cfg.robot`` (+ overrides)."""
    if cfg.robot_spec is not None:
        return robots.RobotSpec.from_dict(cfg.robot_spec)
    return robots.resolve(cfg.robot, **(robot_overrides or {}))


def resolve_config(cfg: RunConfig, robot_overrides: dict | None = None) -> RunConfig:
    """``cfg`` with its robot spec and prior preset fixed (what config.json records)."""
    spec = resolve_spec(cfg, robot_overrides)
    return replace(cfg, robot_spec=spec.to_dict(), prior=resolve_prior_preset(cfg, spec))


def resolve_prior_preset(cfg: RunConfig, spec: robots.RobotSpec) -> str:
    if cfg.prior == "auto":
        return "paper" if cfg.preset == "paper" and spec.name == "iiwa" else "urdf"
    return cfg.prior


def build_agent(cfg: RunConfig, prior: StructuralPrior, layout: ObsLayout, a_max: float) -> TD3:
    torch.manual_seed(cfg.seed)
    actor = make_actor(cfg.actor, prior, cfg.net, a_max, layout)
    critic = TwinCritic(layout.dim, prior.n, cfg.net.critic_hidden)
    return TD3(actor, critic, a_max, cfg.td3, cfg.device)


def build_trainer(cfg: RunConfig, run_dir: Path, logger: TrainLogger | None = None) -> Trainer:
    """The real thing: vector env of ``cfg.sim``, TD3 with ``cfg.actor``, evaluation in PyBullet."""
    if cfg.robot_spec is None or cfg.prior == "auto":
        raise StructPriorError("build_trainer needs a resolved config (robot_spec and prior set; see tools.train)")
    spec = robots.RobotSpec.from_dict(cfg.robot_spec)
    _, prior = spec_chain_and_prior(spec, cfg.prior)
    env = make_vector_env(cfg.sim, spec, cfg.num_envs, cfg.task, cfg.device, cfg.compile)
    layout = observation_layout(cfg.task, prior.n)
    agent = build_agent(cfg, prior, layout, env.a_max)
    if cfg.compile:
        agent.compile()
    buffer = ReplayBuffer(layout.dim, prior.n, cfg.td3.buffer_size, cfg.device)
    eval_env = TrackingEnv(spec, cfg.task)  # evaluation always runs in PyBullet

    def evaluate_fn(policy):
        return run_episodes(eval_env, policy, cfg.eval_episodes)

    def reference_fn():
        dls = DLSController.for_env(eval_env)
        summary = summarize(r.metrics() for r in run_episodes(eval_env, dls, cfg.eval_episodes))
        return {"policy": "dls", "episodes": cfg.eval_episodes, **summary}

    extra = {"prior": prior.to_dict(), "layout": layout.to_dict(), "a_max": env.a_max}
    return Trainer(cfg, run_dir, env, agent, buffer, evaluate_fn, reference_fn, logger, extra, spec, prior, eval_env)
