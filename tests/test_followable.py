"""task.followable (issue 29): a tracking task that draws only references the arm can follow, so that
the strict ``tracked`` criterion measures the controller, not the draw. Measured on the validation
targets: SO-100 follows 3 of 20 of its random lines (the kinematic DLS check), DLS tracks 0.60 of them;
with followable lines DLS tracks every one. Also: the first joint in the root frame (TIAGo's arm sits on
a torso, its chain frame is not the root's)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import robots
from envs import TrackingEnv, make_task
from envs.dls import DLSController
from envs.evaluation import HELD_OUT_SEED, evaluate_policy
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.trajectory import check_followable, line_path
from structprior.errors import StructPriorError

FOLLOWABLE = make_task("tracking", followable=True)


def _check(env, path) -> None:
    check_followable(path, env.kin, env.home, env.lower, env.upper, env.a_max, env.cfg.control_dt, env.reach,
                     env.first_joint)  # fmt: skip


def _followable_count(env, episodes: int) -> int:
    """How many of the env's episodes' lines p_0 → g pass the check."""
    n = 0
    for i in range(episodes):
        env.reset(seed=HELD_OUT_SEED + i)
        try:
            _check(env, line_path(env.p0, env.goal, env.cfg.reference_horizon))
            n += 1
        except StructPriorError:
            pass
    return n


def test_followable_lines_are_what_dls_tracks_on_a_small_arm():
    plain = TrackingEnv("so100", make_task("tracking"))
    follow = TrackingEnv("so100", FOLLOWABLE)
    try:
        assert _followable_count(plain, 10) <= 5  # most of SO-100's random lines cannot be followed
        s_plain = evaluate_policy(plain, DLSController.for_env(plain), 10)[0]
        s_follow = evaluate_policy(follow, DLSController.for_env(follow), 10)[0]
        for i in range(3):  # every drawn reference is the line to its goal, and passes the check
            _, info = follow.reset(seed=HELD_OUT_SEED + i)
            assert np.allclose(info["path"], line_path(follow.p0, follow.goal, follow.cfg.reference_horizon))
            _check(follow, info["path"])
    finally:
        plain.close(), follow.close()
    assert s_plain["tracked"]["mean"] <= 0.8 and s_follow["tracked"]["mean"] == 1.0, (s_plain, s_follow)


def test_the_twin_draws_followable_lines_too():
    spec = robots.resolve("so100")
    kin = KinematicTrackingVectorEnv(spec, 6, config=FOLLOWABLE, dtype=torch.float64)
    pb = TrackingEnv(spec, FOLLOWABLE)
    try:
        kin.reset(seed=3)
        for path in kin.path.numpy():
            assert np.allclose(path[0], kin.p0[0].numpy()) and np.allclose(np.diff(path, 2, axis=0), 0, atol=1e-9)
            _check(pb, path)  # a straight line at constant speed, and followable
    finally:
        pb.close()


def test_a_given_goal_is_checked_when_the_task_draws_followable_lines():
    env = TrackingEnv("so100", FOLLOWABLE)
    try:
        env.reset(seed=HELD_OUT_SEED)
        ok = env.goal.copy()
        _, info = env.reset(seed=0, options={"goal": ok})
        assert np.allclose(info["path"][-1], ok) and np.allclose(env.goal, ok)
        env.step(np.zeros(env.n))
        base = env.first_joint
        with pytest.raises(StructPriorError, match="cannot follow") as exc:  # through the base: refused
            env.reset(seed=0, options={"goal": base + [0.0, 0.0, 0.01]})
        assert "\n" not in str(exc.value)
        with pytest.raises(StructPriorError, match="call reset"):  # no episode runs after a refused reset
            env.step(np.zeros(env.n))
    finally:
        env.close()


def test_the_paper_task_has_no_followability_check():
    with pytest.raises(StructPriorError, match="paper's line"):
        make_task("paper", followable=True)
    assert make_task("paper").followable is False and make_task("tracking").followable is False


def test_the_first_joint_is_in_the_root_frame():
    """Every reachable end-effector lies within reach of the first joint; TIAGo's arm (base: its torso)
    breaks that for the chain-frame origin, which is 0.89 m away in z."""
    env = TrackingEnv("tiago_arm", make_task("tracking"))
    try:
        assert np.linalg.norm(env.home_ee - env.first_joint) <= env.reach
        assert np.linalg.norm(env.home_ee - env.chain.origins[0]) > env.reach
        for i in range(5):
            env.reset(seed=HELD_OUT_SEED + i)
            assert np.linalg.norm(env.goal - env.first_joint) <= env.reach
    finally:
        env.close()
    iiwa = TrackingEnv("iiwa", make_task("tracking"))  # base = the URDF's root: the two agree
    try:
        assert np.allclose(iiwa.first_joint, iiwa.chain.origins[0])
    finally:
        iiwa.close()
