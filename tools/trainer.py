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

A run ends at exactly ``total_steps``: the last vector step stores only the transitions there is
room for, and a PyBullet run that reaches its total mid-episode ends those episodes there (a
later ``--resume --steps N`` starts new ones).

Next-step autoreset (Gymnasium's convention): an env whose episode ended on one step is reset by
the next, which returns its first observation; the loop tracks that mask itself (``autoreset``) and
stores no transition for it. A run killed at any moment and resumed from its last checkpoint ends
bit-identical to an uninterrupted one (same device): the checkpoint holds networks, optimisers,
buffer, every random state, the loop's own state and the env's (:mod:`envs.vector`). A checkpoint
read back is untrusted: :meth:`Trainer.restore` compares every entry with what this run would save
itself and refuses one that does not fit before it loads any of it.

Callbacks: a :class:`TrainLogger` sees scalars and evaluations (the Rerun recorder is one).

:class:`SHACTrainer` is the same run for ``algo = "shac"`` (method §9): one ``agent.learn(env)``
window of h·E transitions per iteration instead of collect-and-update, no replay buffer, the same
evaluation, logs, checkpoints (any window boundary) and exact resume.

Time: ``wall_s`` in metrics.jsonl is the run's wall-clock so far (all sessions), ``train_s`` the
same without evaluations and the DLS reference; ``time_limit_s`` (``train --minutes``) stops a
session, with a checkpoint, once ``train_s`` of this session passes it.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from tqdm import tqdm

import robots
from agents import ACTORS, AGNOSTIC_ACTORS, TD3, ReplayBuffer, TwinCritic, UniversalPolicy, make_actor
from agents.policy import ActorPolicy
from agents.shac import SHAC
from envs.dls import DLSController
from envs.evaluation import HELD_OUT_SEED, run_episodes, summarize
from envs.multi import MultiRobotPyBulletEnv, MultiRobotTwinEnv
from envs.task import observation_layout
from envs.tracking_env import TrackingEnv
from envs.vector import make_vector_env
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text
from structprior.layout import ObsLayout
from structprior.prior import StructuralPrior
from structprior.torch_kinematics import TorchArm
from structprior.universal import RobotTable
from tools.checkpoint import CHECKPOINT_NAME, check_like, first_line, non_finite, save_checkpoint
from tools.common import read_json, read_jsonl, resolve_robots, spec_chain_and_prior
from tools.config import RunConfig, robot_names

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
    try:
        with path.open("a") as fh:
            fh.write(json.dumps(row) + "\n")
    except OSError as exc:  # a torn line this may leave is dropped on resume (truncate_jsonl)
        raise StructPriorError(
            f"cannot append to {path}: {exc.strerror or exc}; fix that, then: train --resume {path.parent}"
        ) from None


def truncate_jsonl(path: Path, step: int) -> int:
    """Keep the rows up to ``step`` (the checkpoint we resume from: later ones will be written
    again) and drop lines that are not rows; return how many lines were not rows."""
    rows, bad = read_jsonl(path)
    keep = [r for r in rows if r["step"] <= step]
    if bad or len(keep) < len(rows):
        atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in keep))
    return bad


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
        self.other_envs: list = []  # more evaluation envs to close (a several-robot run's)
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
        self.saved_step: int | None = None  # step of the newest checkpoint on disk
        self.t_start = time.perf_counter()
        self.wall_before = 0.0  # wall seconds of earlier sessions of this run (resume)
        self.eval_s = 0.0  # of all sessions: evaluations and the reference controller
        self.eval_s_session = 0.0
        self.time_limit_s: float | None = None  # training seconds of this session (train --minutes)
        self.obs_dim = int(buffer.s.shape[1] if buffer is not None else env.single_observation_space.shape[0])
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
        """Act, step, store; returns the number of real transitions (envs not autoresetting).

        The last vector step stores only as many transitions as ``total_steps`` has room for, so a
        run ends at exactly the steps asked for, whatever the number of envs."""
        a = self.behaviour_action()
        obs2, r, term, trunc = self._env_step(a)
        live = ~self.autoreset
        room = self.cfg.td3.total_steps - self.step
        if int(live.sum()) > room:
            live = live & (live.cumsum(0) <= room)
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
        actor = self.step > td.warmup_steps + td.critic_warmup_steps
        for _ in range(rounds * td.updates_per_round):
            losses = self.agent.update(self.buffer.sample(td.batch_size, self.gen), self.gen, actor=actor)
            self.last_losses |= losses  # actor loss only on delayed updates: keep the newest one

    # --- evaluation ---------------------------------------------------------------------------------
    def evaluate(self) -> dict:
        self.check_finite(self.agent.actor.state_dict())
        t0 = time.perf_counter()
        policy = ActorPolicy(self.agent.actor, self.device)
        episodes = self.evaluate_fn(policy)
        self.agent.actor.train()
        row = summary_row(self.step, summarize(r.metrics() for r in episodes))
        by_robot: dict[str, list] = {}
        for r in episodes:  # a several-robot run: the mean over all, and each robot's own
            by_robot.setdefault(getattr(r, "robot", None), []).append(r)
        if len(by_robot) > 1:
            for name, eps in by_robot.items():
                row |= {f"{name}/{k}": v["mean"] for k, v in summarize(e.metrics() for e in eps).items()}
        self._count_eval(time.perf_counter() - t0)
        row["wall_s"], row["train_s"] = self.wall_s(), self.train_s()
        row["target_seed0"] = HELD_OUT_SEED  # training evaluates on the validation set (envs.evaluation)
        append_jsonl(self.run_dir / "metrics.jsonl", row)
        self.last_eval = {"success": row["success"], "rmse": row["rmse"]}
        if self.logger:  # the first held-out episode doubles as the recorded rollout
            self.logger.evaluation(self.step, self, row, episodes[0])
        return row

    def evaluated_at(self, step: int) -> bool:
        return any(row["step"] == step for row in read_jsonl(self.run_dir / "metrics.jsonl")[0])

    def write_reference(self) -> None:
        """reference.json, unless a readable one is there (it is the same for every session)."""
        path = self.run_dir / "reference.json"
        if self.reference_fn is None or read_reference(self.run_dir) is not None:
            return
        t0 = time.perf_counter()
        atomic_write_text(path, json.dumps(self.reference_fn(), indent=1))
        self._count_eval(time.perf_counter() - t0)

    # --- persistence --------------------------------------------------------------------------------
    def wall_s(self) -> float:
        return self.wall_before + time.perf_counter() - self.t_start

    def train_s(self) -> float:
        """Wall seconds of the run so far without evaluations (what a training budget counts)."""
        return self.wall_s() - self.eval_s

    def _count_eval(self, seconds: float) -> None:
        self.eval_s += seconds
        self.eval_s_session += seconds

    def out_of_time(self) -> bool:
        session = time.perf_counter() - self.t_start - self.eval_s_session
        return self.time_limit_s is not None and session >= self.time_limit_s

    def payload(self) -> dict:
        mid_episode = self.obs is not None
        return self.extra_payload | {
            "config": self.cfg.to_dict(),
            "step": self.step,
            "episode": self.episode,
            "agent": self.agent.state_dict(),
            "buffer": None if self.buffer is None else self.buffer.state_dict(),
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
            "eval_s": self.eval_s,
        }

    def check_finite(self, what: dict) -> None:
        """Stop a run that diverged (NaN or ±inf in ``what``, the networks' or optimisers' state) with
        one line, before it is evaluated or saved: the last good checkpoint stays as it was."""
        bad = non_finite(what)
        if bad is None:
            return
        fix = "lower the learning rate (or shac.reward_scale)"
        if self.saved_step is not None:
            kept = f"the checkpoint of step {self.saved_step} is intact; {fix} in a new run"
        else:
            kept = f"no checkpoint was saved; start again, {fix}"
        raise StructPriorError(f"the run diverged by step {self.step}: agent.{bad} holds NaN or inf; {kept}")

    def save(self) -> None:
        payload = self.payload()
        self.check_finite(payload["agent"])
        try:
            save_checkpoint(self.run_dir / CHECKPOINT_NAME, payload)
        except StructPriorError as exc:  # disk full, read-only: the old checkpoint is intact
            why = str(exc).split("; pick another path")[0]  # atomic_write's advice does not fit here
            kept = (
                f"the one of step {self.saved_step} is intact: train --resume {self.run_dir} once fixed"
                if self.saved_step is not None
                else "none was saved before: run the same command again once fixed"
            )
            raise StructPriorError(f"{why} (the checkpoint of step {self.step}); {kept}") from None
        self.saved_step = self.step

    # --- checking a checkpoint against this run (untrusted: it may be damaged or edited) -----------
    def check_checkpoint(self, ck: dict) -> None:
        """Refuse (one line) a checkpoint whose state this run could not continue from: compared
        entry by entry with what this run would save itself. The agent checks its own part."""
        fresh = self.payload()
        missing = [k for k in ("step", "episode", "agent", "buffer", "torch_gen", "torch_rng", "env", "loop")
                   if k not in ck]  # fmt: skip
        if missing:
            raise StructPriorError(f"it has no {', '.join(missing)}")
        for k in ("step", "episode"):
            if type(ck[k]) is not int or ck[k] < 0:
                raise StructPriorError(f"its {k} is {ck[k]!r}, not a count")
        for k in ("torch_gen", "torch_rng", "env"):
            check_like(ck[k], fresh[k], k)
        self._check_loop(ck["loop"], fresh["loop"])
        if self.buffer is None:
            if ck["buffer"] is not None:
                raise StructPriorError(f"it holds a replay buffer: it is not a {self.cfg.algo} run's")
        else:
            self._check_buffer(ck["buffer"], ck["step"])
        times = (ck.get("wall_s", 0.0), ck.get("eval_s", 0.0))
        if not isinstance(ck.get("last_eval", {}), dict) or not all(type(t) in (int, float) for t in times):
            raise StructPriorError("its last_eval, wall_s or eval_s is not what train saves")

    def _check_loop(self, loop, fresh: dict) -> None:
        if not isinstance(loop, dict) or set(loop) != set(fresh) or type(loop["mid_episode"]) is not bool:
            raise StructPriorError("its loop state is not this trainer's")
        for k in ("autoreset", "returns"):
            check_like(loop[k], fresh[k], f"loop.{k}")
        if loop["mid_episode"] and not self.env.checkpoint_anytime:
            raise StructPriorError("it was saved mid-episode, which this simulator cannot continue from")
        obs = torch.empty(self.E, self.obs_dim) if loop["mid_episode"] else None
        check_like(loop["obs"], obs, "loop.obs")
        if not isinstance(loop["last_losses"], dict):
            raise StructPriorError("its loop.last_losses is not a mapping")

    def _check_buffer(self, d, step: int) -> None:
        """The buffer holds every transition so far (ring of ``capacity``), with this run's sizes."""
        ref, n = self.buffer, min(step, self.buffer.capacity)
        expect = {"capacity": ref.capacity, "ptr": step % ref.capacity, "size": n}
        if not isinstance(d, dict) or set(d) != set(ref.state_dict()):
            raise StructPriorError("its buffer is not a replay buffer's state")
        for k, v in expect.items():
            if d[k] != v or type(d[k]) is not int:
                raise StructPriorError(f"its buffer.{k} is {d[k]!r}; at step {step} with td3.buffer_size "
                                       f"{ref.capacity} it must be {v}")  # fmt: skip
        for k in ("s", "a", "r", "s2", "term"):
            check_like(d[k], torch.empty(n, *getattr(ref, k).shape[1:]), f"buffer.{k}")

    def restore(self, ck: dict) -> None:
        """Continue from checkpoint ``ck``; refused (StructPriorError, nothing loaded) if it does not fit."""
        self.check_checkpoint(ck)
        try:  # what the checks above cannot see (e.g. a PCG64 state of the right shape but bogus)
            self.agent.load_state_dict(ck["agent"])  # agents check their part before loading any
            self._restore_rest(ck)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise StructPriorError(first_line(exc)) from None
        self.saved_step = self.step

    def _restore_rest(self, ck: dict) -> None:
        if self.buffer is not None:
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
        self.eval_s = float(ck.get("eval_s", 0.0))
        self.t_start = time.perf_counter()

    # --- the loop -----------------------------------------------------------------------------------
    def checkpoint_due(self, next_ckpt: int) -> bool:
        if self.out_of_time():
            self.stop_requested = True
        return self.step >= next_ckpt or self.step >= self.cfg.td3.total_steps or self.stop_requested

    # hooks of the loop: a learner other than TD3 (SHACTrainer) overrides these four
    bar_prefix = ""

    def start_episodes(self) -> None:
        """The run's first reset (a resumed run continues where its checkpoint left off)."""
        if self.step == 0 and self.obs is None and self.episode == 0:
            self._reset(seed=train_seed(self.cfg.seed))

    def iteration(self) -> None:
        """One vector step: collect and update. When every env's episode has just ended, or a
        PyBullet run reached its total (its episodes end there: a longer run starts new ones),
        the episodes restart at the next iteration (``obs = None``)."""
        if self.obs is None:
            self._reset()
        before = self.step
        self.collect_step()
        self.update(before)
        if bool(self.autoreset.all()) or (self.step >= self.cfg.td3.total_steps and not self.env.checkpoint_anytime):
            self.obs = None

    def checkpointable(self) -> bool:
        """PyBullet's state is saved between episodes only; the twin's at any step."""
        return self.obs is None or self.env.checkpoint_anytime

    def train(self) -> None:
        cfg, total = self.cfg, self.cfg.td3.total_steps
        self.write_reference()
        if self.logger:
            self.logger.start(self)
        self.start_episodes()
        if self.step >= total:
            return
        next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        # disable=None: no bar when stderr is not a terminal (logs, tests), so errors stay one line
        desc = f"{self.bar_prefix}{cfg.actor}/{Path(cfg.robot).stem}"
        self.bar = tqdm(total=total, initial=self.step, desc=desc, unit="step", disable=None)
        self.rate_from = (self.step, time.perf_counter())  # where the progress line's rate is measured from
        with self.bar:
            while True:
                before = self.step
                self.iteration()
                # the evaluation at the total comes with the last checkpoint, below
                if self.step // cfg.eval_every > before // cfg.eval_every and self.step < total:
                    self.evaluate()
                    self.bar.set_postfix(self.last_eval, refresh=False)
                self.bar.update(min(self.step, total) - min(before, total))
                self.progress_line(before)
                if self.checkpointable() and self.checkpoint_due(next_ckpt):
                    if (self.step >= total or self.out_of_time()) and not self.evaluated_at(self.step):
                        self.evaluate()
                    self.save()
                    next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                    if self.step >= total or self.stop_requested:
                        return

    def updates_start(self) -> int:
        """The step from which every step also trains (TD3: after the random warm-up, whose steps
        cost a fraction of a training step's and would make an ETA far too short)."""
        return self.cfg.td3.warmup_steps

    def progress_line(self, before: int) -> None:
        """Without a terminal (a log file, a study worker) the bar is off: one stdout line per 10 %,
        with the rate and ETA of the training steps only (measured from the end of the warm-up)."""
        total, start = self.cfg.td3.total_steps, self.updates_start()
        if before < start <= self.step:
            self.rate_from = (self.step, time.perf_counter())
        if not self.bar.disable or self.step * 10 // total == before * 10 // total:
            return
        done, since = self.step - self.rate_from[0], time.perf_counter() - self.rate_from[1]
        rate = done / since if since > 0 and done > 0 else 0.0
        if self.step < start:
            eta, shown = "after the warm-up", "warm-up"
        else:
            eta, shown = (f"{(total - self.step) / rate / 60:.1f} min", f"{rate:.0f} step/s") if rate else ("?", "—")
        evals = "  ".join(f"{k} {v:.3g}" for k, v in self.last_eval.items())
        print(f"{self.cfg.actor}: step {self.step}/{total}  {shown}  ETA {eta}  {evals}", flush=True)

    def close(self) -> None:
        self.env.close()
        for e in [self.eval_env, *self.other_envs]:
            if e is not None:
                e.close()
        if self.logger:
            self.logger.close()


