"""Any trajectory (issue 27): the families and timing laws, a user's file, the reachability refusals, the
DLS reference on every family, the preview field, and the twin against PyBullet on a curved path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import robots
from envs import TrackingEnv, make_task
from envs import task as T
from envs.dls import DLSController
from envs.evaluation import evaluate_policy
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.trajectory import (FAMILIES, arc, check_followable, figure8, line_path, read_path_file, retime,
                             spline)  # fmt: skip
from structprior.errors import StructPriorError
from tests.conftest import one_line_error

DT = make_task("tracking").control_dt


def figure_eight_csv(path, centre, width=0.30, height=0.20, seconds=8.0) -> None:
    """The README's user path: a 30 × 20 cm figure-eight in the y–z plane through ``centre``."""
    t = np.linspace(0.0, seconds, 400)
    s = t / seconds
    pts = np.asarray(centre) + np.stack([0 * s, 0.5 * width * np.sin(2 * np.pi * s), 0.5 * height * np.sin(4 * np.pi * s)], 1)
    np.savetxt(path, np.column_stack([t, pts]), delimiter=",", header="t,x,y,z")


@pytest.fixture(scope="module")
def iiwa():
    env = TrackingEnv("iiwa", make_task("tracking"))
    yield env
    env.close()


def test_a_line_at_constant_speed_is_the_papers_reference():
    p0, g = np.array([0.1, 0.2, 0.5]), np.array([0.4, -0.1, 0.3])
    path = line_path(p0, g, 200)
    want = np.array([T.reference_point(p0, g, t, 200) for t in range(201)])
    assert np.allclose(path, want, atol=1e-15)
    # minimum jerk: the same ends, at rest at both (first and last steps shorter than the middle ones)
    mj = line_path(p0, g, 200, "min_jerk")
    step = np.linalg.norm(np.diff(mj, axis=0), axis=1)
    assert np.allclose(mj[[0, -1]], [p0, g]) and step[0] < 0.01 * step[100] and step[-1] < 0.01 * step[100]


def test_shapes_start_at_p0_and_are_retimed_by_arc_length():
    p0, s = np.array([0.5, 0.0, 0.5]), np.linspace(0, 1, 1024)
    u, v = np.eye(3)[0], np.eye(3)[1]
    for dense in (arc(p0, s, 0.1, np.pi, u, v), figure8(p0, s, 0.3, 0.2, u, v),
                  spline(np.array([p0, p0 + [0.1, 0, 0], p0 + [0.1, 0.1, 0.05]]), s)):  # fmt: skip
        path = retime(dense, 200, "constant")
        step = np.linalg.norm(np.diff(path, axis=0), axis=1)
        assert np.allclose(path[0], p0) and step.std() < 0.05 * step.mean()  # constant speed
    half = arc(p0, np.array([1.0]), 0.1, np.pi, u, v)[0]
    assert np.allclose(half, p0 + [0.2, 0, 0])  # half a turn: the diametrically opposite point


@pytest.mark.parametrize("family", FAMILIES)
def test_dls_tracks_every_family_within_its_measured_error(family):
    """The ceiling of every table: measured 1.1–4.4 mm RMSE (both timing laws), every episode tracked."""
    for timing in ("constant", "min_jerk"):
        env = TrackingEnv("iiwa", make_task("tracking", trajectory=family, timing=timing))
        s, rows = evaluate_policy(env, DLSController.for_env(env), 4)
        env.close()
        assert s["rmse"]["mean"] < 0.005 and s["tracked"]["mean"] == 1.0, (family, timing, s["rmse"])
        assert s["max_deviation"]["mean"] < 0.005  # against the curve itself, not the chord to the goal


def test_each_family_refuses_a_path_the_arm_cannot_follow(iiwa):
    p0, s, q0 = iiwa.home_ee, np.linspace(0, 1, 1024), iiwa.home
    u, v = np.eye(3)[0], np.eye(3)[2]
    args = (iiwa.kin, q0, iiwa.lower, iiwa.upper, iiwa.a_max, DT, iiwa.reach, iiwa.chain.origins[0])
    cases = {
        "line": (line_path(p0, p0 + [1.5, 0, 0], 200), "workspace"),
        "arc": (retime(arc(p0, s, 0.8, np.pi, u, v), 1000, "constant"), "workspace"),
        "figure8": (retime(figure8(p0, s, 0.6, 0.4, u, v), 20, "constant"), "too fast"),
        "spline": (retime(spline(np.array([p0, iiwa.chain.origins[0] + [0.0, 0.05, 0.05], p0 + [0.1, 0.1, 0]]), s),
                          200, "constant"),
                   "through the base"),
    }  # fmt: skip
    for family, (path, why) in cases.items():
        with pytest.raises(StructPriorError) as err:
            check_followable(path, *args)
        msg = str(err.value)
        assert why in msg and "at point" in msg and "\n" not in msg, (family, msg)
    check_followable(line_path(p0, p0 + [0.0, 0.1, -0.1], 200), *args)  # a followable one passes


