"""The learners' equations pinned by hand on tiny cases (issue 32): TD3's target with the noise clip,
the action clamp, the twin minimum and the done mask all active; TD3's actor loss with both
regularisers; SHAC's window return with a known value function (truncation bootstraps, termination
does not, the discount restarts after an autoreset); TD(λ) targets; the running observation
statistics; the learning-rate decay; the bootstrap-gradient scale (method §5, §9)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from test_td3 import LinearActor  # π'(s) = s_0 − s_1
from torch import nn

import robots
from agents import TD3, NetConfig, TD3Config, TwinCritic, make_actor
from agents.shac import SHAC, SHACConfig, _scale_grad
from agents.value import RunningMeanStd
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.task import make_task
from tools.common import spec_chain_and_prior


# --- TD3 (method §5) ---------------------------------------------------------------------------------
def linear_twin(q1: list[float], q2: list[float], b1: float = 0.0, b2: float = 0.0) -> TwinCritic:
    """A TwinCritic on [s_0, s_1, a] computing Q_1 = q1·[s, a] + b1 and Q_2 = q2·[s, a] + b2 exactly,
    as long as both stay positive (the ReLU hidden layers pass positive values through)."""
    c = TwinCritic(2, 1, hidden=4)
    with torch.no_grad():
        w1, w2, w3 = c.weights
        for b in c.biases:
            b.zero_()
        w1.zero_()
        w1[0, :, 0], w1[1, :, 0] = torch.tensor(q1), torch.tensor(q2)
        c.biases[0][0, 0, 0], c.biases[0][1, 0, 0] = b1, b2
        w2.copy_(torch.eye(4).expand(2, 4, 4))
        w3.zero_()
        w3[:, 0, 0] = 1.0
    return c


def test_td3_target_by_hand_with_the_noise_clip_the_action_clamp_the_twin_minimum_and_the_done_mask():
    """y = r + γ (1 − terminated) min_k Q'_k(s', ã), ã = clip(π'(s') + ε, ±a_max),
    ε = clip(σ a_max z, ±c a_max): with σ = 1 and c = 0.25 the noise clip binds for |z| > 0.25."""
    a_max, gamma = 2.0, 0.9
    cfg = TD3Config(gamma=gamma, policy_noise=1.0, noise_clip=0.25)
    agent = TD3(LinearActor(), TwinCritic(2, 1, hidden=4), a_max, cfg)
    agent.critic_target = linear_twin([1.0, 0.0, 1.0], [0.0, 1.0, 1.0])  # Q'_1 = s_0 + a, Q'_2 = s_1 + a
    s2 = torch.tensor([[5.0, 6.0], [6.0, 5.0], [4.0, 5.9], [5.0, 5.0]])  # π' = −1, 1, −1.9, 0
    r = torch.tensor([1.0, -0.5, 0.25, 2.0])
    term = torch.tensor([0.0, 0.0, 0.0, 1.0])  # rows 0–2 bootstrap (truncation is not terminal), row 3 not
    z = torch.randn((4, 1), generator=torch.Generator().manual_seed(11))[:, 0].tolist()
    assert sum(abs(x) > 0.25 for x in z) >= 2, "the seed must make the noise clip bind"
    y = agent.target(r, s2, term, torch.Generator().manual_seed(11))
    hand = []
    for i, (s0, s1) in enumerate(s2.tolist()):
        eps = max(-0.5, min(0.5, 2.0 * z[i]))  # σ a_max z, clipped at c a_max = 0.5
        a_t = max(-a_max, min(a_max, (s0 - s1) + eps))
        hand.append(float(r[i]) + gamma * (1 - float(term[i])) * min(s0 + a_t, s1 + a_t))
    assert y.tolist() == pytest.approx(hand, abs=1e-6)
    # each term is active: row 2's π' + ε = −2.4 is clamped to −a_max; row 0 takes Q'_1, row 1 Q'_2
    assert (s2[2, 0] - s2[2, 1]) + max(-0.5, min(0.5, 2.0 * z[2])) < -a_max
    assert (s2[0, 0] < s2[0, 1]) and (s2[1, 0] > s2[1, 1])


class TanhActor(nn.Module):
    """π(s) = a_max tanh(u), u = s·w: a BoundedActor (TD3 reads u through ``preact``)."""

    def __init__(self, a_max: float):
        super().__init__()
        self.a_max = a_max
        self.lin = nn.Linear(2, 1, bias=False)
        self.lin.weight.data = torch.tensor([[0.7, -0.4]])

    def preact(self, s):
        return self.lin(s)

    def forward(self, s):
        return self.a_max * torch.tanh(self.preact(s))


def test_td3_actor_loss_and_its_gradient_by_hand():
    """L_π = −mean Q_1(s, π(s)) + λ mean((π/a_max)²) + λ_u mean(u²); Q_2 plays no part."""
    a_max, lam, lam_u = 1.5, 0.3, 0.2
    cfg = TD3Config(action_reg=lam, preact_reg=lam_u, grad_clip=1e9)
    agent = TD3(TanhActor(a_max), linear_twin([1.0, 0.0, 3.0], [0.0, 1.0, -1.0], b1=10.0, b2=10.0), a_max, cfg)
    s = torch.tensor([[0.5, 1.0], [2.0, -1.0], [-1.0, 0.3]])
    w = torch.tensor([[0.7, -0.4]], requires_grad=True)
    u = s @ w.T
    pi = a_max * torch.tanh(u)
    q1 = s[:, :1] + 3.0 * pi + 10.0
    hand = -q1.mean() + lam * ((pi / a_max) ** 2).mean() + lam_u * (u**2).mean()
    hand.backward()
    out = agent.update_actor(s)
    assert out["actor_loss"] == pytest.approx(hand.detach().item(), abs=1e-6)
    torch.testing.assert_close(agent.actor.lin.weight.grad, w.grad, rtol=1e-5, atol=1e-7)
    assert all(p.grad is None for p in agent.critic.parameters())  # the critic is not trained here
    assert out["preact_abs"] == pytest.approx(float(u.abs().median()), abs=1e-7)


def test_td3_critic_loss_is_two_smooth_l1_terms_against_one_target():
    """L_Q = SmoothL1(Q_1, y) + SmoothL1(Q_2, y), errors on both sides of SmoothL1's |x| = 1 kink."""
    cfg = TD3Config(gamma=0.5, policy_noise=0.0, noise_clip=0.5, grad_clip=1e9)
    agent = TD3(LinearActor(), linear_twin([1.0, 0.0, 1.0], [0.0, 1.0, 1.0], 1.0, 1.0), 2.0, cfg)
    agent.critic_target = linear_twin([1.0, 0.0, 1.0], [0.0, 1.0, 1.0])
    s = torch.tensor([[1.0, 2.0], [3.0, 1.0]])
    a = torch.tensor([[0.5], [1.0]])
    r = torch.tensor([0.0, 1.0])
    s2 = torch.tensor([[2.0, 2.0], [4.0, 3.0]])  # π' = 0 and 1; no noise
    y = [0.0 + 0.5 * 2.0, 1.0 + 0.5 * min(4.0 + 1.0, 3.0 + 1.0)]  # [1.0, 3.0]
    q1 = [1.0 + 0.5 + 1.0, 3.0 + 1.0 + 1.0]  # [2.5, 5.0]: errors 1.5 and 2.0 (linear part)
    q2 = [2.0 + 0.5 + 1.0, 1.0 + 1.0 + 1.0]  # [3.5, 3.0]: errors 2.5 and 0.0

    def huber(e):
        return 0.5 * e * e if abs(e) < 1 else abs(e) - 0.5

    hand = np.mean([huber(q - t) for q, t in zip(q1, y)]) + np.mean([huber(q - t) for q, t in zip(q2, y)])
    out = agent.update_critic((s, a, r, s2, torch.zeros(2)))
    assert out["critic_loss"] == pytest.approx(hand, abs=1e-6)
    assert out["q1"] == pytest.approx(np.mean(q1), abs=1e-6)