class SHACTrainer(Trainer):
    """The run of ``algo = "shac"``: the schedule of :class:`Trainer` with one SHAC window (h·E
    transitions, one actor step, the critic fit; ``agents.shac``) per iteration. The twin holds the
    episodes' whole state, so ``obs``/``autoreset`` stay unused and every window boundary can be
    checkpointed; the agent's state dict holds its generator and running returns."""

    def __init__(self, cfg: RunConfig, run_dir: Path, env, agent: SHAC, evaluate_fn, reference_fn=None,
                 logger=None, extra_payload=None, spec=None, prior=None, eval_env=None):  # fmt: skip
        super().__init__(cfg, run_dir, env, agent, None, evaluate_fn, reference_fn, logger, extra_payload,
                         spec, prior, eval_env)  # fmt: skip

    bar_prefix = "shac "

    def updates_start(self) -> int:
        return 0  # every window trains: no warm-up

    def start_episodes(self) -> None:
        if self.step == 0 and self.agent.windows == 0:  # the one reset: SHAC continues the episodes itself
            self.env.reset(seed=train_seed(self.cfg.seed))

    def iteration(self) -> None:
        """One SHAC window; its finished episodes go to episodes.jsonl as TD3's do."""
        progress = min(self.step / self.cfg.td3.total_steps, 1.0)  # the learning-rate decay's clock
        stats = self.agent.learn(self.env, progress=progress)
        self.step += stats["env_steps"]
        self.last_losses = {k: stats[k] for k in SHAC_LOSSES if k in stats}
        if stats["episodes"]:
            self.episode += stats["episodes"]
            row = {"step": self.step, "episode": self.episode, "return": stats["return"]}
            row |= {"episodes": stats["episodes"]} | self.last_losses
            append_jsonl(self.run_dir / "episodes.jsonl", row)
            if self.logger:
                self.logger.scalars(self.step, row)

    def checkpointable(self) -> bool:
        return True  # every window boundary


