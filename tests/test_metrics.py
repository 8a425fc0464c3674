"""method §7 metrics on synthetic trajectories whose answers are known by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs.metrics import EpisodeRecorder, episode_metrics, stability_metrics
from envs.task import TaskConfig, observation_layout


def line(xs, y=0.0):
    return np.array([[x, y, 0.0] for x in xs])


def test_episode_metrics_by_hand():
    # goal at x = 1; the ee moves 0 → 0.3 → 0.6 → 0.97 → 0.97 while 0.1 off the reference in y
    p_ref = line([0.0, 0.25, 0.5, 0.75, 1.0])
    p_ee = np.array([[0.0, 0.0, 0], [0.3, 0.1, 0], [0.6, 0.1, 0], [0.97, 0.1, 0], [0.97, 0.0, 0]])
    goal = np.array([1.0, 0.0, 0.0])
    actions = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 1.0]])
    m = episode_metrics(p_ee, p_ref, goal, np.array([1.0, 2.0, 3.0, 4.0]), actions)
    assert m["return"] == 10.0
    assert m["success"] == 1.0 and m["time_to_success"] == 4.0  # d = 0.104 at step 3, 0.03 at step 4
    assert m["min_distance"] == pytest.approx(0.03)
    e = [math.hypot(0.05, 0.1), math.hypot(0.1, 0.1), math.hypot(0.22, 0.1), 0.03]
    assert m["rmse"] == pytest.approx(math.sqrt(sum(v * v for v in e) / 4))
    assert m["max_deviation"] == pytest.approx(0.1)
    assert m["end_point_error"] == pytest.approx(0.03)
    assert m["path_length"] == pytest.approx(math.hypot(0.3, 0.1) + 0.3 + 0.37 + 0.1)
    assert m["action_smoothness"] == pytest.approx((1 + 1 + 0) / 3)


def test_failure_has_nan_time_to_success():
    p = line([0.0, 0.1, 0.2])
    m = episode_metrics(p, p, np.array([1.0, 0, 0]), np.zeros(2), np.zeros((2, 3)))
    assert m["success"] == 0.0 and math.isnan(m["time_to_success"])
    assert m["rmse"] == 0.0 and m["min_distance"] == pytest.approx(0.8)


def test_stability_metrics_by_hand():
    p_ref = line([0.0] * 6)
    errs = [0.0, 0.08, 0.06, 0.07, 0.03, 0.01]  # V falls at k = 1→2, 3→4, 4→5
    p_ee = line(errs)
    s = stability_metrics(p_ee, p_ref)
    assert s["negative_dV_ratio"] == pytest.approx(3 / 5)
    assert s["final_error"] == pytest.approx(0.01)
    assert s["recovery_step"] == 4.0 and s["stability_success"] == 1.0
    s = stability_metrics(line([0.0, 0.01, 0.06]), line([0.0] * 3))
    assert s["recovery_step"] == 2.0 and s["stability_success"] == 0.0


def test_recorder_collects_what_metrics_need():
    rec = EpisodeRecorder(observation_layout(TaskConfig(), 1), TaskConfig())
    obs = lambda q, p: np.array([q, 0.0, p, 0.0, 0.0, 1.0, 0.0, 0.0])  # noqa: E731  n = 1
    rec.reset(obs(0.0, 0.0), {"p_ref": np.zeros(3)})
    rec.step(np.array([0.5]), obs(0.1, 0.5), 1.0, {"p_ref": np.array([0.5, 0, 0])})
    rec.step(np.array([0.5]), obs(0.2, 0.98), 2.0, {"p_ref": np.array([1.0, 0, 0])})
    m = rec.metrics()
    assert m["return"] == 3.0 and m["success"] == 1.0 and m["time_to_success"] == 2.0
    assert m["rmse"] == pytest.approx(math.sqrt(0.02**2 / 2))


def test_success_threshold_has_one_source_the_task_config():
    """The recorder's success and recovery use the env's TaskConfig.success_threshold, not a constant."""
    p_ref = line([0.0] * 3)
    p_ee = line([0.0, 0.06, 0.08])  # 8 cm from the goal at the end, 6 cm before
    goal = np.array([0.0, 0.0, 0.0])
    obs = lambda q, p: np.array([q, 0.0, p, 0.0, 0.0, *goal])  # noqa: E731  n = 1

    def run(cfg):
        rec = EpisodeRecorder(observation_layout(cfg, 1), cfg)
        rec.reset(obs(0.0, 0.0), {"p_ref": p_ref[0]})
        for k in (1, 2):
            rec.step(np.zeros(1), obs(0.0, p_ee[k, 0]), 0.0, {"p_ref": p_ref[k]})
        return rec.metrics()

    default, wide = run(TaskConfig()), run(TaskConfig(success_threshold=0.1))
    assert default["success"] == 0.0 and default["stability_success"] == 0.0
    assert wide["success"] == 1.0 and wide["time_to_success"] == 1.0 and wide["stability_success"] == 1.0
    assert episode_metrics(p_ee, p_ref, goal, np.zeros(2), np.zeros((2, 1)))["success"] == 0.0  # default task's
    with pytest.raises(ValueError, match="TaskConfig"):
        EpisodeRecorder(observation_layout(TaskConfig(), 1), 0.05)
    with pytest.raises(ValueError, match="threshold"):
        stability_metrics(p_ee, p_ref, threshold=float("nan"))


def test_evaluation_uses_the_env_threshold():
    from envs import TrackingEnv
    from envs.evaluation import run_episode

    env = TrackingEnv("ur5", success_threshold=0.2, episode_steps=3)
    rec = run_episode(env, lambda obs: np.zeros(env.n), seed=0)
    env.close()
    assert rec.threshold == 0.2 and rec.cfg is env.cfg


def test_tracked_needs_every_step_within_2cm_and_the_end_within_1cm():
    """The strict criterion (issue 26): max time-aligned error ≤ 2 cm and end-point error ≤ 1 cm."""
    from envs.metrics import TRACKED_END_ERROR, TRACKED_MAX_ERROR, episode_metrics

    assert (TRACKED_MAX_ERROR, TRACKED_END_ERROR) == (0.02, 0.01)
    T = 50
    goal = np.array([0.5, 0.0, 0.5])
    p_ref = np.linspace([0.0, 0.0, 0.5], goal, T + 1)
    r, a = np.zeros(T), np.zeros((T, 7))

    def tracked(bump: float, end: float) -> float:
        p = p_ref.copy()
        p[20, 1] += bump  # one step off the reference, sideways
        p[-1, 1] += end  # the last step off the goal (and off the reference's end)
        m = episode_metrics(p, p_ref, goal, r, a)
        assert m["max_tracking_error"] == pytest.approx(max(bump, end))
        return m["tracked"]

    assert tracked(0.019, 0.009) == 1.0
    assert tracked(0.021, 0.009) == 0.0  # one step past 2 cm
    assert tracked(0.019, 0.011) == 0.0  # ends past 1 cm
    assert tracked(0.0, 0.0) == 1.0


@pytest.mark.parametrize("robot", ["iiwa", "panda", "ur5"])
def test_dls_tracks_by_the_strict_criterion(robot):
    """DLS is the ceiling: wherever it tracks, it must pass the criterion the learners are held to."""
    from envs import TrackingEnv
    from envs.dls import DLSController
    from envs.evaluation import evaluate_policy

    env = TrackingEnv(robot, task="tracking")
    try:
        summary, _ = evaluate_policy(env, DLSController.for_env(env), 5)
    finally:
        env.close()
    assert summary["tracked"]["mean"] == 1.0 and summary["max_tracking_error"]["mean"] < 0.02
