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