SHAC_LOSSES = ("actor_loss", "critic_loss", "grad_norm", "value", "preact_abs")


# --- wiring: the real env, agent and evaluation of a RunConfig ----------------------------------------
def resolve_specs(cfg: RunConfig, robot_overrides: dict | None = None) -> list[robots.RobotSpec]:
    """The run's robots (one, or several for a robot-agnostic actor): the specs recorded in its
    config, else resolved from ``cfg.robot`` (comma-separated names or URDFs, + overrides)."""
    if cfg.robot_spec is not None:
        recorded = cfg.robot_spec if isinstance(cfg.robot_spec, list) else [cfg.robot_spec]
        return [robots.RobotSpec.from_dict(d) for d in recorded]
    return resolve_robots(cfg.robot, **(robot_overrides or {}))


def resolve_config(cfg: RunConfig, robot_overrides: dict | None = None) -> RunConfig:
    """``cfg`` with its robot spec(s) and prior preset fixed (what config.json records)."""
    specs = [s.pinned() for s in resolve_specs(cfg, robot_overrides)]  # each URDF by sha256 (issue 30)
    recorded = [s.to_dict() for s in specs] if len(robot_names(cfg.robot)) > 1 else specs[0].to_dict()
    preset = resolve_prior_preset(cfg, specs[0]) if len(specs) == 1 else ("urdf" if cfg.prior == "auto" else cfg.prior)
    return replace(cfg, robot_spec=recorded, prior=preset)


