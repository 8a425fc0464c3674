"""Rerun recordings, read back with rerun-sdk's own reader: entity paths and logged values."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import robots
from structprior import StructuralPrior
from tools.structprior_cli import main as sp_main
from tools.train import main as train_main
from tools.viz import read_recording, tensor_values


def test_prior_recording(tmp_path, capsys):
    rrd = tmp_path / "p.rrd"
    assert sp_main(["build", "iiwa", "--out", str(tmp_path / "p.json"), "--rerun", str(rrd)]) == 0
    ents = read_recording(rrd)
    prior = StructuralPrior.load(tmp_path / "p.json")
    for key in ("D", "C", "S", "P"):
        assert f"/prior/heatmap/{key}" in ents
        (logged,) = tensor_values(ents[f"/prior/{key}"])
        assert np.allclose(logged, getattr(prior, key), atol=1e-12)
    assert {"/prior/w", "/chain/joint_origins", "/chain/links", "/prior/joints"} <= set(ents)
    assert any(p.startswith("/lbr_iiwa/visual_geometries/lbr_iiwa_link_7") for p in ents)  # the URDF model


def test_training_recording_holds_the_models_biases(tmp_path):
    run = tmp_path / "gt"
    args = ["--steps", "400", "--warmup", "200", "--batch-size", "16", "--eval-every", "400", "--eval-episodes", "1"]
    assert train_main(["--actor", "gt", "--device", "cpu", "--out", str(run), "--rerun", *args]) == 0
    ents = read_recording(run / "recording.rrd")
    for path in (
        "/train/return",
        "/train/critic_loss",
        "/eval/success",
        "/eval/rmse",
        "/eval/max_deviation",
        "/transforms",
        "/rollout/ee_path",
        "/rollout/reference",
        "/rollout/target",
        "/rollout/attention/layer0",
        "/bias/layer1/alpha/head3",
    ):
        assert path in ents, path
    from tools.evaluate import load_policy

    policy, _, _ = load_policy(str(run))
    with torch.no_grad():
        B = policy.actor.structural_biases().numpy()
    assert B.shape == (2, 4, 7, 7)
    for layer in range(2):
        for h in range(4):
            (logged,) = tensor_values(ents[f"/bias/layer{layer}/head{h}"])
            assert np.allclose(logged, B[layer, h], atol=1e-6)
    att = tensor_values(ents["/rollout/attention/layer0"])
    assert len(att) == 200 and att[0].shape == (4, 7, 7) and np.allclose(att[0].sum(-1), 1.0, atol=1e-5)


@pytest.mark.parametrize("robot", robots.names())
def test_inspect_dls_every_robot(robot, tmp_path, capsys):
    out = tmp_path / f"{robot}.rrd"
    assert sp_main(["inspect", "dls", "--robot", robot, "--out", str(out)]) == 0
    ents = read_recording(out)
    assert "/transforms" in ents and "/rollout/ee_path" in ents
    assert not any("attention" in p for p in ents)
    assert any("visual_geometries" in p for p in ents)


@pytest.mark.parametrize("robot", ["panda", "ur5"])
def test_inspect_saved_gt_policy_on_other_arms(robot, tmp_path, capsys):
    run = tmp_path / robot
    args = ["--steps", "200", "--warmup", "200", "--eval-every", "200", "--eval-episodes", "1"]
    assert train_main(["--robot", robot, "--actor", "gt", "--device", "cpu", "--out", str(run), *args]) == 0
    out = tmp_path / "i.rrd"
    assert sp_main(["inspect", str(run), "--out", str(out)]) == 0
    ents = read_recording(out)
    n = len(robots.get(robot).home)
    (att,) = {a.shape for a in tensor_values(ents["/rollout/attention/layer1"])}
    assert att == (4, n, n) and "/bias/layer0/head0" in ents
