"""method §5 TD3: the target on a hand-built batch, policy delay, soft updates, the replay buffer."""

from __future__ import annotations

import copy

import pytest
import torch
from torch import nn

from agents import TD3, ReplayBuffer, TD3Config, TwinCritic


class LinearActor(nn.Module):
    def __init__(self):
        super().__init__()
        self.lin = nn.Linear(2, 1, bias=False)
        self.lin.weight.data = torch.tensor([[1.0, -1.0]])

    def forward(self, s):
        return self.lin(s)


def test_target_by_hand_truncated_bootstraps_terminated_does_not():
    cfg = TD3Config(gamma=0.9, policy_noise=0.2, noise_clip=0.5)
    a_max = 2.0
    agent = TD3(LinearActor(), TwinCritic(2, 1, hidden=4), a_max, cfg)
    # Q'_1(s, a) = s_0 + 2a, Q'_2(s, a) = s_1 + a: set the target critic to these linear maps
    # (ReLU hidden layers pass them through unchanged while they stay positive)
    with torch.no_grad():
        w1, w2, w3 = agent.critic_target.weights
        for b in agent.critic_target.biases:
            b.zero_()
        w1.zero_()
        w1[0, :, 0] = torch.tensor([1.0, 0.0, 2.0])
        w1[1, :, 0] = torch.tensor([0.0, 1.0, 1.0])
        w2.copy_(torch.eye(4).expand(2, 4, 4))
        w3.zero_()
        w3[:, 0, 0] = 1.0
    # row 0: truncated (terminated = 0, bootstraps); row 1: terminated
    s2 = torch.tensor([[1.5, 0.5], [0.2, 0.1]])
    r = torch.tensor([1.0, 0.5])
    term = torch.tensor([0.0, 1.0])
    gen = torch.Generator().manual_seed(3)
    y = agent.target(r, s2, term, gen)
    eps = torch.randn((2, 1), generator=torch.Generator().manual_seed(3))[:, 0] * 0.2 * a_max
    eps = eps.clamp(-0.5 * a_max, 0.5 * a_max)
    a_tilde = ((s2[:, 0] - s2[:, 1]) + eps).clamp(-a_max, a_max)
    # ReLU hidden layers: q = relu(relu(linear)) — our inputs keep the pre-activations positive
    q1 = torch.relu(s2[:, 0] + 2 * a_tilde)
    q2 = torch.relu(s2[:, 1] + a_tilde)
    hand0 = 1.0 + 0.9 * min(float(q1[0]), float(q2[0]))
    assert float(y[0]) == pytest.approx(hand0, abs=1e-6)
    assert float(y[1]) == pytest.approx(0.5, abs=1e-7)


def test_policy_delay_and_soft_updates():
    cfg = TD3Config(policy_delay=2, tau=0.25)
    torch.manual_seed(0)
    agent = TD3(nn.Sequential(nn.Linear(4, 2), nn.Tanh()), TwinCritic(4, 2, 8), 1.0, cfg)
    batch = (torch.randn(16, 4), torch.rand(16, 2), torch.rand(16), torch.randn(16, 4), torch.zeros(16))
    actor_before = copy.deepcopy(agent.actor.state_dict())
    crit_t_before = copy.deepcopy(agent.critic_target.state_dict())
    out = agent.update(batch)
    assert "actor_loss" not in out
    assert all(torch.equal(actor_before[k], v) for k, v in agent.actor.state_dict().items())
    crit = agent.critic.state_dict()
    for k, v in agent.critic_target.state_dict().items():
        assert torch.allclose(v, 0.25 * crit[k] + 0.75 * crit_t_before[k], atol=1e-6)
    actor_t_before = copy.deepcopy(agent.actor_target.state_dict())
    out = agent.update(batch)
    assert "actor_loss" in out
    act = agent.actor.state_dict()
    for k, v in agent.actor_target.state_dict().items():
        assert torch.allclose(v, 0.25 * act[k] + 0.75 * actor_t_before[k], atol=1e-6)


def test_actor_update_freezes_the_critic_but_not_its_gradient_path():
    cfg = TD3Config(action_reg=0.1, grad_clip=1e9)
    torch.manual_seed(1)
    agent = TD3(nn.Sequential(nn.Linear(4, 2), nn.Tanh()), TwinCritic(4, 2, 8), 1.0, cfg)
    s = torch.randn(32, 4)
    # the actor gradient by plain autograd, with the critic's parameters left trainable
    ref = copy.deepcopy(agent.actor)
    pi = ref(s)
    loss = -agent.critic.q1(s, pi).mean() + 0.1 * (pi**2).mean()
    grads = torch.autograd.grad(loss, list(ref.parameters()))
    critic_before = copy.deepcopy(agent.critic.state_dict())
    agent.update_actor(s)
    assert all(p.grad is None and p.requires_grad for p in agent.critic.parameters())
    assert all(torch.equal(critic_before[k], v) for k, v in agent.critic.state_dict().items())
    for p, g in zip(agent.actor.parameters(), grads):
        torch.testing.assert_close(p.grad, g)


