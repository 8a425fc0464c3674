"""SHAC (agents/shac.py, method §9) in detail, on a scripted duck-typed env and two one-layer actors:
learn()'s stats by hand, the episode bookkeeping across windows, the noise and the squash of both
actor kinds, the critic's input normalisation and fit, the target's soft update, stagger and the
envs it leaves alone, the checkpoint checks and round trips, and the config's validation."""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from types import SimpleNamespace

import pytest
import torch
from torch import nn

from agents.shac import SHAC, SHACConfig, _scale_grad
from agents.value import RunningMeanStd, ValueCritic
from structprior.errors import StructPriorError

SMALL = SHACConfig(horizon=4, critic_iterations=1, critic_batches=1, critic_hidden=8, stagger=False)


class ScriptEnv:
    """The env contract of agents/shac.py, playing a script: step k of env e pays R[k, e] + coef·a and
    ends as term[k, e] / trunc[k, e] say; next-step autoreset (reward 0, flags False, the action
    ignored); obs = [x, k/10] with x ← x + a (x ← 0 at the autoreset)."""

    def __init__(self, R, term=(), trunc=(), coef=0.5, dtype=torch.float32):
        self.R = torch.as_tensor(R, dtype=torch.float64)
        K, E = self.R.shape
        self.term, self.trunc = torch.zeros(K, E, dtype=torch.bool), torch.zeros(K, E, dtype=torch.bool)
        for k, e in term:
            self.term[k, e] = True
        for k, e in trunc:
            self.trunc[k, e] = True
        self.num_envs, self.coef, self.dtype, self.k = E, coef, dtype, 0
        self.x = torch.zeros(E, dtype=dtype)
        self.needs_reset = torch.zeros(E, dtype=torch.bool)
        self.seen = []

    def obs(self):
        return torch.stack([self.x, torch.full_like(self.x, self.k / 10)], -1)

    def detach(self):
        self.x = self.x.detach()

    def step(self, a):
        self.seen.append(self.obs().detach().clone())
        a, k, reset = a[:, 0].to(self.dtype), self.k, self.needs_reset
        valid = ~reset
        if bool(reset.all()):  # every env starts over: the action plays no part
            x, r = torch.zeros_like(self.x), torch.zeros_like(self.x)
        else:
            x = torch.where(reset, 0.0, self.x + a)
            r = torch.where(valid, self.R[k].to(self.dtype) + self.coef * a, 0.0)
        term, trunc = self.term[k] & valid, self.trunc[k] & valid
        self.x, self.k, self.needs_reset = x, k + 1, term | trunc
        return self.obs(), r, term, trunc, {}


class _Plain(nn.Module):
    """a = a_max tanh(w·s + b), an actor without ``preact``: SHAC adds its noise to the action."""

    def __init__(self, a_max=1.5, w=(0.6, -0.8), b=0.2):
        super().__init__()
        self.a_max = a_max
        self.lin = nn.Linear(2, 1)
        with torch.no_grad():
            self.lin.weight.copy_(torch.tensor([w]))
            self.lin.bias.fill_(b)

    def forward(self, s):
        return self.a_max * torch.tanh(self.lin(s))


class TanhActor(_Plain):
    """The same actor with u = w·s + b exposed as ``preact``: a tanh-bounded actor."""

    def preact(self, s):
        return self.lin(s)


def agent_for(cfg=SMALL, actor=None, seed=0, v_const=None):
    """An agent on 2-d observations; ``v_const``: the target critic returns that constant."""
    torch.manual_seed(seed)  # the critic's initial weights
    agent = SHAC(TanhActor() if actor is None else actor, 2, cfg, "cpu", seed=seed)
    if v_const is not None:
        with torch.no_grad():
            agent.critic_target.body[-1].weight.zero_()
            agent.critic_target.body[-1].bias.fill_(v_const)
    return agent


