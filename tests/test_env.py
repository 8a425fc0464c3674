"""method §6 task in PyBullet: Gymnasium API, FK agreement with Pinocchio, reward, reproducibility."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pinocchio as pin
import pybullet
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import envs
import robots
from envs import TaskConfig, TrackingEnv
from envs.task import reward

ROBOTS = robots.names()


@pytest.fixture(scope="module", params=ROBOTS)
def env(request):
    e = TrackingEnv(request.param)
    yield e
    e.close()


def test_check_env_passes(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice about unbounded obs / unnormalised actions
        check_env(env, skip_render_check=True)


def test_gymnasium_make_and_render():
    e = gym.make(envs.ENV_ID, robot="iiwa", render_mode="rgb_array")
    e.reset(seed=0)
    img = e.render()
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8 and img.std() > 0
    e.close()


def _independent_fk(spec: robots.RobotSpec, names, q) -> np.ndarray:
    model = pin.buildModelFromUrdf(str(spec.urdf))
    data = model.createData()
    full = pin.neutral(model)
    for n, qi in zip(names, q):
        full[model.joints[model.getJointId(n)].idx_q] = qi
    pin.framesForwardKinematics(model, data, full)
    return data.oMf[model.getFrameId(spec.ee)].translation


def test_observed_ee_equals_pinocchio_fk(env):
    rng = np.random.default_rng(0)
    errs = []
    for i in range(10):
        obs, _ = env.reset(seed=i, options={"init_noise_std": 0.4})
        for _ in range(5):  # 10 × 5 = 50 states
            obs, *_ = env.step(rng.uniform(-env.a_max, env.a_max, env.n))
            p_pin = _independent_fk(env.spec_robot, env.chain.names, env.layout.get(obs, "q").astype(float))
            errs.append(np.abs(p_pin - env.layout.get(obs, "p_ee")).max())
    assert max(errs) < 1e-6


def _rollout(e: TrackingEnv, seed: int):
    obs, _ = e.reset(seed=seed, options={"init_noise_std": 0.1})
    rng = np.random.default_rng(seed)
    out, flags = [obs], []
    for _ in range(e.cfg.episode_steps):
        obs, r, term, trunc, _ = e.step(rng.uniform(-1, 1, e.n))
        out.append(obs)
        flags.append((term, trunc))
    return np.array(out), flags


def test_same_seed_same_episode_and_truncation_at_200():
    a_env, b_env = TrackingEnv("iiwa"), TrackingEnv("iiwa")  # two clients in one process
    a, flags = _rollout(a_env, 7)
    b_env.reset(seed=99)
    b, _ = _rollout(b_env, 7)
    assert np.array_equal(a, b)
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    c, _ = _rollout(a_env, 8)
    assert not np.array_equal(a[0, -3:], c[0, -3:])  # another seed, another target
    client = a_env._client
    a_env.close()
    b_env.close()
    with pytest.raises(pybullet.error, match="Not connected"):
        client.getNumJoints(0)


def test_reward_of_constructed_state():
    cfg = TaskConfig()
    p, g, pr = np.array([0.5, 0.0, 0.5]), np.array([0.5, 0.0, 0.53]), np.array([0.5, 0.01, 0.5])
    d = 0.03
    hand = 0.3 * (-math.tanh(d) + math.exp(-10 * d)) + 0.4 * math.exp(-5 * 0.01) + 0.3 * 1.0
    assert reward(cfg, p, pr, g)[0] == pytest.approx(hand, abs=1e-12)
    far = np.array([0.9, 0.0, 0.5])
    hand_far = 0.3 * (-math.tanh(0.4) + math.exp(-4.0)) + 0.4 * math.exp(-5 * math.hypot(0.4, 0.01))
    assert reward(cfg, far, pr, np.array([0.5, 0.0, 0.5]))[0] == pytest.approx(hand_far, abs=1e-12)


def test_env_reward_follows_formula_along_an_episode():
    e = TrackingEnv("iiwa")
    goal = np.array([0.6, 0.1, 0.4])
    obs, _ = e.reset(seed=0, options={"goal": goal})
    p0 = e.layout.get(obs, "p_ee").astype(float)
    for t in range(1, 4):
        obs, r, *_, info = e.step(np.full(7, 0.3))
        p = e.layout.get(obs, "p_ee").astype(float)
        p_ref = p0 + (t / 200) * (goal - p0)
        d = np.linalg.norm(p - goal)
        hand = 0.3 * (-math.tanh(d) + math.exp(-10 * d)) + 0.4 * math.exp(-5 * np.linalg.norm(p - p_ref))
        assert r == pytest.approx(hand, abs=1e-6) and np.allclose(info["p_ref"], p_ref, atol=1e-7)
    e.close()


def test_terminate_on_success_opt_in():
    e = TrackingEnv("iiwa", terminate_on_success=True)
    obs, _ = e.reset(seed=0)
    goal = e.layout.get(obs, "p_ee").astype(float)  # the start is the goal: d < 5 cm at once
    e.reset(seed=0, options={"goal": goal})
    _, _, term, trunc, info = e.step(np.zeros(7))
    assert term and not trunc and info["is_success"]
    e.close()


def test_bad_actions_are_value_errors():
    e = TrackingEnv("ur5")
    e.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        e.step(np.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        e.step(np.array([0, 0, np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match="NaN"):
        e.step(np.array([0, 0, np.inf, 0, 0, 0]))
    e.close()


def test_bad_robot_and_target_boxes():
    with pytest.raises(ValueError, match="iiwa, panda, ur5"):
        TrackingEnv("kuka")
    spec = robots.get("iiwa")
    from dataclasses import replace

    with pytest.raises(ValueError, match="empty"):
        TrackingEnv(replace(spec, target_low=(0.8, 0, 0), target_high=(0.4, 1, 1)))
    with pytest.raises(ValueError, match="finite"):
        TrackingEnv(replace(spec, target_low=(0, 0, float("nan"))))
    with pytest.raises(ValueError, match="unreachable"):
        TrackingEnv(replace(spec, target_low=(3.0, 3.0, 3.0), target_high=(4.0, 4.0, 4.0)), max_target_tries=2000)


def test_step_after_the_episode_ended_needs_a_reset():
    """Gymnasium's convention, enforced: after terminated or truncated, reset() before step(); the
    error is a ValueError and Gymnasium's ResetNeeded (what OrderEnforcing raises before a reset)."""
    e = TrackingEnv("ur5", episode_steps=2)
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        e.step(np.zeros(6))  # before the first reset
    e.reset(seed=0)
    e.step(np.zeros(6))
    assert e.step(np.zeros(6))[3]
    with pytest.raises(ValueError, match=r"truncated at step 2\): call reset\(\)"):
        e.step(np.zeros(6))
    e.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):  # a refused action leaves the episode running
        e.step(np.zeros(5))
    assert not e.step(np.zeros(6))[3]
    e.close()
    e.close()  # a second close does nothing
    with pytest.raises(ValueError, match="closed"):
        e.step(np.zeros(6))
    with pytest.raises(ValueError, match="closed"):
        e.reset(seed=0)


