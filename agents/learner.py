"""Learners: what :class:`agents.loop.TrainingLoop` drives, one iteration at a time.

A learner owns everything that is its own way of learning — TD3 its replay buffer and the
collection of transitions (method §5), SHAC its windows through the twin's gradients (§9) — and
reports each iteration as a :class:`Rollout`. The loop owns what every learner shares: the run's
length, evaluation, logs, checkpoints, the time limit and callbacks.

A learner's checkpointed state is four entries of the run's checkpoint (``agent``, ``buffer``,
``torch_gen``, ``loop``); :meth:`check_state` compares a checkpoint's entries with what this learner
would save itself before :meth:`load_state` loads any of them (a checkpoint is untrusted input).

Both learners take a Gymnasium vector env (``num_envs``, ``single_action_space``, ``reset``,
``step``) with two extra attributes: ``torch_native`` (takes and returns tensors) and
``checkpoint_anytime`` (its state can be saved mid-episode; PyBullet's only between episodes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from agents.buffer import ReplayBuffer
from agents.checkpoint import check_like
from structprior.errors import StructPriorError

SHAC_LOSSES = ("actor_loss", "critic_loss", "grad_norm", "value", "preact_abs")


@dataclass
class Rollout:
    """What one iteration did: transitions collected, episodes finished (their mean return), the
    newest losses."""

    env_steps: int
    episodes: int = 0
    mean_return: float = 0.0
    losses: dict = field(default_factory=dict)


class Learner:
    """The state every learner checkpoints besides its agent: a torch generator and the collection
    loop's per-env state. Subclasses: :class:`TD3Learner`, :class:`SHACLearner`."""

    name = ""  # shown before the progress bar's description
    has_buffer = False

    def __init__(self, agent, env, seed: int):
        self.agent, self.device = agent, agent.device
        self.E = env.num_envs
        self.n = env.single_action_space.shape[0]
        self.obs_dim = int(env.single_observation_space.shape[0]) if hasattr(env, "single_observation_space") else 0
        self._env = env
        self.gen = torch.Generator(device=self.device).manual_seed(seed)
        self.obs: torch.Tensor | None = None  # None: the envs must be reset before the next step
        self.autoreset = torch.zeros(self.E, dtype=torch.bool, device=self.device)
        self.returns = torch.zeros(self.E, device=self.device)
        self.last_losses: dict = {}

    @property
    def actor(self) -> torch.nn.Module:
        return self.agent.actor

    @property
    def checkpoint_anytime(self) -> bool:
        return bool(getattr(self._env, "checkpoint_anytime", False))

    # --- what the loop calls ------------------------------------------------------------------------
    def start(self, env, seed: int) -> None:  # the run's first reset (not a resumed run's)
        raise NotImplementedError

    def iterate(self, env, step: int, total: int) -> Rollout:  # one iteration at ``step`` of ``total``
        raise NotImplementedError

    def updates_start(self) -> int:
        """The step from which every step also trains (what a progress ETA is measured from)."""
        return 0

    def checkpointable(self) -> bool:
        """Whether the run can be saved now (PyBullet's state between episodes only; the twin's always)."""
        return self.obs is None or self.checkpoint_anytime

    def fresh_start(self) -> bool:
        return True

    # --- checkpoint entries -------------------------------------------------------------------------
    def state(self) -> dict:
        mid_episode = self.obs is not None
        return {
            "agent": self.agent.state_dict(),
            "buffer": None,
            "torch_gen": self.gen.get_state(),
            "loop": {
                "mid_episode": mid_episode,
                "obs": self.obs.cpu() if mid_episode else None,
                "autoreset": self.autoreset.cpu(),
                "returns": self.returns.cpu(),
                "last_losses": dict(self.last_losses),
            },
        }

    def check_state(self, ck: dict, step: int, algo: str) -> None:
        """Refuse (StructPriorError) entries this learner could not continue from."""
        fresh = self.state()
        check_like(ck["torch_gen"], fresh["torch_gen"], "torch_gen")
        self._check_loop(ck["loop"], fresh["loop"])
        if not self.has_buffer and ck["buffer"] is not None:
            raise StructPriorError(f"it holds a replay buffer: it is not a {algo} run's")

    def _check_loop(self, loop, fresh: dict) -> None:
        if not isinstance(loop, dict) or set(loop) != set(fresh) or type(loop["mid_episode"]) is not bool:
            raise StructPriorError("its loop state is not this trainer's")
        for k in ("autoreset", "returns"):
            check_like(loop[k], fresh[k], f"loop.{k}")
        if loop["mid_episode"] and not self.checkpoint_anytime:
            raise StructPriorError("it was saved mid-episode, which this simulator cannot continue from")
        obs = torch.empty(self.E, self.obs_dim) if loop["mid_episode"] else None
        check_like(loop["obs"], obs, "loop.obs")
        if not isinstance(loop["last_losses"], dict):
            raise StructPriorError("its loop.last_losses is not a mapping")

    def load_state(self, ck: dict) -> None:
        """Load checked entries (the agent checks its own part before loading any of it)."""
        self.agent.load_state_dict(ck["agent"])
        self.gen.set_state(ck["torch_gen"])
        loop = ck["loop"]
        obs = loop["obs"] if loop["mid_episode"] else None
        self.obs = None if obs is None else torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        self.autoreset = loop["autoreset"].to(self.device)
        self.returns = loop["returns"].to(self.device)
        self.last_losses = dict(loop["last_losses"])