# --- learn()'s stats by hand -------------------------------------------------------------------------
def reference_window(env_state, script, w, b, cfg, c0, a_max, ep_ret):
    """The window of method §9 in float64 on the script (noise off, λ = 0, a constant V' = c0, the
    reward linear in the action): the stats, the actor's gradient [w_0, w_1, b] and the new state."""
    R, term, trunc, coef = script
    x, k, nr = env_state
    h, E, g, sc = cfg.horizon, len(x), cfg.gamma, cfg.reward_scale
    acc, disc = [0.0] * E, [1.0] * E
    total, rewards, ys, u_med, finished = 0.0, [], [], [], []
    grad = torch.zeros(3, dtype=torch.float64)
    for i in range(h):
        us = []
        for e in range(E):
            s = torch.tensor([x[e], k / 10, 1.0], dtype=torch.float64)
            u = float(w[0] * s[0] + w[1] * s[1] + b)
            t = math.tanh(u)
            a = a_max * t
            us.append(abs(u))
            valid = not nr[e]
            if valid:
                r, x_new, tm, tr = float(R[k, e]) + coef * a, x[e] + a, bool(term[k, e]), bool(trunc[k, e])
            else:
                r, x_new, tm, tr = 0.0, 0.0, False, False
            # dL/da through the reward only (V' is constant, the actor's input is detached)
            g_a = -disc[e] * sc * coef / (h * E) if valid else 0.0
            grad += g_a * a_max * (1 - t * t) * s + cfg.preact_reg * 2 * u * s / (h * E)
            done = tm or tr
            acc[e] += disc[e] * r * sc
            if done or i == h - 1:
                total += acc[e] + g * disc[e] * (0.0 if tm else c0)
            if valid:
                rewards.append(r)
                ys.append(r * sc + g * (0.0 if tm else c0))
            ep_ret[e] += r
            if done:
                finished.append(ep_ret[e])
            if done or not valid:
                ep_ret[e] = 0.0
            if done or i == h - 1 or not valid:
                acc[e], disc[e] = 0.0, 1.0
            else:
                disc[e] *= g
            x[e], nr[e] = x_new, done
        u_med.append(torch.tensor(us).median())
        k += 1
    stats = {
        "actor_loss": -total / (h * E),
        "grad_norm": float(grad.norm()),
        "reward": sum(rewards) / len(rewards),
        "value": sum(ys) / len(ys),
        "env_steps": h * E,
        "preact_abs": float(torch.stack(u_med).median()),
        "episodes": len(finished),
    }
    if finished:
        stats["return"] = sum(finished) / len(finished)
    return stats, (x, k, nr)


def test_learn_stats_by_hand_across_episode_ends_and_windows():
    """Two 4-step windows of 2 envs: env 0 truncates at step 1 (bootstrap), autoresets at 2, and its
    next episode runs across the window boundary into a termination at step 5; env 1 terminates at
    the window's last step and autoresets at the next window's first. Every stat by hand."""
    R = (0.1 * torch.arange(16, dtype=torch.float64).reshape(8, 2) + 0.05).tolist()
    term, trunc = [(5, 0), (3, 1)], [(1, 0)]
    env = ScriptEnv(R, term=term, trunc=trunc, coef=0.5)
    script = (env.R, env.term, env.trunc, env.coef)
    cfg = replace(
        SMALL, gamma=0.9, lam=0.0, reward_scale=2.0, noise_std=0.0, preact_reg=0.1, target_alpha=1.0,
        lr_decay_windows=2, actor_lr=1e-3, critic_lr=2e-3, lr_final=1e-4, stagger=True,
    )  # fmt: skip
    c0 = 0.7
    agent = agent_for(cfg, v_const=c0)
    state, ep_ret = ([0.0, 0.0], 0, [False, False]), [0.0, 0.0]
    lrs = [(1e-3, 2e-3), (1e-3 + (1e-4 - 1e-3) * 0.5, 2e-3 + (1e-4 - 2e-3) * 0.5)]
    episodes = []
    for window in range(2):
        w, b = agent.actor.lin.weight.detach()[0].double().tolist(), float(agent.actor.lin.bias.detach())
        want, state = reference_window(state, script, w, b, cfg, c0, 1.5, ep_ret)
        got = agent.learn(env)
        assert set(got) == set(want) | {"actor_lr", "critic_lr", "critic_loss"}
        for key, v in want.items():
            assert got[key] == pytest.approx(v, rel=1e-5, abs=1e-6), key
        assert type(got["env_steps"]) is int and type(got["episodes"]) is int
        assert (got["actor_lr"], got["critic_lr"]) == pytest.approx(lrs[window], rel=1e-12)
        assert math.isfinite(got["critic_loss"])
        torch.testing.assert_close(agent.ep_return, torch.tensor(ep_ret, dtype=torch.float32))
        episodes.append(got["episodes"])
    assert episodes == [2, 1]
    assert (agent.windows, agent.env_steps) == (2, 16)
    sd = agent.state_dict()
    assert (sd["windows"], sd["env_steps"]) == (2, 16)
    torch.testing.assert_close(sd["ep_return"], agent.ep_return)


