"""The training loop, one for any learner (:mod:`agents.learner`): iterations until the run's
length, held-out evaluations, logs, checkpoints, exact resume, a time limit and callbacks.

Per iteration the learner collects and learns (TD3: one vector step and its updates; SHAC: one
window) and says how many transitions it took; ``step`` counts them. Then:

1. evaluate when ``step`` crosses a multiple of ``eval_every`` (and at the end) — or, when
   ``eval_every_s`` > 0, when the training seconds (``train_s``) cross a multiple of it, so that
   learners of different step rates are compared at the same interval of training time;
2. when the learner can be saved (:meth:`Learner.checkpointable`) and a checkpoint is due — every
   ``checkpoint_every`` transitions, at the end, on a stop request or past the time limit — save.

A run ends at exactly ``total_steps`` for TD3 (a SHAC run at the first window boundary at or past
it). A run killed at any moment and resumed from its last checkpoint ends bit-identical to an
uninterrupted one (same device): the checkpoint holds networks, optimisers, buffer, every random
state, the learner's loop state and the env's. A checkpoint read back is untrusted:
:meth:`TrainingLoop.restore` compares every entry with what this run would save itself and refuses
one that does not fit before it loads any of it.

Callbacks (as in Stable-Baselines3): objects with any of ``start(loop)``, ``scalars(step, row)``,
``evaluation(step, loop, row, episode)`` and ``close()``; one that returns ``False`` from
``scalars`` or ``evaluation`` stops the run at its next checkpoint (``tools.viz_train.TrainingRecorder``
is one). Setting ``stop_requested`` does the same (``train`` does on SIGINT/SIGTERM).

Time: ``wall_s`` in metrics.jsonl is the run's wall-clock so far (all sessions), ``train_s`` the
same without evaluations and the reference controller; ``time_limit_s`` stops a session, with a
checkpoint, once its training seconds pass it.

``cfg`` is the run's configuration (``tools.config.RunConfig``): the loop reads ``total_steps``,
``eval_every``, ``eval_every_s`` (0 when absent), ``checkpoint_every``, ``actor``, ``robot`` and ``to_dict()`` from it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tqdm import tqdm

from agents.checkpoint import CHECKPOINT_NAME, check_like, first_line, non_finite, save_checkpoint
from agents.learner import Learner
from agents.policy import ActorPolicy
from agents.runlog import append_jsonl, read_json, read_jsonl
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text

CHECKPOINT_KEYS = ("step", "episode", "agent", "buffer", "torch_gen", "torch_rng", "env", "loop")


class SecondsSchedule:
    """Evaluations every ``every_s`` training seconds: due when ``train_s`` reaches the next multiple of
    ``every_s`` after the one the schedule was first asked at (a session's start or resume). The one
    rule for this loop and for the SB3 learner (tools.sb3_learner), so both keep the same clock."""

    def __init__(self, every_s: float):
        self.every_s, self.next_s = every_s, None

    def due(self, train_s: float) -> bool:
        first = self.next_s is None
        if first or train_s >= self.next_s:
            self.next_s = (train_s // self.every_s + 1) * self.every_s
            return not first
        return False


class TrainingLoop:
    """The mutable state of one run. ``cfg`` is immutable; env, learner and evaluation are injected
    (``tools.trainer.build_trainer`` wires the real ones), so the schedule is testable with fakes.

    ``evaluate_fn(policy) → (row, episodes)`` runs the held-out episodes: ``row`` the metrics to log
    (means, stds, per-robot means), ``episodes`` their recorders (the first is the rollout callbacks
    see); ``reference_fn() → dict`` the reference controller on the same targets. ``context`` holds
    what callbacks may read besides the loop (``spec``, ``prior``, ``eval_env``).
    """

    def __init__(self, cfg, run_dir: Path, env, learner: Learner, evaluate_fn: Callable, reference_fn=None,
                 callbacks=(), extra_payload: dict | None = None, close_after: tuple = (), **context):  # fmt: skip
        self.cfg, self.run_dir = cfg, Path(run_dir)
        self.env, self.learner = env, learner
        self.evaluate_fn, self.reference_fn = evaluate_fn, reference_fn
        self.callbacks = list(callbacks)
        self.extra_payload = extra_payload or {}
        self.close_after = list(close_after)  # evaluation envs and the like, closed with the loop
        self.spec, self.prior, self.eval_env = context.get("spec"), context.get("prior"), context.get("eval_env")
        self.seed_of_first_reset = context.get("train_seed")
        self.step = 0  # transitions collected
        self.episode = 0  # episodes finished
        self.last_eval: dict = {}
        self.stop_requested = False
        self.saved_step: int | None = None  # step of the newest checkpoint on disk
        self.t_start = time.perf_counter()
        self.wall_before = 0.0  # wall seconds of earlier sessions of this run (resume)
        self.eval_s = 0.0  # of all sessions: evaluations and the reference controller
        self.eval_s_session = 0.0
        self.time_limit_s: float | None = None  # training seconds of this session (train --minutes)
        every_s = getattr(cfg, "eval_every_s", 0.0)
        self.seconds_schedule = SecondsSchedule(every_s) if every_s > 0 else None  # None: by eval_every steps
        self.bar = None

    @property
    def actor(self) -> torch.nn.Module:
        return self.learner.actor

    @property
    def agent(self):
        return self.learner.agent

    # --- callbacks ------------------------------------------------------------------------------------
    def _call(self, name: str, *args) -> None:
        for cb in self.callbacks:
            fn = getattr(cb, name, None)
            if fn is not None and fn(*args) is False:
                self.stop_requested = True

    # --- evaluation -----------------------------------------------------------------------------------
    def evaluate(self) -> dict:
        self.check_finite(self.actor.state_dict())
        t0 = time.perf_counter()
        row, episodes = self.evaluate_fn(ActorPolicy(self.actor, self.learner.device))
        self.actor.train()
        row = {"step": self.step} | row
        self._count_eval(time.perf_counter() - t0)
        row["wall_s"], row["train_s"] = self.wall_s(), self.train_s()
        append_jsonl(self.run_dir / "metrics.jsonl", row)
        self.last_eval = {"success": row["success"], "rmse": row["rmse"]}
        self._call("evaluation", self.step, self, row, episodes[0])  # the first held-out episode doubles as the rollout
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

    # --- time -----------------------------------------------------------------------------------------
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

    # --- persistence ----------------------------------------------------------------------------------
    def payload(self) -> dict:
        return self.extra_payload | self.learner.state() | {
            "config": self.cfg.to_dict(),
            "step": self.step,
            "episode": self.episode,
            "torch_rng": torch.get_rng_state(),
            "env": self.env.state_dict(),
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

    def check_checkpoint(self, ck: dict) -> None:
        """Refuse (one line) a checkpoint whose state this run could not continue from: compared
        entry by entry with what this run would save itself. The agent checks its own part."""
        missing = [k for k in CHECKPOINT_KEYS if k not in ck]
        if missing:
            raise StructPriorError(f"it has no {', '.join(missing)}")
        for k in ("step", "episode"):
            if type(ck[k]) is not int or ck[k] < 0:
                raise StructPriorError(f"its {k} is {ck[k]!r}, not a count")
        check_like(ck["torch_rng"], torch.get_rng_state(), "torch_rng")
        check_like(ck["env"], self.env.state_dict(), "env")
        self.learner.check_state(ck, ck["step"], getattr(self.cfg, "algo", "this"))
        times = (ck.get("wall_s", 0.0), ck.get("eval_s", 0.0))
        if not isinstance(ck.get("last_eval", {}), dict) or not all(type(t) in (int, float) for t in times):
            raise StructPriorError("its last_eval, wall_s or eval_s is not what train saves")

    def restore(self, ck: dict) -> None:
        """Continue from checkpoint ``ck``; refused (StructPriorError, nothing loaded) if it does not fit."""
        self.check_checkpoint(ck)
        try:  # what the checks above cannot see (e.g. a PCG64 state of the right shape but bogus)
            self.learner.load_state(ck)  # agents check their part before loading any
            torch.set_rng_state(ck["torch_rng"])
            self.step, self.episode = int(ck["step"]), int(ck["episode"])
            self.env.load_state_dict(ck["env"])
            self.last_eval = dict(ck.get("last_eval", {}))
            self.wall_before = float(ck.get("wall_s", 0.0))
            self.eval_s = float(ck.get("eval_s", 0.0))
            self.t_start = time.perf_counter()
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise StructPriorError(first_line(exc)) from None
        self.saved_step = self.step

    # --- the loop -------------------------------------------------------------------------------------
    def checkpoint_due(self, next_ckpt: int) -> bool:
        if self.out_of_time():
            self.stop_requested = True
        return self.step >= next_ckpt or self.step >= self.cfg.total_steps or self.stop_requested

    def iteration(self) -> None:
        out = self.learner.iterate(self.env, self.step, self.cfg.total_steps)
        self.step += out.env_steps
        if out.episodes:
            self.episode += out.episodes
            row = {"step": self.step, "episode": self.episode, "return": out.mean_return, "episodes": out.episodes}
            row |= out.losses
            append_jsonl(self.run_dir / "episodes.jsonl", row)
            self._call("scalars", self.step, row)

    def train(self) -> None:
        cfg, total = self.cfg, self.cfg.total_steps
        self.write_reference()
        self._call("start", self)
        if self.step == 0 and self.episode == 0 and self.learner.fresh_start():
            self.learner.start(self.env, self.seed_of_first_reset)  # a resumed run continues where it left off
        if self.step >= total:
            return
        next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        # disable=None: no bar when stderr is not a terminal (logs, tests), so errors stay one line
        desc = f"{self.learner.name}{cfg.actor}/{Path(cfg.robot).stem}"
        self.bar = tqdm(total=total, initial=self.step, desc=desc, unit="step", disable=None)
        self.rate_from = (self.step, time.perf_counter())  # where the progress line's rate is measured from
        with self.bar:
            while True:
                before = self.step
                self.iteration()
                # the evaluation at the total comes with the last checkpoint, below
                if self.evaluation_due(before) and self.step < total:
                    self.evaluate()
                    self.bar.set_postfix(self.last_eval, refresh=False)
                self.bar.update(min(self.step, total) - min(before, total))
                self.progress_line(before)
                if self.learner.checkpointable() and self.checkpoint_due(next_ckpt):
                    if (self.step >= total or self.out_of_time()) and not self.evaluated_at(self.step):
                        self.evaluate()
                    self.save()
                    next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                    if self.step >= total or self.stop_requested:
                        return

    def evaluation_due(self, before: int) -> bool:
        """Whether the iteration that took ``step`` from ``before`` crossed an evaluation: a multiple of
        ``eval_every`` transitions, or of ``eval_every_s`` training seconds when that is set. Only the
        schedule depends on the clock: an evaluation touches no state the training reads."""
        if self.seconds_schedule is None:
            return self.step // self.cfg.eval_every > before // self.cfg.eval_every
        return self.seconds_schedule.due(self.train_s())

    def progress_line(self, before: int) -> None:
        """Without a terminal (a log file, a study worker) the bar is off: one stdout line per 10 %,
        with the rate and ETA of the training steps only (measured from the end of the warm-up)."""
        total, start = self.cfg.total_steps, self.learner.updates_start()
        if before < start <= self.step:
            self.rate_from = (self.step, time.perf_counter())
        if not self.bar.disable or self.step * 10 // total == before * 10 // total:
            return
        done, since = self.step - self.rate_from[0], time.perf_counter() - self.rate_from[1]
        rate = done / since if since > 0 and done > 0 else 0.0
        if self.step < start:
            eta, shown = "after the warm-up", "warm-up"
        else:
            left = max(total - self.step, 0)  # SHAC ends at its window's end, a little past total
            eta, shown = (f"{left / rate / 60:.1f} min", f"{rate:.0f} step/s") if rate else ("?", "—")
        evals = "  ".join(f"{k} {v:.3g}" for k, v in self.last_eval.items())
        print(f"{self.cfg.actor}: step {self.step}/{total}  {shown}  ETA {eta}  {evals}", flush=True)

    def close(self) -> None:
        self.env.close()
        for e in [self.eval_env, *self.close_after]:
            if e is not None:
                e.close()
        self._call("close")


def read_reference(run_dir: Path) -> dict | None:
    """reference.json of a run, or None when it is missing or unreadable (it is rewritten then)."""
    ref = read_json(run_dir / "reference.json")
    return ref if isinstance(ref, dict) and isinstance(ref.get("success"), dict) else None
