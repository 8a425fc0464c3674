"""The trainer's schedule with a fake vector env and a fake agent: no physics, no networks, < 1 s.

Checks warm-up, updates per transition, evaluation and checkpoint cadence, next-step autoreset
bookkeeping, and that a run stopped at a checkpoint and resumed repeats the uninterrupted one.
"""

from __future__ import annotations

import json
import gymnasium as gym
import numpy as np
import pytest
import torch

from agents import ReplayBuffer
from agents.learner import TD3Learner
from agents.loop import TrainingLoop
from structprior.errors import StructPriorError
from tools.config import preset
from tools.trainer import evaluation_row

N, D = 2, 5


class FakeVectorEnv:
    """E envs whose episodes last ``horizon`` steps; obs = [t, env id, step count, 0, 0]."""

    checkpoint_anytime = False
    torch_native = True

    def __init__(self, num_envs: int, horizon: int):
        self.num_envs, self.horizon = num_envs, horizon
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (N,))
        self.t = torch.zeros(num_envs)
        self.resets = 0
        self.steps = 0
        self.rng_state = 0

    def _obs(self):
        return torch.stack([self.t, torch.arange(self.num_envs) * 1.0, torch.full_like(self.t, self.steps)], -1).repeat(
            1, 2
        )[:, :D]

    def reset(self, seed=None):
        self.resets += 1
        self.rng_state = seed if seed is not None else self.rng_state + 1
        self.t[:] = 0
        return self._obs(), {}

    def step(self, a):
        self.steps += 1
        self.t += 1
        done = self.t >= self.horizon
        return self._obs(), a.sum(-1), torch.zeros_like(done), done, {}

    def state_dict(self):
        return {"rng_state": self.rng_state, "steps": self.steps}

    def load_state_dict(self, d):
        self.rng_state, self.steps = d["rng_state"], d["steps"]

    def close(self):
        pass


class FakeAgent:
    """Counts calls; its 'weights' are a running sum of the sampled batches (so resume is checkable)."""

    device = torch.device("cpu")

    def __init__(self):
        self.updates, self.explored, self.random = 0, 0, 0
        self.critic_only = 0  # updates asked to leave the actor alone (td3.critic_warmup_steps)
        self.actor = torch.nn.Linear(D, N)
        self.w = torch.zeros(())

    def random_actions(self, batch, n, gen):
        self.random += 1
        return torch.rand(batch, n, generator=gen) * 2 - 1

    def explore(self, s, gen):
        self.explored += 1
        return torch.rand(s.shape[0], N, generator=gen) * 0.1

    def update(self, batch, gen, actor=True):
        self.updates += 1
        self.critic_only += not actor
        self.w = self.w + batch[0].sum() + batch[2].sum()
        return {"critic_loss": float(self.w)}

    def state_dict(self):
        return {"w": self.w.clone(), "updates": self.updates}

    def load_state_dict(self, d):
        self.w, self.updates = d["w"].clone(), d["updates"]


class FakeEpisode:
    def metrics(self):
        return {"success": 1.0, "rmse": 0.01}


def make(tmp_path, E=4, horizon=10, total=200, **over):
    cfg = preset(
        "quick",
        num_envs=E,
        total_steps=total,
        warmup_steps=40,
        train_every=2,
        updates_per_round=3,
        batch_size=8,
        eval_every=100,
        checkpoint_every=60,
        eval_episodes=1,
        **over,
    )
    evals = []

    def evaluate_fn(policy):
        evals.append(policy.name)
        episodes = [FakeEpisode()]
        return evaluation_row(episodes), episodes

    env, agent = FakeVectorEnv(E, horizon), FakeAgent()
    learner = TD3Learner(agent, env, ReplayBuffer(D, N, 10_000), cfg.td3, cfg.seed)
    trainer = TrainingLoop(cfg, tmp_path, env, learner, evaluate_fn, train_seed=7)
    return trainer, env, agent, evals


def read_steps(path):
    import json

    return [json.loads(ln)["step"] for ln in path.read_text().splitlines()]