def test_a_window_without_episode_ends_and_a_plain_actor():
    """No episode ends: episodes = 0 and no return; an actor without ``preact`` has no saturation
    monitor."""
    env = ScriptEnv([[0.3, -0.1]] * 4)
    stats = agent_for(replace(SMALL, noise_std=0.2), actor=_Plain()).learn(env)
    assert stats["episodes"] == 0
    keys = {"actor_loss", "grad_norm", "reward", "value", "env_steps", "actor_lr", "critic_lr", "critic_loss"}
    assert set(stats) == keys | {"episodes"}


def test_horizon_one_with_one_valid_transition():
    """h = 1, E = 1: the reward stat is that transition's reward; the value its one-step target."""
    env = ScriptEnv([[0.25]], coef=0.0)
    stats = agent_for(replace(SMALL, horizon=1, lam=0.0, gamma=0.5, noise_std=0.3), v_const=2.0).learn(env)
    assert stats["reward"] == pytest.approx(0.25) and stats["value"] == pytest.approx(0.25 + 0.5 * 2.0)
    assert stats["env_steps"] == 1 and stats["episodes"] == 0


def test_an_action_that_reaches_nothing_gets_a_zero_gradient():
    """E = 1, h = 2: the episode truncates at step 0, so step 1 is the autoreset whose action the
    env ignores; the window still learns (its action's gradient is zero), one valid transition."""
    env = ScriptEnv([[0.4], [9.0]], trunc=[(0, 0)], coef=1.0)
    agent = agent_for(replace(SMALL, horizon=2, noise_std=0.0))
    stats = agent.learn(env)
    assert stats["reward"] == pytest.approx(0.4 + 1.5 * math.tanh(0.2), rel=1e-5)
    assert stats["episodes"] == 1 and stats["return"] == pytest.approx(stats["reward"])
    assert math.isfinite(stats["grad_norm"]) and stats["grad_norm"] > 0


def test_learn_takes_float64_envs_and_keeps_its_buffers_float32():
    env = ScriptEnv([[0.1, 0.2]] * 3, trunc=[(1, 0)], dtype=torch.float64)
    agent = agent_for(replace(SMALL, horizon=3))
    stats = agent.learn(env)
    assert math.isfinite(stats["actor_loss"]) and agent.ep_return.dtype == torch.float32


def test_progress_sets_the_learning_rates_at_both_ends_and_between():
    cfg = replace(SMALL, actor_lr=1e-3, critic_lr=3e-3, lr_final=1e-5, lr_decay_windows=1000)
    agent, env = agent_for(cfg), ScriptEnv([[0.1]] * 12)
    for p, want in ((0, (1e-3, 3e-3)), (0.5, (5.05e-4, 1.505e-3)), (1.0, (1e-5, 1e-5))):
        stats = agent.learn(env, progress=p)
        assert (stats["actor_lr"], stats["critic_lr"]) == pytest.approx(want, rel=1e-9)
        assert agent.actor_opt.param_groups[0]["lr"] == stats["actor_lr"]
        assert agent.critic_opt.param_groups[0]["lr"] == stats["critic_lr"]