def resolve_prior_preset(cfg: RunConfig, spec: robots.RobotSpec) -> str:
    if cfg.prior == "auto":
        return "paper" if cfg.preset == "paper" and spec.name == "iiwa" and cfg.actor in ACTORS else "urdf"
    return cfg.prior


def read_reference(run_dir: Path) -> dict | None:
    """reference.json of a run, or None when it is missing or unreadable (it is rewritten then)."""
    ref = read_json(run_dir / "reference.json")
    return ref if isinstance(ref, dict) and isinstance(ref.get("success"), dict) else None


def memory_bytes(device: str) -> int | None:
    """Physical memory of ``device`` (the GPU's own, or this machine's RAM), if known."""
    if device.startswith("cuda"):
        return torch.cuda.get_device_properties(torch.device(device)).total_memory
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return None


def load_actor(agent: TD3 | SHAC, state: dict, source: str) -> None:
    """Start ``agent``'s actor (and TD3's target actor) from ``state`` (``--init-from``)."""
    nets = [agent.actor] + ([agent.actor_target] if hasattr(agent, "actor_target") else [])
    try:
        for net in nets:
            net.load_state_dict(state)
    except (RuntimeError, TypeError, KeyError) as exc:
        raise StructPriorError(f"--init-from {source}: its actor does not fit this run's ({first_line(exc)})") from None