def test_schedule(tmp_path):
    trainer, env, agent, evals = make(tmp_path)
    trainer.train()
    # transitions: E=4 per real vector step; episodes of 10 steps, one reset between them
    assert trainer.step == 200 and trainer.learner.buffer.size == 200
    assert env.resets == 200 // 40  # one reset per 10-step round of 4 envs
    assert agent.random == 10 and agent.explored == 40  # random until 40 transitions, then explore
    # updates per transition = updates_per_round / train_every = 1.5, after warm-up only
    assert agent.updates == (200 - 40) * 3 // 2
    assert read_steps(tmp_path / "metrics.jsonl") == [100, 200] and len(evals) == 2
    assert read_steps(tmp_path / "episodes.jsonl") == [40, 80, 120, 160, 200]
    assert trainer.episode == 20


def test_evaluations_every_interval_of_training_time(tmp_path, monkeypatch):
    # a clock of 0.1 s per transition, and 5 s per evaluation that train_s must not count: with
    # eval_every_s = 6 the held-out evaluations fall at 6, 12 and 18 training seconds (steps 60, 120,
    # 180; transitions come 4 at a time) and at the end, whatever eval_every says
    import types

    import agents.loop

    trainer, _, agent, evals = make(tmp_path, eval_every_s=6.0)
    spent = {"eval": 0.0}
    monkeypatch.setattr(agents.loop, "time", types.SimpleNamespace(perf_counter=lambda: spent["eval"] + trainer.step * 0.1))
    trainer.t_start = 0.0  # the session starts at the fake clock's zero
    inner = trainer.evaluate_fn

    def slow_evaluate(policy):
        spent["eval"] += 5.0
        return inner(policy)

    trainer.evaluate_fn = slow_evaluate
    trainer.train()
    rows = [json.loads(ln) for ln in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [60, 120, 180, 200] and len(evals) == 4
    assert [round(r["train_s"], 6) for r in rows] == [6.0, 12.0, 18.0, 20.0]
    assert [round(r["wall_s"] - r["train_s"], 6) for r in rows] == [5.0, 10.0, 15.0, 20.0]
    (tmp_path / "steps").mkdir()
    by_steps, _, agent_steps, _ = make(tmp_path / "steps")  # eval_every = 100: the training itself is the same
    by_steps.train()
    assert agent_steps.updates == agent.updates and torch.equal(agent_steps.w, agent.w)


def test_eval_every_s_is_checked():
    with pytest.raises(StructPriorError, match="eval_every_s"):
        preset("quick", eval_every_s=-1.0)


def test_critic_warmup_holds_the_actor_for_its_steps(tmp_path):
    # warm-up 40 transitions, then 40 of critic-only updates: rounds of 3 updates per 2 transitions
    trainer, _, agent, _ = make(tmp_path, critic_warmup_steps=40)
    trainer.train()
    assert agent.updates == (200 - 40) // 2 * 3
    assert agent.critic_only == 40 // 2 * 3  # the vector steps that end at 44 … 80 (step ≤ 80)


def test_checkpoints_wait_for_episode_ends_without_mid_episode_state(tmp_path, monkeypatch):
    trainer, *_ = make(tmp_path, horizon=25)  # checkpoint due at 60, 120, …; episodes end every 100
    saved = []
    monkeypatch.setattr(trainer, "save", lambda: saved.append(trainer.step))
    trainer.train()
    assert saved == [100, 200]  # the first boundary after each due step, and the end


def test_twin_like_env_checkpoints_mid_episode(tmp_path, monkeypatch):
    trainer, env, *_ = make(tmp_path, horizon=25)
    env.checkpoint_anytime = True
    saved = []
    monkeypatch.setattr(trainer, "save", lambda: saved.append(trainer.step))
    trainer.train()
    assert saved == [60, 120, 180, 200]


@pytest.mark.parametrize("stop_at", [60, 120])
def test_stop_and_resume_repeats_the_uninterrupted_run(tmp_path, stop_at):
    ref, *_ = make(tmp_path / "ref")
    (tmp_path / "ref").mkdir()
    ref.train()
    (tmp_path / "cut").mkdir()
    cut, *_ = make(tmp_path / "cut")

    class StopAt:  # a callback that stops the run (returns False) once it passes stop_at
        def scalars(self, step, row):
            return step < stop_at

    cut.callbacks.append(StopAt())
    cut.train()
    assert cut.step < 200
    ck = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)
    again, env, agent, _ = make(tmp_path / "cut")
    again.restore(ck)
    again.train()
    assert again.step == ref.step and torch.equal(agent.w, ref.agent.w) and agent.updates == ref.agent.updates
    assert torch.equal(again.learner.buffer.s[:200], ref.learner.buffer.s[:200])
    assert np.array_equal(
        read_steps(tmp_path / "cut" / "metrics.jsonl"), read_steps(tmp_path / "ref" / "metrics.jsonl")
    )