def test_ep_return_restarts_when_the_number_of_envs_changes():
    agent = agent_for()
    agent.learn(ScriptEnv([[0.1, 0.2]] * 4))
    stats = agent.learn(ScriptEnv([[1.0, 1.0, 1.0]] * 4, trunc=[(3, 0)], coef=0.0))
    assert agent.ep_return.shape == (3,) and stats["return"] == pytest.approx(4.0)


@pytest.mark.parametrize("rewards_scaled", [1.0, 4.0])
def test_episode_returns_are_undiscounted_and_unscaled(rewards_scaled):
    """Three 1-reward steps then a truncation, a restart, two more: the return is 3 at any scale,
    and the running return of the second episode is its sum so far."""
    env = ScriptEnv([[1.0]] * 6, trunc=[(2, 0)], coef=0.0)
    agent = agent_for(replace(SMALL, horizon=6, gamma=0.5, reward_scale=rewards_scaled))
    stats = agent.learn(env)
    assert stats["episodes"] == 1 and stats["return"] == pytest.approx(3.0)
    assert agent.ep_return.tolist() == pytest.approx([2.0])  # step 3 is the autoreset, 4 and 5 pay 1


# --- acting ------------------------------------------------------------------------------------------
def test_act_with_a_tanh_bounded_actor():
    """a = a_max tanh(u + σε), ε the agent generator's first draw; u returned; no noise: ε None."""
    s = torch.tensor([[0.5, 1.0], [-1.0, 0.3], [2.0, -2.0]])
    agent = agent_for(replace(SMALL, noise_std=0.3), seed=5)
    a, u, eps = agent.act(s)
    want_eps = torch.randn((3, 1), generator=torch.Generator().manual_seed(5))
    torch.testing.assert_close(eps, want_eps)
    torch.testing.assert_close(u, agent.actor.preact(s))
    torch.testing.assert_close(a, 1.5 * torch.tanh(agent.actor.preact(s) + 0.3 * want_eps))
    a0, u0, eps0 = agent_for(replace(SMALL, noise_std=0.0)).act(s)
    assert eps0 is None and u0 is not None
    torch.testing.assert_close(a0, agent.actor(s))


def test_act_with_a_plain_actor():
    """No preact: u is None; a = clip(π(s) + σ a_max ε, ±a_max)."""
    s = torch.tensor([[0.5, 1.0], [-1.0, 0.3], [2.0, -2.0], [3.0, 0.0]])
    agent = agent_for(replace(SMALL, noise_std=0.8), actor=_Plain(), seed=2)
    a, u, eps = agent.act(s)
    want_eps = torch.randn((4, 1), generator=torch.Generator().manual_seed(2))
    assert u is None
    torch.testing.assert_close(eps, want_eps)
    torch.testing.assert_close(a, (agent.actor(s) + 0.8 * 1.5 * want_eps).clamp(-1.5, 1.5))


def test_squash_of_both_actor_kinds():
    eps = torch.tensor([0.4, -2.0, 1.0])
    tanh_agent = agent_for(replace(SMALL, noise_std=0.5), actor=TanhActor(a_max=2.0))
    base = torch.tensor([0.3, -1.0, 0.1])
    torch.testing.assert_close(tanh_agent._squash(base, eps), 2.0 * torch.tanh(base + 0.5 * eps))
    torch.testing.assert_close(tanh_agent._squash(base, None), 2.0 * torch.tanh(base))
    plain = agent_for(replace(SMALL, noise_std=0.5), actor=_Plain(a_max=2.0))
    base = torch.tensor([0.2, -1.5, 1.5])  # + σ a_max ε = 0.4, +2, +1: inside, and past both bounds
    eps = torch.tensor([0.4, 2.0, 1.0]) * torch.tensor([1.0, -1.0, 1.0])
    torch.testing.assert_close(plain._squash(base, eps), torch.tensor([0.6, -2.0, 2.0]))
    torch.testing.assert_close(plain._squash(base, None), base)