class TD3Learner(Learner):
    """TD3 with its replay buffer and collection, per vector step of E envs:

    1. act: ``agent.random_actions`` while ``step < warmup_steps``, else ``agent.explore(obs)``;
    2. step the vector env; store the transitions of envs that were not autoresetting (Gymnasium's
       next-step autoreset: an env whose episode ended is reset by the next step, which returns its
       first observation and no transition);
    3. ⌊step/train_every⌋ − ⌊before/train_every⌋ rounds of ``updates_per_round`` updates once
       ``step > warmup_steps`` — the same updates per transition for any E and either simulator.

    The last vector step stores only as many transitions as the run has room for, so a run ends at
    exactly its length whatever E."""

    has_buffer = True

    def __init__(self, agent, env, buffer: ReplayBuffer, cfg, seed: int):
        super().__init__(agent, env, seed)
        self.buffer, self.cfg = buffer, cfg  # cfg: agents.config.TD3Config
        self.obs_dim = int(buffer.s.shape[1])

    def start(self, env, seed: int) -> None:
        self._reset(env, seed)

    def fresh_start(self) -> bool:
        return self.obs is None

    def _reset(self, env, seed: int | None = None) -> None:
        obs, _ = env.reset(seed=seed)
        self.obs = self._tensor(obs)
        self.autoreset[:] = False
        self.returns[:] = 0.0

    def _tensor(self, x, dtype=torch.float32) -> torch.Tensor:
        return torch.as_tensor(x, dtype=dtype, device=self.device)

    def _env_step(self, env, a: torch.Tensor):
        a_env = a if getattr(env, "torch_native", False) else a.cpu().numpy()
        obs2, r, term, trunc, _ = env.step(a_env)
        return self._tensor(obs2), self._tensor(r), self._tensor(term, torch.bool), self._tensor(trunc, torch.bool)

    def behaviour_action(self, step: int) -> torch.Tensor:
        if step < self.cfg.warmup_steps:
            return self.agent.random_actions(self.E, self.n, self.gen)
        return self.agent.explore(self.obs, self.gen)

    def updates_start(self) -> int:
        # the random warm-up's steps cost a fraction of a training step's: an ETA from them is far too short
        return self.cfg.warmup_steps

    def iterate(self, env, step: int, total: int) -> Rollout:
        """One vector step: collect and update. When every env's episode has just ended, or a
        PyBullet run reached its total (its episodes end there: a longer run starts new ones), the
        episodes restart at the next iteration (``obs = None``)."""
        if self.obs is None:
            self._reset(env)
        a = self.behaviour_action(step)
        obs2, r, term, trunc = self._env_step(env, a)
        live = ~self.autoreset
        if int(live.sum()) > total - step:
            live = live & (live.cumsum(0) <= total - step)
        k = int(live.sum())
        if k:
            self.buffer.add_batch(self.obs[live], a[live], r[live], obs2[live], term[live])
        self.returns = torch.where(live, self.returns + r, torch.zeros_like(r))
        done = (term | trunc) & live
        finished, losses = self.returns[done], dict(self.last_losses)  # the episode rows' losses: before this update
        self.autoreset = term | trunc
        self.obs = obs2
        self.update(step, step + k)
        if bool(self.autoreset.all()) or (step + k >= total and not self.checkpoint_anytime):
            self.obs = None
        mean = float(finished.mean()) if len(finished) else 0.0
        return Rollout(k, len(finished), mean, losses)

    def update(self, before: int, step: int) -> None:
        td = self.cfg
        if step <= td.warmup_steps:
            return
        rounds = step // td.train_every - before // td.train_every
        actor = step > td.warmup_steps + td.critic_warmup_steps
        for _ in range(rounds * td.updates_per_round):
            losses = self.agent.update(self.buffer.sample(td.batch_size, self.gen), self.gen, actor=actor)
            self.last_losses |= losses  # actor loss only on delayed updates: keep the newest one

    def state(self) -> dict:
        return super().state() | {"buffer": self.buffer.state_dict()}

    def check_state(self, ck: dict, step: int, algo: str) -> None:
        super().check_state(ck, step, algo)
        self._check_buffer(ck["buffer"], step)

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

    def load_state(self, ck: dict) -> None:
        super().load_state(ck)
        self.buffer.load_state_dict(ck["buffer"])


class SHACLearner(Learner):
    """SHAC (method §9): one ``agent.learn(env)`` window of h·E transitions per iteration — one actor
    step and the critic fit — with no replay buffer. The twin holds the episodes' whole state, so
    ``obs``/``autoreset`` stay unused and every window boundary can be checkpointed; the agent's
    state dict holds its own generator and running returns."""

    name = "shac "

    def start(self, env, seed: int) -> None:
        env.reset(seed=seed)  # the one reset: SHAC continues the episodes itself

    def fresh_start(self) -> bool:
        return self.agent.windows == 0

    def checkpointable(self) -> bool:
        return True  # every window boundary

    def iterate(self, env, step: int, total: int) -> Rollout:
        stats = self.agent.learn(env, progress=min(step / total, 1.0))  # progress: the learning-rate decay's clock
        self.last_losses = {k: stats[k] for k in SHAC_LOSSES if k in stats}
        return Rollout(stats["env_steps"], stats["episodes"], stats.get("return", 0.0), self.last_losses)