def load_value_critic(agent: SHAC, state: dict, source: str) -> None:
    """Start a SHAC ``agent``'s value critic, its target and the observation statistics the critic
    reads from another SHAC run's agent ``state`` (``--init-from`` between SHAC runs)."""
    try:
        agent.load_critic(state)
    except ValueError as exc:
        raise StructPriorError(f"--init-from {source}: its value critic does not fit this run's ({first_line(exc)})") from None


def check_buffer_fits(cfg: RunConfig, state_dim: int, action_dim: int) -> None:
    """Refuse a replay buffer larger than the device's memory (it is allocated whole, up front)."""
    need = cfg.td3.buffer_size * (2 * state_dim + action_dim + 2) * 4
    have = memory_bytes(cfg.device)
    if have is not None and need > 0.8 * have:
        raise StructPriorError(
            f"td3.buffer_size {cfg.td3.buffer_size} needs {need / 2**30:.1f} GiB for the replay buffer, "
            f"more than {cfg.device} has ({have / 2**30:.1f} GiB); lower td3.buffer_size"
        )


def build_agent(cfg: RunConfig, prior: StructuralPrior, layout: ObsLayout, a_max: float,
                action_dim: int | None = None) -> TD3 | SHAC:  # fmt: skip
    """The run's learner: TD3 (actor + twin critics) or SHAC (actor + its value critic); actions
    have ``action_dim`` entries (default the prior's N; the robot-agnostic actor's: MAX_JOINTS)."""
    torch.manual_seed(cfg.seed)
    actor = make_actor(cfg.actor, prior, cfg.net, a_max, layout)
    if cfg.algo == "shac":
        return SHAC(actor, layout.dim, cfg.shac, cfg.device, seed=cfg.seed)
    critic = TwinCritic(layout.dim, action_dim or prior.n, cfg.net.critic_hidden)
    return TD3(actor, critic, a_max, cfg.td3, cfg.device)