# --- the critic ----------------------------------------------------------------------------------------
def test_value_with_and_without_the_observation_normaliser():
    s = torch.tensor([[0.5, 1.0], [-1.0, 3.0]])
    norm = (torch.tensor([0.5, -1.0]), torch.tensor([2.0, 0.25]))
    agent = agent_for()
    torch.testing.assert_close(agent.value(agent.critic, s, norm), agent.critic((s - norm[0]) * norm[1]))
    raw = agent_for(replace(SMALL, obs_norm=False))
    torch.testing.assert_close(raw.value(raw.critic, s, norm), raw.critic(s))
    assert not torch.allclose(raw.critic(s), raw.critic((s - norm[0]) * norm[1]))


def test_value_critic_shape_and_width():
    """2 × (Linear → LayerNorm → ELU) → 1, width 128 by default and critic_hidden in SHAC; V of an
    (h, E, D) batch is (h, E)."""
    c = ValueCritic(3)
    linears = [m for m in c.body if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(3, 128), (128, 128), (128, 1)]
    assert c(torch.zeros(4, 5, 3)).shape == (4, 5)
    agent = agent_for(replace(SMALL, critic_hidden=16))
    assert agent.critic.body[0].out_features == 16 == agent.critic_target.body[0].out_features


def test_snapshot_of_a_constant_feature_is_finite():
    rms = RunningMeanStd(2)
    rms.update(torch.tensor([[1.0, 2.0]] * 5))
    with torch.no_grad():
        rms.var.zero_()
    mean, inv = rms.snapshot()
    torch.testing.assert_close(mean, rms.mean.float())
    torch.testing.assert_close(inv, torch.full((2,), 1e4))


def _samples(n):
    g = torch.Generator().manual_seed(n)
    s = torch.randn(n, 2, generator=g)
    return s, 3.0 * s[:, 0] - s[:, 1] + 1.0