def test_exploration_noise_and_warmup_actions_stay_in_bounds_with_the_right_spread():
    cfg = TD3Config(exploration_noise=0.1)
    agent = TD3(nn.Sequential(nn.Linear(3, 2), nn.Tanh()), TwinCritic(3, 2, 8), 2.0, cfg)
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.zero_()  # π(s) = 0: the behaviour action is the noise alone
    gen = torch.Generator().manual_seed(0)
    a = agent.explore(torch.zeros(20000, 3), gen)
    assert float(a.std()) == pytest.approx(0.1 * 2.0, rel=0.03)  # σ_explore a_max
    big = agent.random_actions(20000, 2, gen)
    assert float(big.min()) >= -2.0 and float(big.max()) <= 2.0
    assert float(big.min()) < -1.9 and float(big.max()) > 1.9  # uniform over all of ±a_max


# --- SHAC (method §9) ------------------------------------------------------------------------------
NET = NetConfig(mlp_hidden=32, gnn_hidden=16, d_model=32, heads=2, ff_dim=32, head_hidden=32)


class LinearValue(nn.Module):
    """V'(s) = c·s + b, a value function the test knows."""

    def __init__(self, dim: int):
        super().__init__()
        gen = torch.Generator().manual_seed(5)
        self.c = nn.Parameter(torch.rand(dim, generator=gen) - 0.5)
        self.b = nn.Parameter(torch.tensor(2.0))

    def forward(self, s):
        return s @ self.c + self.b