def build_trainer(cfg: RunConfig, run_dir: Path, logger: TrainLogger | None = None) -> Trainer:
    """The real thing: vector env of ``cfg.sim``, TD3 with ``cfg.actor``, evaluation in PyBullet."""
    if cfg.robot_spec is None or cfg.prior == "auto":
        raise StructPriorError("build_trainer needs a resolved config (robot_spec and prior set; see tools.train)")
    if cfg.actor in AGNOSTIC_ACTORS:
        return build_agnostic_trainer(cfg, run_dir, logger)
    spec = robots.RobotSpec.from_dict(cfg.robot_spec)
    _, prior = spec_chain_and_prior(spec, cfg.prior)
    layout = observation_layout(cfg.task, prior.n)
    shac = cfg.algo == "shac"
    if not shac:
        check_buffer_fits(cfg, layout.dim, prior.n)
    env = make_vector_env(cfg.sim, spec, cfg.num_envs, cfg.task, cfg.device, cfg.compile)
    try:
        agent = build_agent(cfg, prior, layout, env.a_max)
        buffer = None if shac else ReplayBuffer(layout.dim, prior.n, cfg.td3.buffer_size, cfg.device)
    except RuntimeError as exc:  # torch's allocation failure: CPU "can't allocate", CUDA "out of memory"
        env.close()
        if "alloc" not in str(exc) and "out of memory" not in str(exc):
            raise
        raise StructPriorError(
            f"not enough memory for this run's networks and replay buffer ({first_line(exc)}); "
            "lower the net.* sizes or td3.buffer_size"
        ) from None
    if cfg.compile and not shac:
        agent.compile()
    eval_env = TrackingEnv(spec, cfg.task)  # evaluation always runs in PyBullet

    def evaluate_fn(policy):
        return run_episodes(eval_env, policy, cfg.eval_episodes)

    def reference_fn():
        dls = DLSController.for_env(eval_env)
        summary = summarize(r.metrics() for r in run_episodes(eval_env, dls, cfg.eval_episodes))
        return {"policy": "dls", "episodes": cfg.eval_episodes, **summary}

    extra = {"prior": prior.to_dict(), "layout": layout.to_dict(), "a_max": env.a_max}
    if shac:
        return SHACTrainer(cfg, run_dir, env, agent, evaluate_fn, reference_fn, logger, extra, spec, prior, eval_env)
    return Trainer(cfg, run_dir, env, agent, buffer, evaluate_fn, reference_fn, logger, extra, spec, prior, eval_env)