@pytest.mark.parametrize(("n", "batches", "iters"), [(3, 4, 2), (7, 3, 3), (1, 2, 2)])
def test_fit_critic_minibatches_passes_and_loss(n, batches, iters):
    """``critic_iterations`` passes over a permutation (the agent's generator) in minibatches of
    ceil(n / critic_batches); one Adam step per minibatch; the returned loss is the last pass's mean
    minibatch MSE (checked against the algorithm run on a copy of the critic)."""
    agent = agent_for(replace(SMALL, critic_iterations=iters, critic_batches=batches, critic_lr=0.05, grad_clip=1e6))
    s, y = _samples(n)
    norm = (torch.tensor([0.1, -0.2]), torch.tensor([1.5, 0.5]))
    critic, gen = copy.deepcopy(agent.critic), torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(critic.parameters(), lr=0.05, betas=agent.cfg.betas)
    bs = math.ceil(n / batches)
    for _ in range(iters):
        perm, losses = torch.randperm(n, generator=gen), []
        for k in range(0, n, bs):
            j = perm[k : k + bs]
            loss = ((critic((s[j] - norm[0]) * norm[1]) - y[j]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
    got = agent.fit_critic(s, y, norm)
    assert got == pytest.approx(sum(losses) / len(losses), rel=1e-4)
    steps = {float(st["step"]) for st in agent.critic_opt.state.values()}
    assert steps == {float(iters * math.ceil(n / bs))}
    for p, q in zip(agent.critic.parameters(), critic.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5)


def test_fit_critic_returns_none_without_a_fit():
    agent = agent_for(replace(SMALL, critic_iterations=2))
    norm = agent.obs_rms.snapshot()
    assert agent.fit_critic(torch.zeros(0, 2), torch.zeros(0), norm) is None
    none = agent_for(replace(SMALL, critic_iterations=0))
    s, y = _samples(4)
    assert none.fit_critic(s, y, norm) is None
    stats = none.learn(ScriptEnv([[0.1]] * 4))
    assert "critic_loss" not in stats and math.isfinite(stats["value"])


def test_target_soft_update_and_observation_statistics():
    """θ' ← α θ' + (1 − α) θ after the fit; obs_rms absorbs the window's h·E observations (only with
    obs_norm); the target critic takes no gradient."""
    env = ScriptEnv([[0.1, -0.3]] * 4, trunc=[(1, 1)])
    agent = agent_for(replace(SMALL, target_alpha=0.2, critic_lr=0.05))
    before = [p.detach().clone() for p in agent.critic_target.parameters()]
    agent.learn(env)
    for old, new, theta in zip(before, agent.critic_target.parameters(), agent.critic.parameters()):
        torch.testing.assert_close(new, 0.2 * old + 0.8 * theta)
        assert not new.requires_grad and new.grad is None
    assert any(not torch.equal(old, new) for old, new in zip(before, agent.critic_target.parameters()))
    seen = torch.cat(env.seen).double()
    assert float(agent.obs_rms.count) == pytest.approx(8 + 1e-4)
    torch.testing.assert_close(agent.obs_rms.mean, seen.mean(0) * 8 / (8 + 1e-4))
    raw = agent_for(replace(SMALL, obs_norm=False))
    raw.learn(ScriptEnv([[0.1, -0.3]] * 4))
    assert float(raw.obs_rms.count) == pytest.approx(1e-4) and not raw.obs_rms.mean.any()


# --- gradient paths ------------------------------------------------------------------------------------
def _grads(cfg, actor_cls=TanhActor):
    env = ScriptEnv([[0.2, -0.1]] * 4, trunc=[(1, 0)], coef=0.7)
    agent = agent_for(replace(cfg, grad_clip=1e6), actor=actor_cls())
    agent.learn(env)
    return torch.cat([p.grad.flatten() for p in agent.actor.parameters()])


def test_policy_feedback_grad_reaches_through_the_actors_input_whatever_batched_says():
    cfg = replace(SMALL, noise_std=0.2)
    g_off = _grads(cfg)
    g_on = _grads(replace(cfg, policy_feedback_grad=True))
    g_on_unbatched = _grads(replace(cfg, policy_feedback_grad=True, batched_actor_grad=False))
    torch.testing.assert_close(g_on, g_on_unbatched)
    assert float((g_on - g_off).abs().max()) > 1e-4


def test_the_preact_penalty_is_for_tanh_bounded_actors_only():
    """A plain actor has no u: preact_reg changes nothing, batched or not."""
    cfg = replace(SMALL, noise_std=0.2, preact_reg=0.5)
    g = _grads(cfg, _Plain)
    torch.testing.assert_close(g, _grads(replace(cfg, batched_actor_grad=False), _Plain))
    torch.testing.assert_close(g, _grads(replace(cfg, preact_reg=0.0), _Plain))


def test_scale_grad_forward_is_x_even_at_infinity():
    x = torch.tensor([math.inf, -math.inf, 1.5, -2.0], requires_grad=True)
    for c in (1.0, 0.0, 0.3):
        assert torch.equal(_scale_grad(x, c).detach(), x.detach()), c
    for c in (1.0, 0.3):
        y = torch.tensor([0.5, -2.0], requires_grad=True)
        (grad,) = torch.autograd.grad(_scale_grad(y, c).sum(), y)
        torch.testing.assert_close(grad, torch.full((2,), c))
    assert not _scale_grad(x, 0.0).requires_grad


# --- stagger -------------------------------------------------------------------------------------------
class ClockEnv:
    """The parts of the twin stagger reads: state_dict / load_state_dict and cfg.episode_steps."""

    def __init__(self, E=16, T=50, keys=("t", "p", "goal", "p0", "needs_reset"), cfg=True, loader=True, busy=False):
        g = torch.Generator().manual_seed(1)
        full = {
            "t": torch.full((E,), 7, dtype=torch.int32),
            "p": torch.randn(E, 3, generator=g),
            "goal": torch.randn(E, 3, generator=g),
            "p0": torch.randn(E, 3, generator=g),
            "needs_reset": torch.zeros(E, dtype=torch.bool),
        }
        full["needs_reset"][3] = busy
        self.state = {k: full[k] for k in keys}
        self.loaded = []
        if cfg:
            self.cfg = SimpleNamespace(episode_steps=T) if cfg is True else cfg
        if loader:
            self.load_state_dict = self.loaded.append

    def state_dict(self):
        return {k: v.clone() for k, v in self.state.items()}


def test_stagger_cuts_each_episode_to_a_random_length_and_holds_still():
    env = ClockEnv(E=16, T=50)
    agent = agent_for(seed=4)
    agent.stagger(env)
    (d,) = env.loaded
    length = 1 + torch.randint(0, 50, (16,), generator=torch.Generator().manual_seed(4))
    assert d["t"].dtype == torch.int32 and torch.equal(d["t"], (50 - length).int())
    assert int(d["t"].min()) >= 0 and int(d["t"].max()) <= 49
    torch.testing.assert_close(d["p"], env.state["p"])
    torch.testing.assert_close(d["goal"], env.state["p"])
    torch.testing.assert_close(d["p0"], env.state["p"])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(loader=False),  # no load_state_dict
        dict(cfg=False),  # no cfg
        dict(cfg=SimpleNamespace()),  # no time limit
        dict(cfg=SimpleNamespace(episode_steps=None)),
        dict(cfg=SimpleNamespace(episode_steps=50.0)),
        dict(keys=("t", "p", "goal", "needs_reset")),  # not the twin's state (no p0)
        dict(busy=True),  # an episode awaits its reset
    ],
)
def test_stagger_leaves_other_envs_alone(kwargs):
    env = ClockEnv(**kwargs)
    agent = agent_for()
    gen = agent.gen.get_state()
    agent.stagger(env)
    assert env.loaded == [] and torch.equal(agent.gen.get_state(), gen)


