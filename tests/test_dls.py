"""The DLS reference controller tracks the task (the full 20-episode figure is in tools/bench_env.py)."""

from __future__ import annotations

import pytest

from envs import TrackingEnv
from envs.dls import DLSController
from envs.evaluation import evaluate_policy, stability_study


@pytest.mark.parametrize("robot", ["iiwa", "panda", "ur5"])
def test_dls_tracks(robot):
    env = TrackingEnv(robot)
    summary, rows = evaluate_policy(env, DLSController.for_env(env), episodes=4)
    assert len(rows) == 4
    assert summary["success"]["mean"] == 1.0
    assert summary["rmse"]["mean"] < 0.02 and summary["max_deviation"]["mean"] < 0.02
    env.close()


def test_stability_study_levels():
    env = TrackingEnv("iiwa")
    out = stability_study(env, DLSController.for_env(env), episodes=2, levels=(0.05, 0.25))
    assert list(out) == [0.05, 0.25]
    assert out[0.05]["stability_success"]["mean"] == 1.0
    env.close()


def test_evaluate_dls_command(capsys):
    import torch
    from conftest import one_line_error

    from tools.evaluate import main

    before = torch.get_num_threads()
    try:
        assert main(["dls", "--robot", "ur5", "--episodes", "2", "--threads", "1"]) == 0
        assert torch.get_num_threads() == 1  # evaluate picks its threads as train does
    finally:
        torch.set_num_threads(before)
    out = capsys.readouterr().out
    assert "dls on ur5" in out and "rmse" in out
    assert "--threads must be between 1 and 1024" in one_line_error(capsys, main, ["dls", "--threads", "0"])
