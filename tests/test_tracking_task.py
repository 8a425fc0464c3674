"""The tracking task variant: its reward ranks a reference tracker above a goal-seeker (the paper's
ranks them the other way), its observation carries the reference, and both simulators agree."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs import make_task
from envs.dls import DLSController, GreedyController
from envs.evaluation import evaluate_policy
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.task import reference_point
from envs.tracking_env import TrackingEnv


@pytest.mark.parametrize("robot", ["iiwa", "ur5"])
def test_tracking_reward_prefers_the_tracker_and_paper_reward_the_rusher(robot):
    scores = {}
    for variant in ("paper", "tracking"):
        env = TrackingEnv(robot, make_task(variant))
        for ctl in (DLSController, GreedyController):
            summary, _ = evaluate_policy(env, ctl.for_env(env), episodes=5)
            scores[variant, ctl.name] = summary["return"]["mean"], summary["rmse"]["mean"], summary["success"]["mean"]
        env.close()
    (dls_ret, dls_rmse, dls_ok), (greedy_ret, greedy_rmse, greedy_ok) = (
        scores["tracking", "dls"],
        scores["tracking", "greedy"],
    )
    assert dls_ok == greedy_ok == 1.0 and dls_rmse < 0.01 < 0.05 < greedy_rmse
    assert dls_ret > greedy_ret + 100  # a clear margin (measured: ≈ +190 vs < 0)
    assert scores["paper", "greedy"][0] > scores["paper", "dls"][0]  # the paper's reward pays for rushing


def test_tracking_observation_is_the_reference_from_the_end_effector():
    cfg = make_task("tracking")
    env = TrackingEnv("iiwa", cfg)
    get = env.layout.get
    obs, _ = env.reset(seed=3)
    p0, goal = get(obs, "p_ee").astype(float), get(obs, "goal").astype(float)
    a = np.full(7, 0.2)
    for t in range(1, 4):
        obs, r, *_, info = env.step(a)
        p = get(obs, "p_ee").astype(float)
        want = 100 * (reference_point(p0, goal, t + 1, cfg.reference_horizon) - p)
        assert np.allclose(get(obs, "ref_err"), want, atol=1e-4)
        assert get(obs, "phase")[0] == pytest.approx(t / cfg.reference_horizon)
        assert np.allclose(get(obs, "a_prev"), a)
        e = np.linalg.norm(p - info["p_ref"])
        smooth = 0.0 if t > 1 else -np.mean(a**2) / 1.5**2  # a_prev is 0 after the reset
        assert r == pytest.approx(np.exp(-50 * e) - e / 0.1 + 0.1 * smooth, abs=1e-5)
    env.close()


def test_twin_serves_the_tracking_variant_like_pybullet():
    cfg = make_task("tracking")
    twin = KinematicTrackingVectorEnv("iiwa", 4, config=cfg, dtype=torch.float64)
    obs, _ = twin.reset(seed=0)
    a = torch.full((4, 7), 0.3, dtype=torch.float64)
    obs, r, *_ = twin.step(a)
    get = twin.layout.get
    assert obs.shape == (4, twin.layout.dim) == (4, 7 + 7 + 3 + 3 + 1 + 3 + 7)
    assert torch.allclose(get(obs, "a_prev"), a.float()) and torch.allclose(
        get(obs, "phase"), torch.full((4, 1), 0.005)
    )
    want = 100 * (twin.reference(twin.t + 1) - twin.p)
    assert torch.allclose(get(obs, "ref_err").double(), want, atol=1e-4)
    state = twin.state_dict()
    obs2, r2, *_ = twin.step(a)
    twin.load_state_dict(state)
    obs3, r3, *_ = twin.step(a)
    assert torch.equal(obs2, obs3) and torch.equal(r2, r3)  # a_prev is part of the saved state


def test_a_task_is_named_whole_everywhere():
    """gym.make(…, task="tracking") is the named task (observation and reward); variant= alone, which
    would pair the tracking observation with the paper's reward, is refused, as is --set task.variant."""
    import gymnasium as gym

    import envs
    from envs.task import TASKS
    from structprior.errors import StructPriorError
    from tools.config import preset

    env = gym.make(envs.ENV_ID, robot="iiwa", task="tracking", episode_steps=50)
    assert env.unwrapped.cfg == make_task("tracking", episode_steps=50) and env.unwrapped.cfg.w_goal == 0.0
    env.close()
    vec = gym.make_vec(envs.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", robot="iiwa", task="tracking")
    assert vec.cfg == TASKS["tracking"]
    for make in (lambda: TrackingEnv("iiwa", variant="tracking"), lambda: make_task("paper", variant="tracking"),
                 lambda: KinematicTrackingVectorEnv("iiwa", 2, variant="tracking")):  # fmt: skip
        with pytest.raises(StructPriorError, match="name the whole task instead: task='tracking'"):
            make()
    with pytest.raises(StructPriorError, match="not both"):
        TrackingEnv("iiwa", config=make_task("paper"), task="tracking")
    with pytest.raises(StructPriorError, match="unknown task 'circle'"):
        TrackingEnv("iiwa", task="circle")
    with pytest.raises(StructPriorError, match="use --task NAME"):
        preset("quick", **{"task.variant": "tracking"})