def test_a_users_csv_path_is_resampled_followed_and_refused_when_out_of_reach(tmp_path, capsys, iiwa):
    from tools.evaluate import main as evaluate_main

    good = tmp_path / "eight.csv"
    figure_eight_csv(good, iiwa.home_ee)
    path = read_path_file(good, DT)
    assert path.shape == (int(np.ceil(8.0 / DT)) + 1, 3) and np.allclose(path[0], iiwa.home_ee)
    env = TrackingEnv("iiwa", make_task("tracking", trajectory=str(good)))
    obs, info = env.reset(seed=0)
    assert env.cfg.episode_steps == len(path) - 1 and np.allclose(info["path"], path)
    s, _ = evaluate_policy(env, DLSController.for_env(env), 1)
    env.close()
    assert s["tracked"]["mean"] == 1.0 and s["rmse"]["mean"] < 0.01  # measured 5.6 mm: 0.2 m/s through curves
    assert evaluate_main(["dls", "--trajectory", str(good), "--episodes", "1"]) == 0
    far = tmp_path / "far.csv"
    figure_eight_csv(far, iiwa.home_ee + [2.0, 0, 0])
    assert "out of the arm's reach" in one_line_error(capsys, evaluate_main, ["dls", "--trajectory", str(far)])
    fast = tmp_path / "fast.npy"
    t = np.linspace(0, 0.5, 50)
    np.save(fast, np.column_stack([t, iiwa.home_ee + np.outer(t / 0.5, [0.0, 0.6, -0.3])]))
    assert "too fast" in one_line_error(capsys, evaluate_main, ["dls", "--trajectory", str(fast)])


@pytest.mark.parametrize("rows, says", [
    ("t,x,y,z\n0,0.5,0,0.5\n", "2 to"),
    ("0,0.5,0,0.5\n0.5,0.5,0.1\n", "not t, x, y, z numbers"),
    ("0,0.5,0,0.5\n0.5,nan,0.1,0.5\n", "NaN or inf"),
    ("0.1,0.5,0,0.5\n0.5,0.5,0.1,0.5\n", "t must start at 0"),
    ("0,0.5,0,0.5\n0.5,0.5,0.1,0.5\n0.5,0.5,0.2,0.5\n", "increase (row 3)"),
    ("0,0.5,0,0.5\n0.5,x,0.1,0.5\n", "not t, x, y, z numbers"),
])  # fmt: skip
def test_a_bad_trajectory_file_is_one_line(tmp_path, capsys, rows, says):
    from tools.evaluate import main as evaluate_main

    f = tmp_path / "p.csv"
    f.write_text(rows)
    assert says in one_line_error(capsys, evaluate_main, ["dls", "--trajectory", str(f)])
    assert "no trajectory file" in one_line_error(capsys, evaluate_main, ["dls", "--trajectory", "none.csv"])
    assert "unknown trajectory family" in one_line_error(capsys, evaluate_main, ["dls", "--trajectory", "helix"])


def test_the_paper_task_keeps_the_papers_line():
    with pytest.raises(StructPriorError, match="paper's line"):
        make_task("paper", trajectory="arc")
    with pytest.raises(StructPriorError, match="paper's line"):
        make_task("paper", preview=2)
    assert T.observation_layout(make_task("paper"), 7).names == ("q", "qd", "p_ee", "goal")


def test_the_preview_field_is_the_path_ahead():
    cfg = make_task("tracking", trajectory="figure8", preview=3, preview_stride=5)
    env = TrackingEnv("iiwa", cfg)
    obs, info = env.reset(seed=1)
    for _ in range(7):
        obs, *_ = env.step(np.zeros(7))
    env.close()
    p, path = env.layout.get(obs, "p_ee"), info["path"]
    want = np.concatenate([100 * (path[7 + 1 + 5 * k] - p) for k in (1, 2, 3)])
    assert env.layout.get(obs, "preview").shape == (9,) and np.allclose(env.layout.get(obs, "preview"), want, atol=1e-4)


def test_the_twin_follows_pybullet_on_a_curved_path_as_on_a_line(tmp_path, iiwa):
    """The same user path in both, the same actions (DLS on PyBullet's observations): the end-effectors stay
    within 5 mm, and the reference, preview and reward agree."""
    f = tmp_path / "eight.csv"
    figure_eight_csv(f, iiwa.home_ee, seconds=4.0)
    cfg = make_task("tracking", trajectory=str(f), preview=2)
    pb = TrackingEnv("iiwa", cfg)
    kin = KinematicTrackingVectorEnv(robots.resolve("iiwa"), 1, config=cfg, dtype=torch.float64)
    obs, info = pb.reset(seed=0)
    o_kin, info_kin = kin.reset(seed=0)
    assert np.allclose(info_kin["path"][0].numpy(), info["path"]) and kin.cfg.episode_steps == pb.cfg.episode_steps
    dls = DLSController.for_env(pb)
    dls.reset(obs, info)
    worst = 0.0
    for k in range(pb.cfg.episode_steps):
        a = dls.act(obs)
        obs, r, *_ = pb.step(a)
        o_kin, r_kin, *_ = kin.step(torch.as_tensor(a[None], dtype=torch.float64))
        worst = max(worst, float(np.linalg.norm(pb.layout.get(obs, "p_ee") - kin.p[0].numpy())))
        assert np.allclose(pb.layout.get(obs, "preview"), kin.layout.get(o_kin, "preview")[0].numpy(), atol=0.5)
        assert abs(r - float(r_kin[0])) < 0.05, k
    pb.close()
    assert worst < 0.005, f"twin {worst * 1000:.2f} mm from PyBullet"
