"""SHAC (agents/shac.py, method §9): the analytic gradient it relies on, one iteration for every
actor / robot / task, exact resume, and the critic's targets and fit."""

from __future__ import annotations

import io
import math
from dataclasses import replace

import pytest
import torch

import robots
from agents import NetConfig, make_actor
from agents.shac import SHAC, SHACConfig
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.task import make_task
from tools.common import spec_chain_and_prior

TINY = SHACConfig(horizon=4, critic_iterations=2, critic_batches=2, critic_hidden=32)
NET = NetConfig(mlp_hidden=32, gnn_hidden=16, d_model=32, heads=2, ff_dim=32, head_hidden=32)


def setup(robot="iiwa", task="tracking", kind="mlp", E=4, cfg=TINY, seed=0, **task_overrides):
    spec = robots.resolve(robot)
    _, prior = spec_chain_and_prior(spec, "urdf")
    env = KinematicTrackingVectorEnv(spec, E, config=make_task(task, **task_overrides))
    torch.manual_seed(seed)
    actor = make_actor(kind, prior, NET, env.a_max, env.layout)
    agent = SHAC(actor, env.layout.dim, cfg, "cpu", seed=seed)
    env.reset(seed=123)
    return env, agent


def test_window_return_gradient_matches_finite_differences():
    """d(Σ_t r_t)/d(a) through the twin, against central differences, across an episode end.

    The twin keeps its state in float64, but ``step`` returns rewards as float32 (the env's
    contract), so each reward carries a rounding error ≤ 2⁻²⁴|r| ≈ 6e-8 (|r| ≤ 1 here): with
    K = 6 steps and ε = 1e-4, the difference quotient is off by ≤ 6·6e-8/2e-4 ≈ 2e-3, and the
    truncation error ε²f'''/6 of the exp(−50 e) term is of the same order. Hence atol 5e-3, on
    gradients of order 1."""
    cfg = make_task("tracking", episode_steps=3)
    env = KinematicTrackingVectorEnv("iiwa", 2, config=cfg, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    K = 6  # steps 1–3: an episode; step 4: the autoreset; steps 5–6: the next episode
    actions = [(0.6 * torch.rand(2, 7, generator=gen, dtype=torch.float64) - 0.3) for _ in range(K)]

    def ret(acts):
        env.reset(seed=7)
        return sum(env.step(a)[1].double().sum() for a in acts)

    acts = [a.clone().requires_grad_() for a in actions]
    ret(acts).backward()
    assert acts[3].grad.abs().sum() == 0  # the autoreset step's action does nothing
    eps, checked = 1e-4, 0
    for k in (0, 2, 4, 5):
        for env_i, joint in ((0, 1), (1, 3), (1, 6)):
            e = torch.zeros_like(actions[k])
            e[env_i, joint] = eps
            with torch.no_grad():
                plus = ret([a + e if j == k else a for j, a in enumerate(actions)])
                minus = ret([a - e if j == k else a for j, a in enumerate(actions)])
            fd = float(plus - minus) / (2 * eps)
            assert float(acts[k].grad[env_i, joint]) == pytest.approx(fd, abs=5e-3)
            checked += abs(fd) > 1e-2
    assert checked >= 6  # most of the checked derivatives are not trivially zero


@pytest.mark.parametrize("kind", ["mlp", "gt"])
def test_batched_actor_backward_gives_the_window_gradient(kind):
    """batched_actor_grad (the actor's backward once over the window's states, after a backward
    through the twin to the actions) gives the gradient of one backward through the whole window,
    across an episode end, with the pre-tanh penalty and the noise on."""
    cfg = replace(TINY, horizon=6, preact_reg=0.05, noise_std=0.3)
    grads = []
    for batched in (False, True):
        env, agent = setup(kind=kind, E=3, cfg=replace(cfg, batched_actor_grad=batched), episode_steps=4)
        stats = agent.learn(env)
        assert stats["episodes"] >= 1  # the window crossed an episode end
        grads.append([p.grad.clone() for p in agent.actor.parameters()])
    assert sum(float(g.abs().sum()) for g in grads[0]) > 0
    for g0, g1 in zip(*grads):
        torch.testing.assert_close(g1, g0, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("kind", ["mlp", "gnn", "transformer", "gt"])
def test_one_learn_call_changes_every_actor(kind):
    env, agent = setup(kind=kind)
    before = [p.detach().clone() for p in agent.actor.parameters()]
    critic_before = [p.detach().clone() for p in agent.critic.parameters()]
    stats = agent.learn(env)
    for k in ("actor_loss", "critic_loss", "grad_norm", "reward", "value"):
        assert math.isfinite(stats[k]), (k, stats[k])
    assert stats["env_steps"] == TINY.horizon * env.num_envs == agent.env_steps
    assert any(not torch.equal(a, p) for a, p in zip(before, agent.actor.parameters()))
    assert any(not torch.equal(a, p) for a, p in zip(critic_before, agent.critic.parameters()))
    assert all(torch.isfinite(p).all() for p in agent.actor.parameters())
    assert not env.q.requires_grad  # the window's graph is released


@pytest.mark.parametrize("robot", robots.names())
@pytest.mark.parametrize("task", ["paper", "tracking"])
def test_learn_on_every_robot_and_task_across_episode_ends(robot, task):
    """Episodes of 3 steps inside 8-step windows: ends, bootstraps and autoresets mid-window."""
    env, agent = setup(robot, task, cfg=replace(TINY, horizon=8), episode_steps=3)
    for _ in range(2):
        stats = agent.learn(env)
        assert all(math.isfinite(stats[k]) for k in ("actor_loss", "critic_loss", "grad_norm"))
    assert stats["episodes"] > 0 and math.isfinite(stats["return"])


def test_resumed_agent_continues_exactly():
    cfg = replace(TINY, noise_std=0.3, lr_decay_windows=5)  # noise and the lr schedule must resume too
    env_a, a = setup(cfg=cfg, seed=0)
    env_b, b = setup(cfg=cfg, seed=1)  # other initial weights, critic, generator
    for _ in range(2):
        a.learn(env_a)
    buf = io.BytesIO()
    torch.save({"agent": a.state_dict(), "env": env_a.state_dict()}, buf)
    buf.seek(0)
    ck = torch.load(buf, weights_only=False)
    b.load_state_dict(ck["agent"])
    env_b.load_state_dict(ck["env"])
    for _ in range(2):
        assert a.learn(env_a) == b.learn(env_b)
    for pa, pb in zip(a.state_dict()["critic_target"].values(), b.state_dict()["critic_target"].values()):
        assert torch.equal(pa, pb)
    for pa, pb in zip(a.actor.parameters(), b.actor.parameters()):
        assert torch.equal(pa, pb)
    assert torch.equal(a.obs_rms.var, b.obs_rms.var)


def test_a_bad_state_is_refused_before_anything_loads():
    env, a = setup()
    a.learn(env)
    good = a.state_dict()
    w = [p.detach().clone() for p in a.actor.parameters()]
    for bad in ({**good, "windows": -1}, {k: v for k, v in good.items() if k != "critic"}, "nope"):
        with pytest.raises(ValueError):
            a.load_state_dict(bad)
    assert all(torch.equal(x, p) for x, p in zip(w, a.actor.parameters()))


def test_td_lambda_targets():
    """λ = 0: one-step targets r + γV'; λ = 1: discounted rewards to the segment's end plus the
    discounted bootstrap there; a cut (episode end) stops the sum."""
    _, agent = setup()
    h, E, g = 5, 2, 0.9
    r = torch.arange(h * E, dtype=torch.float32).reshape(h, E) / 10
    v = torch.linspace(-1, 1, h * E).reshape(h, E)
    cut = torch.zeros(h, E, dtype=torch.bool)
    cut[-1] = True
    cut[1, 0] = True  # env 0's episode ends at step 1
    agent.cfg = replace(agent.cfg, gamma=g, lam=0.0)
    torch.testing.assert_close(agent.td_lambda(r, v, cut), r + g * v)
    agent.cfg = replace(agent.cfg, lam=1.0)
    G = agent.td_lambda(r, v, cut)
    for e in range(E):
        for i in range(h):
            end = next(j for j in range(i, h) if cut[j, e])
            mc = sum(g ** (j - i) * r[j, e] for j in range(i, end + 1)) + g ** (end - i + 1) * v[end, e]
            assert float(G[i, e]) == pytest.approx(float(mc), rel=1e-5)


def test_critic_fit_lowers_its_loss_on_a_fixed_window():
    env, agent = setup(cfg=replace(TINY, critic_iterations=1, critic_batches=1, critic_lr=1e-2))
    s = env.obs().repeat(8, 1) + 0.1 * torch.randn(32, env.layout.dim, generator=torch.Generator().manual_seed(0))
    y = s[:, :3].sum(-1) * 5.0  # a smooth target of the state
    norm = agent.obs_rms.snapshot()
    losses = [agent.fit_critic(s, y, norm) for _ in range(40)]
    assert losses[-1] < 0.2 * losses[0]


def test_stagger_spreads_the_episode_clocks():
    env, agent = setup(E=16)
    agent.stagger(env)
    assert len(set(env.t.tolist())) > 8 and int(env.t.max()) < env.cfg.episode_steps
    torch.testing.assert_close(env.goal, env.p)  # the cut-short first episodes hold still
    _, _, _, trunc, _ = env.step(torch.zeros(16, 7))
    assert bool(trunc[env.t == env.cfg.episode_steps].all())


def test_config_is_checked():
    with pytest.raises(ValueError):
        SHACConfig(horizon=0)
    with pytest.raises(ValueError):
        SHACConfig(betas=(0.9, 1.5))
    assert SHACConfig.from_dict(SHACConfig().to_dict()) == SHACConfig()


class _PlainActor(torch.nn.Module):
    """An actor without ``preact``: SHAC adds its noise after the output and clips."""

    def __init__(self, dim: int, n: int, a_max: float):
        super().__init__()
        self.lin, self.a_max = torch.nn.Linear(dim, n), a_max

    def forward(self, s):
        return self.a_max * torch.tanh(self.lin(s))


@pytest.mark.parametrize(
    "overrides", [dict(policy_feedback_grad=True, bootstrap_grad=0.5, noise_std=0.0), dict(bootstrap_grad=0.0)]
)
def test_the_other_gradient_paths_and_a_plain_actor(overrides):
    env, agent = setup(cfg=replace(TINY, **overrides))
    assert math.isfinite(agent.learn(env)["grad_norm"])
    plain = SHAC(_PlainActor(env.layout.dim, 7, env.a_max), env.layout.dim, replace(TINY, **overrides))
    w = plain.actor.lin.weight.detach().clone()
    assert math.isfinite(plain.learn(env)["actor_loss"]) and not torch.equal(w, plain.actor.lin.weight)


def test_agents_layer_imports_no_envs_or_tools():
    import ast
    from pathlib import Path

    tree = ast.parse((Path(__file__).resolve().parents[1] / "agents" / "shac.py").read_text())
    names = [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    names += [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module]
    assert not [m for m in names if m.split(".")[0] in ("envs", "tools", "benchmarks")]