def shac_setup(cfg: SHACConfig, E: int, **task):
    spec = robots.resolve("iiwa")
    _, prior = spec_chain_and_prior(spec, "urdf")
    envs = [KinematicTrackingVectorEnv(spec, E, config=make_task("tracking", **task)) for _ in range(2)]
    torch.manual_seed(0)
    actor = make_actor("mlp", prior, NET, envs[0].a_max, envs[0].layout)
    agent = SHAC(actor, envs[0].layout.dim, cfg, "cpu", seed=0)
    agent.critic_target = LinearValue(envs[0].layout.dim)
    for e in envs:
        e.reset(seed=123)
    return agent, envs[0], envs[1]


def replay(agent: SHAC, env, h: int) -> list[dict]:
    """The window's transitions, stepped again with the same (deterministic) actions."""
    steps = []
    obs = env.obs()
    for _ in range(h):
        autoreset = env.needs_reset.clone()
        with torch.no_grad():
            a = agent.actor(obs)
        obs, r, term, trunc, _ = env.step(a)
        steps.append({"autoreset": autoreset, "r": r.double(), "term": term, "trunc": trunc, "obs": obs.clone()})
    return steps


def hand_window_return(steps, V, gamma: float, E: int) -> float:
    """Σ_env Σ_segments [Σ_k γ^k r_k + γ^K V'(s_end)]: a segment ends at a termination (V' = 0), a
    truncation or the window's end (V' of that step's observation); the autoreset step that follows
    an episode end earns nothing and the next segment starts after it, at γ⁰."""
    total, h = 0.0, len(steps)
    for e in range(E):
        acc, k = 0.0, 0
        for i, st in enumerate(steps):
            if bool(st["autoreset"][e]):
                continue
            acc += gamma**k * float(st["r"][e])
            k += 1
            if bool(st["term"][e]):
                total += acc
                acc, k = 0.0, 0
            elif bool(st["trunc"][e]) or i == h - 1:
                with torch.no_grad():
                    total += acc + gamma**k * float(V(st["obs"][e : e + 1].float())[0])
                acc, k = 0.0, 0
    return total


def test_shac_window_return_by_hand_truncation_bootstraps_across_an_episode_end():
    """Episodes of 3 steps in a 6-step window: steps 0–2 end in a truncation (bootstrap V' on the
    final observation), step 3 is the autoreset, steps 4–5 end at the window (bootstrap V')."""
    h, E, gamma = 6, 3, 0.9
    cfg = SHACConfig(horizon=h, gamma=gamma, noise_std=0.0, preact_reg=0.0, obs_norm=False, stagger=False,
                     critic_iterations=1, critic_batches=1, critic_hidden=8, reward_scale=2.0)  # fmt: skip
    agent, env, twin = shac_setup(cfg, E, episode_steps=3)
    steps = replay(agent, twin, h)
    assert all(bool(st["autoreset"].all()) == (i == 3) for i, st in enumerate(steps))
    assert bool(steps[2]["trunc"].all()) and not any(bool(st["term"].any()) for st in steps)
    for st in steps:
        st["r"] = st["r"] * cfg.reward_scale  # both losses see the scaled reward
    hand = hand_window_return(steps, agent.critic_target, gamma, E)
    stats = agent.learn(env)
    assert stats["actor_loss"] == pytest.approx(-hand / (h * E), rel=1e-5)
    without_v = hand_window_return(steps, lambda s: torch.zeros(1), gamma, E)
    assert abs(hand - without_v) > 0.1 * abs(hand)  # V' matters in this case: a sign flip would show
    assert stats["reward"] == pytest.approx(
        sum(float(st["r"].sum()) for st in steps) / cfg.reward_scale / (E * (h - 1)), rel=1e-5
    )  # the mean unscaled reward over real transitions (the autoreset step left out)


def test_shac_termination_gets_no_bootstrap():
    """With a success radius of 5 m every first step succeeds and terminates: V' = 0 there."""
    h, E, gamma = 5, 2, 0.8
    cfg = SHACConfig(horizon=h, gamma=gamma, noise_std=0.0, preact_reg=0.0, obs_norm=False, stagger=False,
                     critic_iterations=1, critic_batches=1, critic_hidden=8)  # fmt: skip
    agent, env, twin = shac_setup(cfg, E, terminate_on_success=True, success_threshold=5.0)
    steps = replay(agent, twin, h)
    assert [bool(st["term"].all()) for st in steps] == [True, False, True, False, True]
    hand = hand_window_return(steps, agent.critic_target, gamma, E)
    assert hand == pytest.approx(sum(float(steps[i]["r"].sum()) for i in (0, 2, 4)), rel=1e-6)
    stats = agent.learn(env)
    assert stats["actor_loss"] == pytest.approx(-hand / (h * E), rel=1e-5)
    assert stats["episodes"] == 3 * E