def test_run_config_round_trips_through_json():
    import json

    from tools.config import RunConfig

    cfg = preset("quick", task_variant="paper", w_goal=0.5, actor_lr=3e-4, num_envs=8)
    back = RunConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and back.task.w_goal == 0.5 and back.td3.actor_lr == 3e-4


@pytest.mark.parametrize("anytime", [False, True])
def test_run_stops_at_exactly_the_steps_asked_for(tmp_path, monkeypatch, anytime):
    """202 steps with 4 envs and 10-step episodes: the last vector step stores 2 of its 4
    transitions, and a PyBullet-like env saves at 202 with its cut episodes closed (obs None)."""
    trainer, env, *_ = make(tmp_path, total=202)
    env.checkpoint_anytime = anytime
    saved = []
    monkeypatch.setattr(trainer, "save", lambda: saved.append((trainer.step, trainer.payload()["loop"]["mid_episode"])))
    trainer.train()
    assert trainer.step == 202 and trainer.learner.buffer.size == 202
    assert saved[-1] == (202, anytime)  # the twin may continue mid-episode; PyBullet starts new episodes
    assert read_steps(tmp_path / "metrics.jsonl")[-1] == 202


def _cut_checkpoint(tmp_path):
    cut, *_ = make(tmp_path, total=120)
    cut.train()
    return torch.load(tmp_path / "checkpoint.pt", weights_only=True)


@pytest.mark.parametrize(
    "edit, words",
    [
        (lambda ck: ck.pop("buffer"), "no buffer"),
        (lambda ck: ck.update(step=-1), "step"),
        (lambda ck: ck.update(torch_rng=torch.zeros(3, dtype=torch.uint8)), "torch_rng"),
        (lambda ck: ck["buffer"].update(size=7), "buffer.size"),
        (lambda ck: ck["buffer"].update(s=torch.zeros(120, D + 1)), "buffer.s"),
        (lambda ck: ck["loop"].update(returns=torch.zeros(9)), "loop.returns"),
        (lambda ck: ck["env"].update(steps="many"), "env.steps"),
    ],
)
def test_restore_refuses_a_checkpoint_that_does_not_fit_before_loading_any(tmp_path, edit, words):
    ck = _cut_checkpoint(tmp_path)
    edit(ck)
    again, env, agent, _ = make(tmp_path, total=200)
    with pytest.raises(StructPriorError, match=words):
        again.restore(ck)
    assert again.step == 0 and agent.updates == 0 and again.learner.buffer.size == 0  # nothing was loaded


def test_progress_line_measures_its_rate_after_the_warm_up(tmp_path, monkeypatch, capsys):
    """The log's ETA counts training steps only: warm-up steps (random actions, no updates) are
    nearly free, and a rate that included them made the ETA several times too short."""
    import agents.loop as trainer_module

    clock = [0.0]
    monkeypatch.setattr(trainer_module.time, "perf_counter", lambda: clock[0])
    trainer, env, agent, _ = make(tmp_path)
    update = agent.update

    def slow_update(*args, **kw):
        clock[0] += 1.0  # one second per update, nothing for anything else
        return update(*args, **kw)

    agent.update = slow_update
    trainer.train()
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("mlp: step") or ": step " in ln]
    by_step = {int(ln.split("step ")[1].split("/")[0]): ln for ln in lines}
    assert "ETA after the warm-up" in by_step[20]
    # from step 40 to 100: 60 transitions, 1.5 updates each = 90 s; 100 steps to go at 2/3 step/s = 2.5 min
    assert "1 step/s  ETA 2.5 min" in by_step[100], by_step[100]