def test_vector_env_autoresets_ended_episodes():
    from envs.vector import make_vector_env

    v = make_vector_env("pybullet", "ur5", 2, TaskConfig(episode_steps=2))
    v.reset(seed=0)
    flags = [v.step(np.zeros((2, 6), dtype=np.float32))[3].tolist() for _ in range(5)]
    assert flags == [[False, False], [True, True], [False, False], [False, False], [True, True]]
    with pytest.raises(ValueError, match=r"shape \(2, 6\)"):
        v.step(np.zeros(6))
    with pytest.raises(ValueError, match="num_envs"):
        make_vector_env("pybullet", "ur5", 0)
    v.close()


def test_actions_of_any_real_array_type_step_alike_and_are_clipped():
    e = TrackingEnv("ur5")
    a = [0.3, -0.2, 0.1, 0.0, 2.0, -0.4]
    obs = []
    for x in (np.array(a), a, torch.tensor(a, requires_grad=True), np.array(a, dtype=np.float32)):
        e.reset(seed=0)
        obs.append(e.step(x)[0])
    assert all(np.allclose(o, obs[0], atol=1e-6) for o in obs)
    e.reset(seed=0)
    e.step(np.array([1e300, -1e300, 0, 0, 0, 0]))
    assert e.a_prev.tolist() == [e.a_max, -e.a_max, 0, 0, 0, 0]
    for bad, msg in ((np.full(6, 0.1j), "real numbers"), (["0.1"] * 6, "real numbers"), (np.zeros((1, 6)), "a batch")):
        with pytest.raises(ValueError, match=msg):
            e.step(bad)
    e.close()


def test_reset_options_are_checked():
    e = TrackingEnv("ur5")
    for options, msg in (
        ({"goal": [0.3, np.nan, 0.3]}, "finite"),
        ({"goal": [0.3, 0.3]}, "three"),
        ({"goal": [5.0, 0.0, 0.0]}, "beyond its reach"),
        ({"init_noise_std": -1.0}, "≥ 0"),
        ({"gaol": [0.3, 0.0, 0.3]}, "unknown reset option 'gaol'"),
    ):
        with pytest.raises(ValueError, match=msg):
            e.reset(seed=0, options=options)
    obs, _ = e.reset(seed=0, options={"goal": (0.3, 0.1, 0.3), "init_noise_std": 0})
    assert np.allclose(e.layout.get(obs, "goal"), [0.3, 0.1, 0.3])
    e.close()


def test_every_task_field_is_checked_in_one_place():
    from envs.task import FIELD_RULES, make_task

    assert set(FIELD_RULES) | {"variant"} == set(TaskConfig().to_dict())
    for field, bad in (
        ("physics_steps", -5),
        ("physics_steps", 2.5),
        ("time_step", float("nan")),
        ("episode_steps", True),
        ("w_goal", float("inf")),
        ("terminate_on_success", "false"),
        ("track_lin_scale", 0.0),
        ("variant", 3),
    ):
        with pytest.raises(ValueError, match=field if field != "variant" else "variant"):
            TaskConfig(**{field: bad})
    with pytest.raises(ValueError, match="physics_steps"):  # a run's config.json edited by hand
        TaskConfig.from_dict(TaskConfig().to_dict() | {"physics_steps": "10"})
    with pytest.raises(ValueError, match="unknown task field"):
        make_task("paper", episode_stpes=3)
    with pytest.raises(ValueError, match="unknown task field"):
        TrackingEnv("ur5", episode_stpes=3)
    cfg = TaskConfig(gravity=-10, time_step=np.float32(0.01), episode_steps=np.int64(20))
    assert type(cfg.gravity) is float and type(cfg.time_step) is float and type(cfg.episode_steps) is int
    assert TaskConfig.from_dict(cfg.to_dict()) == cfg


def test_building_and_stepping_an_env_prints_nothing():
    """pybullet's C banners (build time on import, ``argv[0]=`` on connect) are swallowed (envs/bullet.py)."""
    import subprocess
    import sys

    code = "from envs import TrackingEnv; e = TrackingEnv('iiwa'); e.reset(seed=0); e.step(e.action_space.sample())"
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout == "" and out.stderr == ""
