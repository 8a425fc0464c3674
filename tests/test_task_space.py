"""The task-space action parameterisation of the robot-agnostic actor (issue 29): the observation's
``hand`` field, the damped resolved-rate map, and the ``ugt-task`` actor that commands the hand."""

from __future__ import annotations

import pytest
import torch

import robots
from agents.actors import make_actor
from agents.config import NetConfig
from agents.policy import UniversalPolicy
from envs.evaluation import evaluate_policy
from envs.task import make_task, observation_layout
from envs.tracking_env import TrackingEnv
from structprior.torch_kinematics import TorchArm
from structprior.universal import MAX_JOINTS, RobotTable, inverse_3x3, resolved_rate, universal_layout
from tools.common import resolve_robots, spec_chain_and_prior

TRACKING = make_task("tracking")


def table(spec) -> RobotTable:
    prior = spec_chain_and_prior(spec, "urdf")[1]
    return RobotTable(prior, observation_layout(TRACKING, prior.n), spec.velocity_bound,
                      TorchArm(spec.urdf, spec.base, spec.ee))  # fmt: skip


def test_hand_field_holds_the_command_in_metres_and_the_arm_scale():
    spec = robots.get("ur5")
    tab = table(spec)
    s = torch.randn(2, tab.layout.dim)
    hand = universal_layout().get(tab.encode(s), "hand")
    get = tab.layout.get
    assert torch.allclose(hand[:, :3], get(s, "goal") - get(s, "p_ee"))
    assert torch.allclose(hand[:, 3:6], get(s, "ref_err") / 100.0)  # the observation's cm, in m
    assert torch.allclose(hand[:, 6], torch.full((2,), tab.reach)) and 0.5 < tab.reach < 1.5  # UR5: ~1 m
    assert torch.allclose(hand[:, 7], torch.full((2,), spec.velocity_bound))


def test_resolved_rate_moves_the_hand_at_v_and_its_null_term_not_at_all():
    g = torch.Generator().manual_seed(0)
    J = torch.randn(5, 3, MAX_JOINTS, generator=g, dtype=torch.float64)
    J[:, :, 7:] = 0.0  # a 7-joint arm, padded
    v = torch.randn(5, 3, generator=g, dtype=torch.float64)
    null = torch.randn(5, MAX_JOINTS, generator=g, dtype=torch.float64)
    null[:, 7:] = 0.0
    qd = resolved_rate(J, v, torch.zeros_like(null), damping=1e-6)
    assert torch.allclose(J @ qd[..., None], v[..., None], atol=1e-8)  # the hand moves at v
    assert torch.count_nonzero(qd[:, 7:]) == 0
    both = resolved_rate(J, v, null, damping=1e-6)
    assert torch.allclose(J @ both[..., None], v[..., None], atol=1e-8)  # q̇₀ only moves the joints
    assert (both - qd).norm(dim=-1).min() > 0.1
    # the least-norm solution: no other joint motion that moves the hand at v is shorter
    assert bool((qd.norm(dim=-1) <= both.norm(dim=-1) + 1e-9).all())
    # at a singularity (every column parallel) the damping keeps it bounded: |q̇| ≤ |v| / 2λ
    col = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    Js = col[None, :, None].expand(1, 3, 7).clone()
    out = resolved_rate(Js, torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64), torch.zeros(1, 7, dtype=torch.float64))
    assert float(out.norm()) <= 1.0 / (2 * 0.05) + 1e-9


def test_inverse_3x3_is_the_inverse():
    g = torch.Generator().manual_seed(1)
    J = torch.randn(6, 3, 7, generator=g, dtype=torch.float64)
    A = J @ J.transpose(1, 2) + 0.05**2 * torch.eye(3, dtype=torch.float64)
    assert torch.allclose(inverse_3x3(A), torch.linalg.inv(A), atol=1e-10)
    eye = torch.eye(3, dtype=torch.float64).expand(6, 3, 3)
    assert torch.allclose(A @ inverse_3x3(A), eye, atol=1e-10) and torch.allclose(inverse_3x3(A) @ A, eye, atol=1e-10)


