"""The batched kinematic twin: FK vs Pinocchio, parity with PyBullet, rewards, autoreset, state."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import robots
from envs import TaskConfig, TrackingEnv
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.task import reference_point, reward
from structprior import extract_chain
from structprior.kinematics import PinocchioArm


@pytest.mark.parametrize("robot", robots.names())
def test_fk_matches_pinocchio(robot):
    spec = robots.get(robot)
    env = KinematicTrackingVectorEnv(robot, 50, dtype=torch.float64)
    arm = PinocchioArm(str(spec.urdf), extract_chain(spec.urdf, ee=spec.ee, base=spec.base))
    q = env.lower + torch.rand(50, env.n, dtype=torch.float64) * (env.upper - env.lower)
    p = env.fk(q).numpy()
    ref = np.array([arm.fk(qi) for qi in q.numpy()])
    assert np.abs(p - ref).max() < 1e-6


@pytest.mark.parametrize("robot", ["iiwa", "panda", "ur5"])
def test_trajectory_gap_to_pybullet_is_small(robot):
    """Same start and action sequence: the twin (no dynamics) stays within 5 mm of PyBullet
    (measured: 1.4 / 1.5 / 0.5 mm at most for iiwa / panda / ur5)."""
    pb = TrackingEnv(robot)
    kin = KinematicTrackingVectorEnv(robot, 1, dtype=torch.float64)
    obs, _ = pb.reset(seed=0)
    kin.reset(seed=0)
    n = pb.n
    get = pb.layout.get
    kin.q[:] = torch.tensor(get(obs, "q"), dtype=torch.float64)
    kin.goal[:] = torch.tensor(get(obs, "goal"), dtype=torch.float64)
    gaps = []
    for k in range(200):
        a = 0.5 * np.sin(0.05 * k + np.arange(n))
        o, *_ = pb.step(a)
        kin.step(torch.tensor(a[None]))
        gaps.append(np.linalg.norm(get(o, "p_ee") - kin.p[0].numpy()))
    pb.close()
    assert max(gaps) < 5e-3


def test_reward_and_reference_match_the_pybullet_env():
    env = KinematicTrackingVectorEnv("iiwa", 8, dtype=torch.float64)
    env.reset(seed=1)
    for _ in range(5):
        _, r, *_, info = env.step(torch.rand(8, 7, dtype=torch.float64) - 0.5)
    cfg = TaskConfig()
    for i in range(8):
        p_ref = reference_point(env.p0[i].numpy(), env.goal[i].numpy(), 5, 200)
        assert np.allclose(info["p_ref"][i].numpy(), p_ref)
        hand, _ = reward(cfg, env.p[i].numpy(), p_ref, env.goal[i].numpy())
        assert float(r[i]) == pytest.approx(hand, abs=1e-6)


def test_targets_in_box_and_next_step_autoreset():
    env = KinematicTrackingVectorEnv("iiwa", 16, config=TaskConfig(episode_steps=3))
    obs, _ = env.reset(seed=0)
    g = env.goal.clone()
    assert ((g >= env.box_low).all() and (g <= env.box_high).all()).item()
    flags = []
    for _ in range(4):
        obs, r, term, trunc, _ = env.step(torch.zeros(16, 7))
        flags.append((bool(trunc.all()), float(r.abs().sum())))
    assert flags[2][0] and not flags[1][0]  # truncated at step 3
    assert flags[3] == (False, 0.0)  # the next step resets: reward 0, flags false
    assert (env.t == 0).all() and not torch.equal(env.goal, g)


def test_state_dict_continues_exactly():
    a = KinematicTrackingVectorEnv("ur5", 4)
    a.reset(seed=3)
    for _ in range(150):
        a.step(torch.rand(4, 6) - 0.5)
    state = a.state_dict()
    b = KinematicTrackingVectorEnv("ur5", 4)
    b.load_state_dict(state)
    acts = [torch.rand(4, 6) - 0.5 for _ in range(100)]  # crosses an autoreset
    for act in acts:
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
        assert torch.equal(oa, ob) and torch.equal(ra, rb)


def test_bad_actions():
    env = KinematicTrackingVectorEnv("iiwa", 2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(3, 7))
    with pytest.raises(ValueError, match="NaN"):
        env.step(torch.full((2, 7), float("nan")))
    with pytest.raises(ValueError, match="real numbers"):
        env.step(torch.full((2, 7), 0.1j))
    with pytest.raises(ValueError, match=r"\(2, 7\) batch"):
        env.step(torch.zeros(7))


def test_compiled_step_gives_the_eager_numbers():
    eager = KinematicTrackingVectorEnv("panda", 8, config=TaskConfig(episode_steps=5))
    comp = KinematicTrackingVectorEnv("panda", 8, config=TaskConfig(episode_steps=5), compile=True)
    eager.reset(seed=4)
    comp.reset(seed=4)
    gen = torch.Generator().manual_seed(0)
    for _ in range(12):  # crosses two autoresets
        act = torch.rand(8, 7, generator=gen) * 3 - 1.5
        oe, re, te, tre, _ = eager.step(act)
        oc, rc, tc, trc, _ = comp.step(act)
        torch.testing.assert_close(oc, oe, atol=1e-6, rtol=0)
        torch.testing.assert_close(rc, re, atol=1e-6, rtol=0)
        assert torch.equal(te, tc) and torch.equal(tre, trc)


def test_reward_is_differentiable_in_the_actions_and_reset_works_after():
    """SHAC needs d(return)/d(actions) through step: finite, nonzero, equal to finite differences;
    reset() and the autoreset of ended envs work while the state is part of the graph."""
    env = KinematicTrackingVectorEnv("iiwa", 3, config=TaskConfig(episode_steps=2), dtype=torch.float64)
    env.reset(seed=0)
    gen = torch.Generator().manual_seed(0)
    acts = [(0.4 * torch.rand(3, 7, generator=gen, dtype=torch.float64) - 0.2).requires_grad_() for _ in range(4)]

    def ret(actions):
        env.reset(seed=0)
        return sum(env.step(a)[1].sum() for a in actions)  # 4 steps: crosses an autoreset at step 3

    total = ret(acts)
    total.backward()
    g = acts[0].grad
    assert torch.isfinite(g).all() and g.abs().sum() > 0
    assert acts[2].grad.abs().sum() == 0  # step 3 autoresets every env: its reward is 0, no gradient
    # the first action's gradient against central finite differences of the same (float32) return
    e = torch.zeros_like(acts[0])
    e[1, 2] = 1e-3
    with torch.no_grad():
        plus = ret([acts[0] + e, *acts[1:]])
        minus = ret([acts[0] - e, *acts[1:]])
    assert float(g[1, 2]) == pytest.approx(float(plus - minus) / 2e-3, rel=2e-2)
    obs, _ = env.reset(seed=1)  # reset works after the graph was built (and backward ran)
    assert not obs.requires_grad and not env.q.requires_grad
    env.step(torch.zeros(3, 7))
    a = torch.zeros(3, 7, requires_grad=True)
    env.step(a)  # a step with grad, then detach(): the state leaves the graph
    assert env.q.requires_grad
    env.detach()
    assert not env.q.requires_grad


def test_actions_without_grad_build_no_graph_and_clip_like_pybullet():
    env = KinematicTrackingVectorEnv("iiwa", 2)
    env.reset(seed=0)
    obs, r, *_ = env.step(np.full((2, 7), 1e300))  # float64 beyond float32: clipped, not inf
    assert not r.requires_grad and not env.q.requires_grad
    assert torch.equal(env.a_prev, torch.full((2, 7), env.a_max))
    obs, r, *_ = env.step([[0] * 7] * 2)  # a list of ints
    assert torch.isfinite(obs).all()


def test_seed_rule_is_the_pybullet_envs():
    pb, twin = TrackingEnv("ur5"), KinematicTrackingVectorEnv("ur5", 2)
    for bad in (-1, 1.5, True, "3", np.float64(2.0)):
        for env in (pb, twin):
            with pytest.raises(ValueError, match="seed"):
                env.reset(seed=bad)
    for good in (0, np.int64(5), 2**70):
        pb.reset(seed=good)
        g1 = twin.reset(seed=good)[0]
        assert torch.equal(g1, twin.reset(seed=good)[0])
    assert not torch.equal(twin.reset(seed=2**70)[0], twin.reset(seed=2**70 + 1)[0])
    assert torch.equal(twin.reset(seed=5)[0], twin.reset(seed=np.int64(5))[0])
    pb.close()


def test_lifecycle_and_counts():
    with pytest.raises(ValueError, match="num_envs"):
        KinematicTrackingVectorEnv("ur5", 0)
    env = KinematicTrackingVectorEnv("ur5", 1)
    with pytest.raises(ValueError, match="reset"):
        env.step(torch.zeros(1, 6))
    b = KinematicTrackingVectorEnv("ur5", 1)
    env.reset(seed=0)
    b.load_state_dict(env.state_dict())  # a loaded state is a running episode
    b.step(torch.zeros(1, 6))
    env.close()
    env.close()
    with pytest.raises(ValueError, match="closed"):
        env.step(torch.zeros(1, 6))
    with pytest.raises(ValueError, match="closed"):
        env.reset()


def test_a_bad_saved_state_is_refused_before_anything_changes():
    env = KinematicTrackingVectorEnv("ur5", 2)
    env.reset(seed=0)
    good = env.state_dict()
    for k, v in (("q", torch.zeros(5, 1)), ("t", torch.zeros(2)), ("p", torch.full((2, 3), float("nan")))):
        with pytest.raises(ValueError, match=f"state {k}"):
            env.load_state_dict(good | {k: v})
    with pytest.raises(ValueError, match="lacks gen"):
        env.load_state_dict({k: v for k, v in good.items() if k != "gen"})
    with pytest.raises(ValueError, match="gen"):
        env.load_state_dict(good | {"gen": torch.zeros(3)})
    assert all(torch.equal(getattr(env, k), good[k]) for k in ("q", "p", "t"))
    env.load_state_dict(good)
