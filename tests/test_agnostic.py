"""The robot-agnostic actor (method §11): padded observation, masks, several arms in one vector env,
`train --robot a,b --actor ugt`, zero-shot `evaluate --robot`, and every serial arm of
example-robot-data as a task."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import one_line_error, urdf_text
from conftest import quick_train as train_main

import robots
from agents import NetConfig, make_actor
from agents.checkpoint import load_checkpoint
from agents.shac import SHAC, SHACConfig
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.multi import MultiRobotPyBulletEnv, MultiRobotTwinEnv
from envs.task import make_task, observation_layout
from envs.tracking_env import TrackingEnv
from envs.vector import PyBulletVectorEnv
from robots.auto import resolve
from robots.procedural import random_arm_urdf, write_random_arms
from structprior.errors import StructPriorError
from structprior.torch_kinematics import TorchArm
from structprior.universal import MAX_JOINTS, NODE_DIM, RobotTable, joint_descriptors, universal_layout
from tools.common import spec_chain_and_prior
from tools.evaluate import main as evaluate_main

TRACKING = make_task("tracking")


def table(name: str, task=TRACKING) -> RobotTable:
    spec = robots.get(name)
    prior = spec_chain_and_prior(spec, "urdf")[1]
    return RobotTable(prior, observation_layout(task, prior.n), spec.velocity_bound, arm(spec))


def arm(spec) -> TorchArm:
    return TorchArm(spec.urdf, spec.base, spec.ee)


def test_padded_observation_holds_the_robot_and_nothing_of_the_padding():
    tab = table("ur5")  # 6 joints of M = 10
    s = torch.randn(3, tab.layout.dim)
    u = tab.encode(s)
    lay = universal_layout()
    assert u.shape == (3, lay.dim)
    mask = lay.get(u, "mask")
    assert torch.equal(mask, torch.tensor([[1.0] * 6 + [0.0] * 4] * 3))
    nodes = lay.get(u, "nodes").reshape(3, MAX_JOINTS, NODE_DIM)
    assert torch.count_nonzero(nodes[:, 6:]) == 0
    P = lay.get(u, "P").reshape(3, MAX_JOINTS, MAX_JOINTS)
    assert torch.count_nonzero(P[:, 6:]) == 0 and torch.count_nonzero(P[:, :, 6:]) == 0
    a = torch.rand(3, MAX_JOINTS) * 2 - 1
    assert torch.allclose(tab.decode(a), a[:, :6] * 1.5)


def test_range_descriptor_is_capped_at_a_full_turn():
    # UR3's joints turn ±360°, iiwa's less than ±180°: beyond a full turn the descriptor must not
    # grow, or an unseen UR arm reads as nothing a training arm ever showed
    ur3 = spec_chain_and_prior(robots.example_arm("ur3"), "urdf")[1]
    iiwa = spec_chain_and_prior(robots.get("iiwa"), "urdf")[1]
    assert ur3.r.max() > 180.0
    assert np.allclose(joint_descriptors(ur3)[:, 1], np.minimum(ur3.r, 180.0) / 180.0)
    assert joint_descriptors(ur3)[:, 1].max() == 1.0
    assert np.allclose(joint_descriptors(iiwa)[:, 1], iiwa.r / 180.0)


@pytest.mark.parametrize("kind", ["ugt", "ugt-task"])
def test_actor_serves_mixed_arms_and_ignores_padding_and_batch_mates(kind):
    torch.manual_seed(0)
    actor = make_actor(kind, None, NetConfig(), 1.0, universal_layout())
    iiwa, ur5 = table("iiwa"), table("ur5")
    s7, s6 = torch.randn(4, iiwa.layout.dim), torch.randn(4, ur5.layout.dim)
    mixed = torch.cat([iiwa.encode(s7), ur5.encode(s6)])
    with torch.no_grad():
        a = actor(mixed)
        alone = actor(ur5.encode(s6))
    assert a.shape == (8, MAX_JOINTS) and bool((a[:4, 7:] == 0).all()) and bool((a[4:, 6:] == 0).all())
    assert torch.allclose(a[4:], alone, atol=1e-5)  # a sample's action does not depend on its batch mates
    junk = ur5.encode(s6).clone()
    lay = universal_layout()
    nodes = lay.slice("nodes")
    pad = junk[:, nodes].reshape(4, MAX_JOINTS, NODE_DIM)
    pad[:, 6:] = 7.0  # garbage in the padded joints' features
    junk[:, nodes] = pad.reshape(4, -1)
    with torch.no_grad():
        assert torch.allclose(actor(junk), alone, atol=1e-5)


def test_too_many_joints_or_the_paper_task_is_one_line(tmp_path):
    joints = [(f"j{i}", "revolute", f"l{i}", f"l{i + 1}", "0 0 0.1") for i in range(MAX_JOINTS + 1)]
    urdf = tmp_path / "long.urdf"
    urdf.write_text(urdf_text(joints))
    from structprior import build_prior, extract_chain

    prior = build_prior(extract_chain(urdf))
    with pytest.raises(StructPriorError, match=f"at most {MAX_JOINTS}"):
        RobotTable(prior, observation_layout(TRACKING, prior.n), 1.0, TorchArm(urdf, prior.source["base"], prior.source["ee"]))
    with pytest.raises(StructPriorError, match="--task tracking"):
        table("iiwa", make_task("paper"))


def test_multi_robot_twin_matches_each_twin_and_is_differentiable():
    specs = [robots.get(n) for n in ("iiwa", "ur5")]
    priors = [spec_chain_and_prior(s, "urdf")[1] for s in specs]
    env = MultiRobotTwinEnv(specs, priors, 5, TRACKING)
    assert env.sizes == [3, 2]
    obs, _ = env.reset(seed=4)
    alone = KinematicTrackingVectorEnv(specs[1], 2, config=TRACKING)
    o1, _ = alone.reset(seed=4 + 7919)  # robot k's twin is seeded seed + 7919 k
    assert torch.allclose(obs[3:], env.tables[1].encode(o1))
    a = torch.zeros(5, MAX_JOINTS, requires_grad=True)
    _, r, *_ = env.step(a)
    (g,) = torch.autograd.grad(r.sum(), a)
    assert torch.isfinite(g).all() and g[:, :6].abs().sum() > 0 and torch.count_nonzero(g[3:, 6:]) == 0
    env.detach()
    saved = env.state_dict()
    b = torch.rand(5, MAX_JOINTS) * 2 - 1
    after = env.step(b)[0]
    env.load_state_dict(saved)
    assert torch.equal(env.step(b)[0], after)
    with pytest.raises(StructPriorError, match="fewer than the 2 robots"):
        MultiRobotTwinEnv(specs, priors, 1, TRACKING)


def test_multi_robot_pybullet_steps_each_arm_in_turn_and_restores_its_stream():
    specs = [robots.get(n) for n in ("iiwa", "ur5")]
    priors = [spec_chain_and_prior(s, "urdf")[1] for s in specs]
    env = MultiRobotPyBulletEnv(specs, priors, 3, TRACKING)
    alone = PyBulletVectorEnv(specs[1], 1, TRACKING)
    try:
        assert env.sizes == [2, 1] and env.robot_index.tolist() == [0, 0, 1]
        obs, _ = env.reset(seed=4)
        o1, _ = alone.reset(seed=4 + 7919)  # robot k's envs are seeded seed + 7919 k, as in the twin
        enc = lambda o: env.tables[1].encode(torch.as_tensor(o, dtype=torch.float32)).numpy()  # noqa: E731
        assert obs.shape == (3, env.layout.dim) and obs.dtype == np.float32
        np.testing.assert_allclose(obs[2:], enc(o1), atol=1e-6)
        rng = np.random.default_rng(0)
        for _ in range(3):
            a = rng.uniform(-1, 1, (3, MAX_JOINTS)).astype(np.float32)
            obs, r, term, trunc, _ = env.step(a)
            o1, r1, *_ = alone.step(a[2:, :6] * specs[1].velocity_bound)  # its first N columns, times a_max
            np.testing.assert_allclose(obs[2:], enc(o1), atol=1e-5)
            assert r[2] == pytest.approx(float(r1[0])) and r.shape == term.shape == trunc.shape == (3,)
        saved = env.state_dict()
        first = env.reset()[0]
        env.load_state_dict(saved)
        np.testing.assert_array_equal(env.reset()[0], first)  # the same next resets: the stream continues
        with pytest.raises(StructPriorError, match="2-robot PyBullet"):
            env.load_state_dict({"robots": saved["robots"][:1]})
        bad = {"robots": [saved["robots"][0], {"np_random": ["x"]}]}
        with pytest.raises(StructPriorError, match="PCG64"):
            env.load_state_dict(bad)
        env.load_state_dict(saved)  # robot 0 was rolled back with it: all or nothing
        np.testing.assert_array_equal(env.reset()[0], first)
        with pytest.raises(StructPriorError, match="actions"):
            env.step(np.zeros((3, 6)))
    finally:
        env.close()
        alone.close()


def test_td3_trains_the_agnostic_actor_on_two_arms_in_pybullet_and_resumes_exactly(tmp_path):
    common = ["--actor", "ugt", "--robot", "iiwa,ur5", "--sim", "pybullet", "--task", "tracking", "--warmup", "600",
              "--batch-size", "16", "--eval-episodes", "1", "--eval-every", "800", "--checkpoint-every", "400",
              "--device", "cpu", "--threads", "1"]  # fmt: skip
    straight, split_run = tmp_path / "straight", tmp_path / "split"
    assert train_main([*common, "--steps", "800", "--out", str(straight)]) == 0
    assert train_main([*common, "--steps", "400", "--out", str(split_run)]) == 0
    assert train_main(["--resume", str(split_run), "--steps", "800"]) == 0
    a, b = load_checkpoint(straight), load_checkpoint(split_run)
    assert a["step"] == b["step"] == 800 and a["agent"]["critic_updates"] > 0
    assert all(torch.equal(a["agent"]["actor"][k], b["agent"]["actor"][k]) for k in a["agent"]["actor"])
    cfg = json.loads((straight / "config.json").read_text())
    assert cfg["sim"] == "pybullet" and cfg["num_envs"] == 2  # one PyBullet env per arm by default
    row = json.loads((straight / "metrics.jsonl").read_text().splitlines()[-1])
    assert {"iiwa/success", "ur5/rmse"} <= set(row)


def test_shac_learns_through_several_arms_at_once():
    specs = [robots.get(n) for n in ("panda", "ur5")]
    env = MultiRobotTwinEnv(specs, [spec_chain_and_prior(s, "urdf")[1] for s in specs], 4, TRACKING)
    actor = make_actor("ugt", None, NetConfig(d_model=32, ff_dim=32, head_hidden=32, gnn_hidden=16), 1.0, env.layout)
    agent = SHAC(actor, env.layout.dim, SHACConfig(horizon=4, critic_iterations=1))
    before = [p.detach().clone() for p in actor.parameters()]
    env.reset(seed=0)
    stats = agent.learn(env)
    assert np.isfinite(stats["actor_loss"]) and stats["env_steps"] == 16
    assert any(not torch.equal(p, q) for p, q in zip(actor.parameters(), before))


def test_train_on_two_arms_then_zero_shot_and_fine_tune_on_a_third(tmp_path, capsys):
    run = tmp_path / "multi"
    argv = ["--actor", "ugt", "--robot", "iiwa,ur5", "--algo", "shac", "--task", "tracking", "--num-envs", "4",
            "--set", "shac.horizon=8", "--steps", "256", "--eval-episodes", "1", "--device", "cpu", "--out", str(run)]
    assert train_main(argv) == 0
    row = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    assert {"iiwa/success", "ur5/rmse", "success", "rmse"} <= set(row)
    assert row["success"] == pytest.approx((row["iiwa/success"] + row["ur5/success"]) / 2)
    ref = json.loads((run / "reference.json").read_text())
    assert set(ref["per_robot"]) == {"iiwa", "ur5"} and ref["per_robot"]["ur5"]["success"]["mean"] == 1.0
    assert [s["name"] for s in json.loads((run / "config.json").read_text())["robot_spec"]] == ["iiwa", "ur5"]
    capsys.readouterr()
    assert evaluate_main([str(run), "--episodes", "1", "--robot", "ur3"]) == 0
    out = json.loads((run / "evaluation.json").read_text())
    assert out["trained_on"] == ["iiwa", "ur5"] and out["robots"]["ur3"]["seen"] is False
    assert "ugt" in out["robots"]["ur3"]["metrics"] and "zero-shot" in capsys.readouterr().out
    # fine-tune on the third arm: TD3 in the twin, warm-up over the whole run, so the actor is the source's
    tuned = tmp_path / "tuned"
    ft = ["--init-from", str(run), "--robot", "ur3", "--task", "tracking", "--sim", "kinematic", "--steps", "100",
          "--warmup", "100", "--eval-episodes", "1", "--device", "cpu", "--out", str(tuned)]  # fmt: skip
    assert train_main(ft) == 0
    a, b = load_checkpoint(run)["agent"]["actor"], load_checkpoint(tuned)["agent"]["actor"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert json.loads((tuned / "config.json").read_text())["robot_spec"]["name"] == "ur3"


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--actor", "gt", "--robot", "iiwa,ur5"], "need a robot-agnostic actor"),
        (["--actor", "ugt", "--robot", "iiwa,ur5", "--sim", "pybullet", "--algo", "shac"], "use sim kinematic"),
        (["--actor", "ugt", "--robot", "iiwa,ur5", "--sim", "pybullet", "--num-envs", "1"], "fewer than the 2 robots"),
        (["--actor", "ugt", "--robot", "iiwa,ur5", "--sim", "pybullet", "--num-envs", "1000"], "at most 512"),
        (["--actor", "ugt", "--robot", "iiwa,iiwa", "--sim", "kinematic"], "repeated robot"),
        (["--actor", "ugt", "--robot", "iiwa", "--sim", "kinematic", "--task", "paper"], "--task tracking"),
    ],
)
def test_bad_agnostic_runs_are_one_line(argv, says, tmp_path, capsys):
    err = one_line_error(capsys, train_main, [*argv, "--out", str(tmp_path / "r"), "--steps", "64"])
    assert says in err, err


@pytest.mark.parametrize("name", [*robots.names(), *robots.EXAMPLE_ARMS])
def test_every_example_robot_data_arm_becomes_a_task(name):
    check_becomes_a_task(resolve(name))


def test_random_arms_are_reproducible_and_become_tasks(tmp_path):
    paths = write_random_arms(tmp_path, 3, seed=0)
    assert [p.name for p in paths] == ["rand_0_0.urdf", "rand_0_1.urdf", "rand_0_2.urdf"]
    assert random_arm_urdf(7) == random_arm_urdf(7) != random_arm_urdf(8)
    for path in paths:
        spec = resolve(str(path))
        assert spec.ee == "tool0"
        n = check_becomes_a_task(spec)
        assert n in (6, 7)


def check_becomes_a_task(spec) -> int:
    """Prior, twin and PyBullet env of ``spec``, twin/PyBullet agreement and the Jacobian; returns N."""
    prior = spec_chain_and_prior(spec, "urdf")[1]
    assert prior.n >= 5 and np.isfinite(prior.P).all()
    twin = KinematicTrackingVectorEnv(spec, 2, config=TRACKING)
    twin.reset(seed=0)
    twin.step(torch.zeros(2, twin.n))
    env = TrackingEnv(spec, TRACKING)
    try:
        obs, _ = env.reset(seed=1)
        # twin and PyBullet agree on where the hand is at home (the twin works in the URDF root frame)
        assert np.allclose(twin.home_ee.numpy(), env.layout.get(obs, "p_ee"), atol=1e-3)
    finally:
        env.close()
    if prior.n <= MAX_JOINTS:
        tab = RobotTable(prior, observation_layout(TRACKING, prior.n), spec.velocity_bound, arm(spec))
        # its Jacobian is the twin's: a small joint step moves the hand by J dq
        q = twin.home[None].double()
        J = tab.arm.jacobian(twin.home[None])[0].double()
        dq = torch.full_like(q, 1e-3)
        assert torch.allclose(twin.fk(twin.home[None] + dq.float())[0].double() - twin.home_ee.double(), J @ dq[0], atol=2e-5)
    return prior.n


def test_td3_trains_the_agnostic_actor_on_two_arms(tmp_path):
    run = tmp_path / "td3"
    argv = ["--actor", "ugt", "--robot", "iiwa,ur5", "--task", "tracking", "--steps", "300", "--warmup", "100",
            "--batch-size", "16", "--num-envs", "4", "--eval-episodes", "1", "--device", "cpu", "--out", str(run)]
    assert train_main(argv) == 0
    ck = load_checkpoint(run)
    assert ck["buffer"]["a"].shape[1] == MAX_JOINTS and ck["agent"]["critic_updates"] > 0
    assert "ur5/rmse" in json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])


def test_random_arms_cli_bad_input_is_one_line(tmp_path, capsys):
    from robots.procedural import main as procedural_main

    assert procedural_main([str(tmp_path / "a"), "--count", "0"]) == 2
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    assert procedural_main([str(blocked), "--count", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--count must be" in err[0] and "file" in err[1]
    assert procedural_main([str(tmp_path / "b"), "--six-share", "1.5"]) == 2
    assert procedural_main([str(tmp_path / "b"), "--reach", "2", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "--six-share must be" in err[0] and "--reach takes LO HI" in err[1]
    assert procedural_main([str(tmp_path / "ok"), "--count", "2", "--seed", "3"]) == 0
    printed = capsys.readouterr().out.strip().split(",")
    assert [p.rsplit("/", 1)[1] for p in printed] == ["rand_3_0.urdf", "rand_3_1.urdf"]


def test_six_share_sets_the_joint_count_and_leaves_the_default_draw_alone():
    from robots.procedural import random_arm_urdf

    joints = lambda text: text.count('type="revolute"')  # noqa: E731
    assert all(joints(random_arm_urdf(seed, six_share=1.0)) == 6 for seed in range(8))
    assert all(joints(random_arm_urdf(seed, six_share=0.0)) == 7 for seed in range(8))
    assert random_arm_urdf(5) == random_arm_urdf(5, six_share=None, planar_share=None, reach=(0.6, 1.3))  # earlier sets stay


def test_planar_share_puts_links_across_parallel_axes_only():
    import re

    from robots.procedural import random_arm_urdf

    def joints(text):  # (xyz, rpy) of each revolute joint's origin
        return [tuple(map(float, (*m[0].split(), *m[1].split()))) for m in re.findall(r'<origin xyz="([^"]+)" rpy="([^"]+)"/><axis', text)]

    across = lambda j: j[0] != 0 and j[2] == 0  # noqa: E731  offset along the parent's x, none along its z
    for seed in range(6):
        assert not any(across(j) for j in joints(random_arm_urdf(seed)))
        planar = joints(random_arm_urdf(seed, planar_share=1.0))
        # every joint parallel to its parent's axis (no turn), except the first, is across; no other is
        assert [across(j) for j in planar] == [i > 0 and j[3:] == (0, 0, 0) for i, j in enumerate(planar)]