class ClockScriptEnv(ScriptEnv):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.cfg, self.loaded = SimpleNamespace(episode_steps=20), []

    def state_dict(self):
        E = self.num_envs
        zeros = torch.zeros(E, 3)
        return {"t": torch.zeros(E, dtype=torch.long), "p": zeros, "goal": zeros, "p0": zeros} | {
            "needs_reset": self.needs_reset.clone()
        }

    def load_state_dict(self, d):
        self.loaded.append((self.k, d))


def test_learn_staggers_at_the_first_window_only():
    env = ClockScriptEnv([[0.1, 0.2]] * 8)
    agent = agent_for(replace(SMALL, stagger=True))
    assert agent.windows == 0
    agent.learn(env)
    assert [k for k, _ in env.loaded] == [0]
    agent.learn(env)
    assert len(env.loaded) == 1 and agent.windows == 2
    off = ClockScriptEnv([[0.1, 0.2]] * 4)
    agent_for(replace(SMALL, stagger=False)).learn(off)
    assert off.loaded == []


# --- construction ----------------------------------------------------------------------------------------
def test_construction_defaults_and_optimisers():
    cfg = replace(SMALL, actor_lr=3e-4, critic_lr=7e-3, betas=(0.5, 0.8))
    agent = SHAC(TanhActor(), 2, cfg)
    assert torch.equal(agent.gen.get_state(), torch.Generator().manual_seed(0).get_state())
    assert agent.has_preact and not SHAC(_Plain(), 2, cfg).has_preact
    assert (agent.windows, agent.env_steps, agent.ep_return) == (0, 0, None)
    assert all(not p.requires_grad for p in agent.critic_target.parameters())
    for opt, params, lr in ((agent.actor_opt, agent.actor, 3e-4), (agent.critic_opt, agent.critic, 7e-3)):
        (group,) = opt.param_groups
        assert [id(p) for p in group["params"]] == [id(p) for p in params.parameters()]
        assert group["lr"] == lr and group["betas"] == (0.5, 0.8)


# --- checkpoints ---------------------------------------------------------------------------------------
def _trained():
    agent = agent_for()
    agent.learn(ScriptEnv([[0.1, 0.2]] * 4, trunc=[(1, 0)]))
    return agent