def test_replay_buffer_ring_and_state_dict():
    buf = ReplayBuffer(3, 2, capacity=4)
    for i in range(0, 6, 2):  # three batches of two: the ring wraps inside the last one
        k = torch.tensor([i, i + 1], dtype=torch.float32)
        buf.add_batch(k[:, None].expand(2, 3), torch.stack([k, -k], 1), k, (k + 1)[:, None].expand(2, 3), k == 5)
    assert buf.size == 4 and buf.ptr == 2
    assert sorted(buf.r.tolist()) == [2.0, 3.0, 4.0, 5.0] and buf.term[1] == 1.0
    other = ReplayBuffer(3, 2, capacity=4)
    other.load_state_dict(buf.state_dict())
    s, a, r, s2, t = other.sample(64, torch.Generator().manual_seed(0))
    assert s.shape == (64, 3) and set(r.tolist()) <= {2.0, 3.0, 4.0, 5.0}
    assert torch.equal(s2[:, 0], s[:, 0] + 1)


def test_twin_critic_is_two_independent_mlps():
    torch.manual_seed(0)
    critic = TwinCritic(5, 2, hidden=8)
    s, a = torch.randn(6, 5), torch.randn(6, 2)
    q1, q2 = critic(s, a)
    sa = torch.cat([s, a], dim=-1)
    for k, q in ((0, q1), (1, q2)):
        x = sa
        for i, (w, b) in enumerate(zip(critic.weights, critic.biases)):
            x = x @ w[k] + b[k]
            x = torch.relu(x) if i < 2 else x
        assert torch.allclose(q, x[:, 0], atol=1e-6)
    assert torch.allclose(critic.q1(s, a), q1, atol=1e-6) and not torch.allclose(q1, q2)
    (q1.sum()).backward()
    assert critic.weights[0].grad[1].abs().sum() == 0 and critic.weights[0].grad[0].abs().sum() > 0


def _steps_to_turn(preact_reg: float) -> tuple[float, int]:
    """An actor first pushed into saturation by a critic that pays for ever larger actions, then the
    critic's preference flips: how many actor updates until 90 % of its actions follow?"""
    import robots
    from agents import NetConfig, make_actor
    from envs.task import TaskConfig, observation_layout
    from structprior import build_prior, extract_chain

    class Outward(nn.Module):  # Q(s, a) = Σ_i c_i a_i: unbounded, like a critic extrapolating past its data
        def __init__(self):
            super().__init__()
            self.c = nn.Parameter(torch.tensor([1.0, -1, 1, -1, 1, -1, 1]))

        def q1(self, s, a):
            return (a * self.c).sum(-1)

        forward = q1

    spec = robots.get("iiwa")
    prior = build_prior(extract_chain(spec.urdf, ee=spec.ee, base=spec.base))
    layout = observation_layout(TaskConfig(), 7)
    torch.manual_seed(0)
    actor = make_actor("mlp", prior, NetConfig(mlp_hidden=64), 1.5, layout)
    agent = TD3(actor, Outward(), 1.5, TD3Config(actor_lr=1e-3, preact_reg=preact_reg))
    s = torch.randn(64, layout.dim)
    for _ in range(600):
        u = agent.update_actor(s)["preact_abs"]
    with torch.no_grad():
        agent.critic.c.neg_()
    for k in range(1, 2001):
        agent.update_actor(s)
        with torch.no_grad():
            if ((agent.actor(s) * agent.critic.c) > 0).float().mean() > 0.9:
                return u, k
    return u, 2001


def test_pre_tanh_regulariser_keeps_a_saturated_actor_able_to_turn():
    """The collapse mechanism: through a saturated tanh the actor's gradient vanishes, yet Adam keeps
    taking full-size steps in its direction, so u grows without bound and the policy can no longer
    turn. The paper's penalty on a = a_max tanh(u) vanishes there too; one on u does not."""
    from tools.config import PRESETS

    u_plain, turn_plain = _steps_to_turn(0.0)
    u_reg, turn_reg = _steps_to_turn(PRESETS["quick"].td3.preact_reg)
    assert u_plain > 2 * u_reg and turn_plain > 5 * turn_reg  # measured: |u| 7.0 vs 3.2; 434 vs 37 updates