def set_gain_actor():
    """A ugt-task actor with its hand head silenced and its feedback gain started at DLS's 8/s
    (net.hand_gain): pure proportional hand control, no learning, so the map from hand to joints is all
    that is tested."""
    torch.manual_seed(0)
    net = NetConfig(d_model=32, ff_dim=32, head_hidden=32, gnn_hidden=16, hand_gain=8.0)
    actor = make_actor("ugt-task", None, net, 1.0, universal_layout())
    with torch.no_grad():
        actor.hand_head[-1].weight.zero_()
        actor.hand_head[-1].bias.zero_()
    return actor


def test_hand_gain_sets_the_initial_feedback_gain_in_per_second():
    layout = universal_layout()
    default = make_actor("ugt-task", None, NetConfig(d_model=32, ff_dim=32, head_hidden=32, gnn_hidden=16), 1.0, layout)
    assert float(default.kappa) == 0.0  # as trained before net.hand_gain: the gain learned from zero
    assert default.GAIN_SCALE * float(set_gain_actor().kappa) == pytest.approx(8.0)


@pytest.mark.parametrize("name", ["ur5", "z1"])
def test_a_set_gain_task_space_actor_tracks_any_arm_through_its_jacobian(name):
    # a wrong frame, scale or sign anywhere between the observation's j_i and the joints fails this:
    # the same untrained network must track a 6-joint training arm and a 7-joint arm it never saw
    spec = resolve_robots(name)[0]
    env = TrackingEnv(spec, TRACKING)
    try:
        tab = RobotTable(spec_chain_and_prior(spec, "urdf")[1], env.layout, env.a_max,
                         TorchArm(spec.urdf, spec.base, spec.ee))  # fmt: skip
        with torch.no_grad():
            m = evaluate_policy(env, UniversalPolicy(set_gain_actor(), tab), 2, seed0=0)[0]
    finally:
        env.close()
    assert m["tracked"]["mean"] == 1.0 and m["rmse"]["mean"] < 0.006


def test_task_space_actor_output_is_bounded_and_keeps_the_hand_direction():
    actor = set_gain_actor()
    spec = robots.get("iiwa")
    tab = table(spec)
    s = torch.zeros(1, tab.layout.dim)
    get = tab.layout.slice
    s[0, get("q")] = torch.tensor([0.3, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0])
    s[0, get("ref_err")] = torch.tensor([80.0, 0.0, 0.0])  # 80 cm behind: far past a_max
    with torch.no_grad():
        a = actor(tab.encode(s))
    assert float(a.abs().max()) == pytest.approx(1.0) and torch.count_nonzero(a[0, 7:]) == 0
    J = tab.arm.jacobian(s[:, get("q")])
    hand = (J @ a[0, :7, None]).squeeze()  # the hand still moves along +x, only slower
    assert float(hand[0]) > 0 and float(hand[1:].norm()) < 0.05 * float(hand[0])
    assert bool(torch.isfinite(actor.preact(tab.encode(s))).all())


def test_without_null_space_motion_the_joints_move_only_to_move_the_hand():
    """net.null_space false: q̇ = J⁺_λ v, in J's row space, whatever the per-joint head says; with it
    on, the same (non-zero) head adds joint motion the hand does not see."""
    spec = robots.get("iiwa")
    tab = table(spec)
    s = torch.zeros(3, tab.layout.dim)
    s[:, tab.layout.slice("q")] = torch.tensor([0.3, 0.5, 0.2, -1.2, 0.1, 0.8, 0.0])
    s[:, tab.layout.slice("ref_err")] = torch.tensor([[1.0, 0.0, 0.0], [0.0, -1.0, 0.5], [0.3, 0.3, 0.3]])
    J = tab.arm.jacobian(s[:, tab.layout.slice("q")]).double()
    pinv = J.transpose(1, 2) @ torch.linalg.inv(J @ J.transpose(1, 2))
    out = {}
    for on in (True, False):
        torch.manual_seed(0)
        net = NetConfig(d_model=32, ff_dim=32, head_hidden=32, gnn_hidden=16, null_space=on)
        actor = make_actor("ugt-task", None, net, 1.0, universal_layout())
        with torch.no_grad():
            actor.kappa.fill_(8.0 / actor.GAIN_SCALE)
            torch.nn.init.normal_(actor.head[-1].weight, std=0.5)  # a trained-looking null-space head
            a = actor(tab.encode(s))[:, :7].double()
        out[on] = (torch.eye(7, dtype=torch.float64) - pinv @ J) @ a[..., None]  # a's part J does not see
    assert float(out[False].abs().max()) < 1e-4 < float(out[True].abs().max())