def test_state_dict_round_trip_fresh_and_trained():
    fresh = agent_for(seed=3).state_dict()
    assert fresh["ep_return"] is None and (fresh["windows"], fresh["env_steps"]) == (0, 0)
    other = agent_for(seed=9)
    other.check_state_dict(fresh)
    other.load_state_dict(fresh)
    assert other.ep_return is None and torch.equal(other.gen.get_state(), fresh["gen"])
    trained = _trained()
    d = trained.state_dict()
    assert isinstance(d["ep_return"], torch.Tensor) and torch.equal(d["ep_return"], trained.ep_return)
    d["ep_return"] = torch.tensor([1.25, -0.5], dtype=torch.float64)
    other.load_state_dict(d)
    assert other.ep_return.dtype == torch.float32 and other.ep_return.tolist() == [1.25, -0.5]
    assert (other.windows, other.env_steps) == (1, 8)
    for p, q in zip(other.critic_target.parameters(), trained.critic_target.parameters()):
        assert torch.equal(p, q)


def _refused(d, match):
    agent = agent_for(seed=9)
    before = [p.detach().clone() for p in agent.actor.parameters()]
    with pytest.raises(ValueError, match=match):
        agent.load_state_dict(d)
    assert all(torch.equal(a, p) for a, p in zip(before, agent.actor.parameters()))


def test_check_state_dict_refusals_and_their_messages():
    good = _trained().state_dict()
    _refused("nope", r"^agent state is a str, not a mapping$")
    _refused({k: v for k, v in good.items() if k not in ("critic", "gen")}, r"^agent state has no critic, gen$")
    _refused({**good, "critic": {}}, r"^agent\.critic ")
    _refused({**good, "obs_rms": {}}, r"^agent\.obs_rms ")
    _refused({**good, "actor_opt": {}}, r"^agent\.actor_opt ")
    _refused({**good, "critic_opt": {"state": {}}}, r"^agent\.critic_opt ")
    gen_msg = r"^agent\.gen is not a torch generator state of this device$"
    for g in (good["gen"].tolist(), good["gen"][:-1], good["gen"].float()):
        _refused({**good, "gen": g}, gen_msg)
    for k in ("windows", "env_steps"):
        for bad in (-1, 2.0, True, None):
            _refused({**good, k: bad}, rf"^agent\.{k} must be a count, got {bad!r}$")
    er_msg = r"^agent\.ep_return must be None or a 1-d float tensor$"
    for er in (torch.zeros(2, 1), torch.zeros(2, dtype=torch.long), [0.0, 1.0], torch.tensor(0.5)):
        _refused({**good, "ep_return": er}, er_msg)
    for er in (torch.tensor([0.0, math.nan]), torch.tensor([math.inf, 0.0])):
        _refused({**good, "ep_return": er}, r"^agent\.ep_return holds NaN or inf$")
    agent_for().check_state_dict(good)  # the good state, and counts of 0, pass
    agent_for().check_state_dict({**good, "windows": 0, "env_steps": 0, "ep_return": None})


# --- the config -------------------------------------------------------------------------------------------
def test_config_messages_and_betas():
    with pytest.raises(StructPriorError, match=r"^shac\.horizon must be "):
        SHACConfig(horizon=0)
    with pytest.raises(StructPriorError, match=r"^shac\.target_alpha must be "):
        SHACConfig(target_alpha=1.5)
    msg = r"^shac\.betas must be two numbers in \[0, 1\), got "
    for bad in ((0.5, 0.5, 0.5), (0.5,), ("a", "b"), (0.9, 1.0), (-0.1, 0.5), "ab", 0.9):
        with pytest.raises(StructPriorError, match=msg):
            SHACConfig(betas=bad)
    for given in ([0, 0.5], (0.25, 0.75)):
        betas = SHACConfig(betas=given).betas
        assert type(betas) is tuple and betas == (float(given[0]), float(given[1]))
        assert all(type(b) is float for b in betas)


def test_config_from_dict():
    assert SHACConfig.from_dict({"horizon": 3}) == SHACConfig(horizon=3)
    cfg = SHACConfig.from_dict({"betas": [0.6, 0.9], "gamma": 0.5})
    assert cfg.betas == (0.6, 0.9) and cfg.gamma == 0.5
    assert SHACConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(StructPriorError, match="unknown SHACConfig fields: nope"):
        SHACConfig.from_dict({"nope": 1})