def test_td_lambda_targets_by_hand():
    """G_i = r_i + γ[(1 − λ) V'_{i+1} + λ G_{i+1}], and G_i = r_i + γ V'_{i+1} where a segment ends."""
    gamma, lam = 0.9, 0.8
    agent = SHAC(TanhActor(1.0), 2, SHACConfig(gamma=gamma, lam=lam))
    r = torch.tensor([[1.0, 0.5], [2.0, -1.0], [0.5, 0.25]])  # (h = 3, E = 2)
    v = torch.tensor([[10.0, 4.0], [20.0, 8.0], [30.0, 16.0]])
    cut = torch.tensor([[False, True], [False, False], [True, True]])  # env 1's segment ends at step 0
    G = agent.td_lambda(r, v, cut)
    g2 = [0.5 + 0.9 * 30.0, 0.25 + 0.9 * 16.0]
    g1 = [2.0 + 0.9 * (0.2 * 20.0 + 0.8 * g2[0]), -1.0 + 0.9 * (0.2 * 8.0 + 0.8 * g2[1])]
    g0 = [1.0 + 0.9 * (0.2 * 10.0 + 0.8 * g1[0]), 0.5 + 0.9 * 4.0]
    torch.testing.assert_close(G, torch.tensor([g0, g1, g2]), rtol=1e-6, atol=1e-5)


def test_running_mean_std_is_the_pooled_moments_of_every_batch():
    """Chan's merge: after batches x_1, x_2 the statistics are the pooled mean and (biased) variance
    of the prior pseudo-sample (count 1e-4, mean 0, var 1) and every observation."""
    rms = RunningMeanStd(2)
    gen = torch.Generator().manual_seed(0)
    x1, x2 = torch.randn(7, 2, generator=gen) * 3 + 1, torch.randn(5, 2, generator=gen) - 4
    rms.update(x1)
    rms.update(x2)
    w = np.array([1e-4, 7, 5])
    m = np.array([np.zeros(2), x1.double().mean(0).numpy(), x2.double().mean(0).numpy()])
    v = np.array([np.ones(2), x1.double().var(0, unbiased=False).numpy(), x2.double().var(0, unbiased=False).numpy()])
    mean = (w[:, None] * m).sum(0) / w.sum()
    var = (w[:, None] * (v + (m - mean) ** 2)).sum(0) / w.sum()
    np.testing.assert_allclose(rms.mean.numpy(), mean, rtol=1e-10)
    np.testing.assert_allclose(rms.var.numpy(), var, rtol=1e-10)
    assert float(rms.count) == pytest.approx(12 + 1e-4)
    mu, inv_std = rms.snapshot()
    np.testing.assert_allclose(inv_std.numpy(), 1 / np.sqrt(var + 1e-8), rtol=1e-6)
    np.testing.assert_allclose(mu.numpy(), mean, rtol=1e-6)


def test_learning_rates_decay_linearly_to_lr_final():
    cfg = SHACConfig(actor_lr=1e-3, critic_lr=2e-3, lr_final=1e-4, lr_decay_windows=4)
    agent = SHAC(TanhActor(1.0), 2, cfg)
    assert agent._set_lr(0.25) == pytest.approx((1e-3 - 0.25 * 9e-4, 2e-3 - 0.25 * 1.9e-3))
    assert agent.actor_opt.param_groups[0]["lr"] == pytest.approx(1e-3 - 0.25 * 9e-4)
    agent.windows = 2  # no progress given: over lr_decay_windows learn calls
    assert agent._set_lr() == pytest.approx((1e-3 - 0.5 * 9e-4, 2e-3 - 0.5 * 1.9e-3))
    agent.windows = 9  # past the decay: held at lr_final
    assert agent._set_lr() == pytest.approx((1e-4, 1e-4))
    assert SHAC(TanhActor(1.0), 2, replace(cfg, lr_decay_windows=0))._set_lr() == pytest.approx((1e-3, 2e-3))
    with pytest.raises(ValueError, match="progress"):
        agent._set_lr(1.5)


@pytest.mark.parametrize("c", [0.0, 0.25, 1.0])
def test_bootstrap_gradient_scale(c):
    """_scale_grad: the value unchanged forward, its gradient times c backward."""
    x = torch.tensor([1.5, -2.0], requires_grad=True)
    y = _scale_grad(x, c)
    torch.testing.assert_close(y.detach(), x.detach())
    ((3.0 * y).sum() + (0.0 * x).sum()).backward()  # the second term keeps x in the graph when c = 0
    torch.testing.assert_close(x.grad, torch.full((2,), 3.0 * c))
