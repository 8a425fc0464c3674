"""Issue-11 structure: any serial URDF is a robot, the twin is a registered vector env, presets pick
their prior, and an observation field added in one place reaches every consumer."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import one_line_error
from conftest import quick_train as train_main

import envs
import robots
from agents import ACTORS, NetConfig, make_actor
from envs import task as T
from envs.dls import DLSController
from envs.evaluation import evaluate_policy
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.tracking_env import TrackingEnv
from structprior import build_prior, extract_chain
from tools.evaluate import main as evaluate_main

XARM = robots.example_robot_data_share() / "example-robot-data/robots/xarm_description/urdf/xarm7.urdf"
TINY = ["--device", "cpu", "--steps", "400", "--warmup", "200", "--batch-size", "32", "--eval-episodes", "1"]


def test_bare_urdf_trains_in_the_twin_records_its_spec_and_evaluates(tmp_path, capsys):
    run = tmp_path / "xarm"
    home = [0.0, 0.3, 0.0, 1.2, 0.0, 0.9, 0.0]
    argv = ["--robot", str(XARM), "--actor", "mlp", "--sim", "kinematic", "--num-envs", "4", "--out", str(run), *TINY]
    assert train_main([*argv, "--set", f"robot.home={json.dumps(home)}"]) == 0
    cfg = json.loads((run / "config.json").read_text())
    spec = cfg["robot_spec"]
    assert spec["name"] == "xarm7" and spec["home"] == home and spec["ee"] == "link_eef"
    assert all(lo < hi for lo, hi in zip(spec["target_low"], spec["target_high"]))
    assert cfg["task"]["variant"] == "paper" and cfg["task"]["w_track"] == 0.4 and cfg["prior"] == "urdf"
    assert json.loads((run / "reference.json").read_text())["success"]["mean"] == 1.0  # DLS on the derived task
    capsys.readouterr()
    assert evaluate_main([str(run), "--episodes", "1"]) == 0
    assert "rmse" in capsys.readouterr().out


def test_urdf_that_cannot_become_a_task_is_one_line(tmp_path, capsys, write_urdf):
    from conftest import urdf_text

    fixed = write_urdf(urdf_text([("j", "fixed", "a", "b", "0 0 1")]), "fixed.urdf")
    err = one_line_error(capsys, train_main, ["--robot", str(fixed), "--out", str(tmp_path / "r"), *TINY])
    assert "fixed.urdf" in err or "actuated" in err
    assert not (tmp_path / "r").exists()  # nothing created for a robot that cannot train
    assert "home" in one_line_error(
        capsys, train_main, ["--robot", "iiwa", "--set", "robot.home=[0, 1]", "--out", str(tmp_path / "h"), *TINY]
    )
    assert "neither" in one_line_error(capsys, evaluate_main, ["dls", "--robot", "no_such_arm"])


def test_presets_choose_their_prior(tmp_path):
    def prior_of(*args):
        out = tmp_path / "_".join(args)
        assert train_main([*args, "--out", str(out), *TINY, "--steps", "200"]) == 0
        return json.loads((out / "config.json").read_text())["prior"], json.loads((out / "prior.json").read_text())

    (paper, p_json), (quick, q_json) = prior_of("--preset", "paper", "--actor", "mlp"), prior_of("--actor", "mlp")
    assert (paper, quick) == ("paper", "urdf")
    assert p_json["source"]["preset"] == "paper" and q_json["source"]["preset"] == "urdf"
    assert p_json["l"] != q_json["l"]  # the paper's printed link lengths, not the URDF's


def test_twin_is_a_registered_vector_env():
    vec = gym.make_vec(envs.ENV_ID, num_envs=5, vectorization_mode="vector_entry_point", robot="ur5")
    assert isinstance(vec.unwrapped if hasattr(vec, "unwrapped") else vec, KinematicTrackingVectorEnv)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (5, vec.layout.dim) == (5, 18)
    obs, r, term, trunc, _ = vec.step(np.zeros((5, 6), dtype=np.float32))
    assert r.shape == (5,) and not term.any() and not trunc.any()
    vec.close()


def test_a_new_observation_field_is_one_entry(monkeypatch):
    """Add a field (the phase t/T) and a variant that uses it, in envs.task only: both simulators,
    the DLS controller, the metrics recorder and all four actors serve it unchanged."""
    phase = T.FieldDef(lambda n, c: 1, "1", "episode phase t/T", lambda s, c: T.column(s.t / c.episode_steps, s.p_ee))
    monkeypatch.setitem(T.FIELDS, "phase", phase)
    monkeypatch.setitem(T.VARIANT_FIELDS, "probe", (*T.VARIANT_FIELDS["paper"], "phase"))
    cfg = T.TaskConfig(variant="probe", episode_steps=20, reference_horizon=20)
    env = TrackingEnv("iiwa", cfg)
    layout = env.layout
    assert layout.dim == 21 and layout.slice("phase") == slice(20, 21)
    summary, _ = evaluate_policy(env, DLSController.for_env(env), episodes=1)
    assert summary["success"]["mean"] == 1.0
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.zeros(7))
    assert layout.get(obs, "phase")[0] == pytest.approx(1 / 20)
    twin = KinematicTrackingVectorEnv("iiwa", 3, config=cfg)
    tobs, _ = twin.reset(seed=0)
    tobs, *_ = twin.step(torch.zeros(3, 7))
    assert tobs.shape == (3, 21) and torch.allclose(layout.get(tobs, "phase"), torch.full((3, 1), 1 / 20))
    spec = robots.get("iiwa")
    prior = build_prior(extract_chain(spec.urdf, ee=spec.ee, base=spec.base))
    for kind in ACTORS:
        a = make_actor(kind, prior, NetConfig(), 1.5, layout)(tobs)
        assert a.shape == (3, 7)
    env.close()