def agnostic_parts(cfg: RunConfig) -> tuple[list[robots.RobotSpec], list[StructuralPrior]]:
    specs = resolve_specs(cfg)
    return specs, [spec_chain_and_prior(spec, cfg.prior)[1] for spec in specs]


def build_agnostic_trainer(cfg: RunConfig, run_dir: Path, logger: TrainLogger | None = None) -> Trainer:
    """A robot-agnostic actor (method §11) on one or several arms: their twins in one vector env, or
    (TD3, ``sim`` pybullet) their PyBullet envs round-robin; evaluation on each arm's PyBullet env
    (mean and per-robot metrics in metrics.jsonl)."""
    specs, priors = agnostic_parts(cfg)
    if cfg.sim == "pybullet":
        env = MultiRobotPyBulletEnv(specs, priors, cfg.num_envs, cfg.task)
    else:
        env = MultiRobotTwinEnv(specs, priors, cfg.num_envs, cfg.task, cfg.device)
    layout, shac = env.layout, cfg.algo == "shac"
    try:
        if not shac:
            check_buffer_fits(cfg, layout.dim, env.n)
        agent = build_agent(cfg, priors[0], layout, 1.0, env.n)
        buffer = None if shac else ReplayBuffer(layout.dim, env.n, cfg.td3.buffer_size, cfg.device)
    except BaseException:
        env.close()
        raise
    eval_envs = [TrackingEnv(spec, cfg.task) for spec in specs]
    tables = [RobotTable(prior, e.layout, e.a_max, TorchArm(spec.urdf, spec.base, spec.ee))
              for prior, e, spec in zip(priors, eval_envs, specs)]  # fmt: skip

    def evaluate_fn(policy):
        episodes = []
        for spec, e, table in zip(specs, eval_envs, tables):
            for rec in run_episodes(e, UniversalPolicy(policy.actor, table, policy.device), cfg.eval_episodes):
                rec.robot = spec.name
                episodes.append(rec)
        return episodes

    def reference_fn():
        per = {}
        for spec, e in zip(specs, eval_envs):
            per[spec.name] = summarize(r.metrics() for r in run_episodes(e, DLSController.for_env(e), cfg.eval_episodes))
        pooled = {k: {"mean": float(np.mean([p[k]["mean"] for p in per.values()])),
                      "std": float(np.mean([p[k]["std"] for p in per.values()]))} for k in next(iter(per.values()))}  # fmt: skip
        return {"policy": "dls", "episodes": cfg.eval_episodes, **pooled, "per_robot": per}

    extra = {"prior": priors[0].to_dict(), "layout": layout.to_dict(), "a_max": 1.0}
    args = (evaluate_fn, reference_fn, logger, extra, specs[0], priors[0], eval_envs[0])
    trainer = SHACTrainer(cfg, run_dir, env, agent, *args) if shac else Trainer(cfg, run_dir, env, agent, buffer, *args)
    trainer.other_envs = eval_envs[1:]
    return trainer
