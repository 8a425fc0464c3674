"""Policy files (issue 28): `structprior export`, `structprior.policy.load`, their parity with the torch
actor for every actor kind, the metadata, the refusals of damaged files, and a run without torch."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import robots
from agents import make_actor
from agents.config import NetConfig
from agents.export import DeployedActor, export_onnx, export_torch, policy_metadata
from envs import TrackingEnv, make_task, observation_layout
from structprior.errors import StructPriorError
from structprior.policy import META_KEY, load, model_digest
from structprior.torch_kinematics import TorchArm
from structprior.universal import RobotTable, universal_layout
from tests.conftest import one_line_error, quick_train
from tools.common import spec_chain_and_prior

ROOT = Path(__file__).resolve().parents[1]
TASK = make_task("tracking")


def deployed(kind: str, robot: str) -> tuple[DeployedActor, dict]:
    """A freshly initialised actor of ``kind`` on ``robot`` and its policy metadata (parity needs no training)."""
    torch.manual_seed(0)
    spec = robots.resolve(robot)
    prior = spec_chain_and_prior(spec)[1]
    layout, a_max = observation_layout(TASK, prior.n), float(spec.velocity_bound)
    if kind in ("ugt", "ugt-task"):
        actor = make_actor(kind, None, NetConfig(), 1.0, universal_layout())
        module = DeployedActor(actor, RobotTable(prior, layout, a_max, TorchArm(spec.urdf, spec.base, spec.ee)))
    else:
        module = DeployedActor(make_actor(kind, prior, NetConfig(), a_max, layout))
    meta = policy_metadata(actor=kind, robot_spec=spec.to_dict(), task=TASK.to_dict(), layout=layout,
                           joint_names=list(prior.joint_names), a_max=a_max, unit="rad/s", source_sha256="0" * 64,
                           step=0, trained_on=[robot])  # fmt: skip
    return module, meta


def recorded(module: DeployedActor, robot: str, steps: int = 1000) -> np.ndarray:
    """Observations of the actor's own PyBullet rollouts (5 episodes of 200 steps)."""
    env, out = TrackingEnv(robots.resolve(robot), TASK), []
    try:
        for ep in range(steps // 200):
            obs, _ = env.reset(seed=ep)
            for _ in range(200):
                out.append(obs)
                with torch.no_grad():
                    a = module(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()
                obs, _, term, trunc, _ = env.step(a)
                if term or trunc:
                    break
    finally:
        env.close()
    return np.asarray(out[:steps], dtype=np.float32)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Every actor kind exported once (ugt for a zero-shot arm, UR3), with its torch module."""
    root = tmp_path_factory.mktemp("policies")
    out = {}
    for kind, robot in (("mlp", "iiwa"), ("gnn", "iiwa"), ("transformer", "iiwa"), ("gt", "iiwa"), ("ugt", "ur3"), ("ugt-task", "ur3")):
        module, meta = deployed(kind, robot)
        path = root / f"{kind}.onnx"
        export_onnx(module, meta_dim(meta), meta, path)
        out[kind] = (module, meta, path, robot)
    return out


def meta_dim(meta: dict) -> int:
    return sum(f["size"] for f in meta["layout"]["fields"])


@pytest.mark.parametrize("kind", ["mlp", "gnn", "transformer", "gt", "ugt", "ugt-task"])
def test_the_file_acts_as_the_torch_actor_on_random_and_recorded_observations(files, kind):
    module, meta, path, robot = files[kind]
    policy = load(path)
    d = meta_dim(meta)
    rand = np.random.default_rng(1).normal(0.0, 1.0, (1000, d)).astype(np.float32)
    for obs in (rand, recorded(module, robot)):
        with torch.no_grad():
            ref = module(torch.as_tensor(obs)).numpy()
        assert np.abs(policy.act(obs) - ref).max() <= 1e-5  # a batch of 1000
        single = np.stack([policy.act(o) for o in obs[:50]])  # and one at a time, shape (N,)
        assert single.shape == (50, len(meta["joint_names"])) and np.abs(single - ref[:50]).max() <= 1e-5


def test_the_metadata_names_the_layout_bounds_and_joints(files):
    _, meta, path, _ = files["gt"]
    policy = load(path)
    assert policy.layout.names == ("q", "qd", "p_ee", "goal", "phase", "ref_err", "a_prev")
    assert policy.joint_names == [f"lbr_iiwa_joint_{i}" for i in range(1, 8)] and policy.robot == "iiwa"
    assert np.allclose(policy.action_high, robots.resolve("iiwa").velocity_bound) and np.all(policy.action_low < 0)
    assert policy.meta["model_sha256"] == model_digest(path.read_bytes()) and policy.source_sha256 == "0" * 64
    # the observation built by field name is the env's own
    env = TrackingEnv(robots.resolve("iiwa"), TASK)
    obs, _ = env.reset(seed=5)
    env.close()
    fields = {name: policy.layout.get(obs, name) for name in policy.layout.names}
    assert np.array_equal(policy.observation(**fields), obs.astype(np.float32))
    assert np.all(np.abs(policy.act(obs * 100)) <= policy.action_high)


def test_a_torch_export_file_acts_as_the_actor(tmp_path):
    module, meta = deployed("gt", "iiwa")
    path = tmp_path / "gt.pt2"
    export_torch(module, meta_dim(meta), meta, path)
    program = torch.export.load(str(path)).module()
    x = torch.randn(64, meta_dim(meta))
    with torch.no_grad():
        assert (program(x) - module(x)).abs().max() <= 1e-5
    extra = {"structprior.json": ""}
    torch.export.load(str(path), extra_files=extra)
    assert json.loads(extra["structprior.json"])["joint_names"] == meta["joint_names"]


def test_the_policy_runs_without_torch_pybullet_ray_or_a_urdf_parser(files, tmp_path):
    """A robot computer has numpy and onnxruntime only: importing anything else fails here."""
    _, meta, path, _ = files["gt"]
    obs = np.random.default_rng(2).normal(size=(3, meta_dim(meta))).astype(np.float32)
    np.save(tmp_path / "obs.npy", obs)
    np.save(tmp_path / "ref.npy", load(path).act(obs))
    script = f"""
import sys
BLOCKED = {{"torch", "pybullet", "ray", "yourdfpy", "pinocchio", "trimesh", "lxml", "stable_baselines3", "gymnasium",
           "envs", "agents", "tools", "robots"}}
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError("blocked on the robot computer: " + name)
sys.meta_path.insert(0, Block())
import numpy as np
from structprior.policy import load
p = load({str(path)!r})
out = p.act(np.load({str(tmp_path / "obs.npy")!r}))
assert np.abs(out - np.load({str(tmp_path / "ref.npy")!r})).max() <= 1e-6, out
assert not BLOCKED & set(m.split(".")[0] for m in sys.modules)
print("ok", out.shape)
"""
    res = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "ok (3, 7)" in res.stdout, res.stderr[-2000:]


def _rewrite(src: Path, dst: Path, edit) -> Path:
    model = onnx.load(str(src))
    edit(model)
    dst.write_bytes(model.SerializeToString())
    return dst


def _meta(model) -> dict:
    return json.loads(next(p.value for p in model.metadata_props if p.key == META_KEY))


def _set_meta(model, meta) -> None:
    next(p for p in model.metadata_props if p.key == META_KEY).value = json.dumps(meta)


def _tamper_weight(model) -> None:
    w = max(model.graph.initializer, key=lambda t: len(t.raw_data))
    raw = bytearray(w.raw_data)
    raw[0] ^= 0x40
    w.raw_data = bytes(raw)


def _bad_files(src: Path, tmp: Path) -> dict[str, tuple[Path, str]]:
    import onnx.helper as oh

    data = src.read_bytes()
    big = tmp / "big.onnx"
    with big.open("wb") as fh:
        fh.truncate(300 * 2**20)  # sparse: no disk used
    plain = oh.make_model(oh.make_graph([oh.make_node("Identity", ["obs"], ["action"])], "g",
                                        [oh.make_tensor_value_info("obs", onnx.TensorProto.FLOAT, [1, 31])],
                                        [oh.make_tensor_value_info("action", onnx.TensorProto.FLOAT, [1, 31])]))  # fmt: skip
    (tmp / "plain.onnx").write_bytes(plain.SerializeToString())
    (tmp / "empty.onnx").write_bytes(b"")
    (tmp / "text.onnx").write_bytes(b"this is not a model\n" * 10)
    (tmp / "cut.onnx").write_bytes(data[: len(data) // 2])
    (tmp / "dir.onnx").mkdir()
    version = lambda m: _set_meta(m, _meta(m) | {"version": 99})  # noqa: E731
    no_joints = lambda m: _set_meta(m, {k: v for k, v in _meta(m).items() if k != "joint_names"})  # noqa: E731
    fields = _meta(onnx.load(str(src)))["layout"]["fields"]
    wrong_dim = lambda m: _set_meta(m, _meta(m) | {"layout": {"fields": fields[:-1]}})  # noqa: E731
    return {
        "missing": (tmp / "nothing.onnx", "policy file not found"),
        "directory": (tmp / "dir.onnx", "is a directory, not a policy file"),
        "empty": (tmp / "empty.onnx", "empty"),
        "oversized": (big, "larger than 256 MiB"),
        "text": (tmp / "text.onnx", "not an ONNX model"),
        "truncated": (tmp / "cut.onnx", "not an ONNX model"),
        "foreign ONNX": (tmp / "plain.onnx", "without structprior metadata"),
        "tampered weight": (_rewrite(src, tmp / "w.onnx", _tamper_weight), "changed after export"),
        "future version": (_rewrite(src, tmp / "v.onnx", version), "version 99"),
        "metadata lacks a field": (_rewrite(src, tmp / "j.onnx", no_joints), "lacks or garbles"),
        "metadata contradicts graph": (_rewrite(src, tmp / "d.onnx", wrong_dim), "does not read obs"),
    }


def test_damaged_oversized_or_tampered_files_are_refused_in_one_line(files, tmp_path, capsys):
    from tools.evaluate import main as evaluate_main

    _, _, src, _ = files["gt"]
    for case, (path, expected) in _bad_files(src, tmp_path).items():
        with pytest.raises(StructPriorError) as err:
            load(path)
        msg = str(err.value)
        assert expected in msg and "\n" not in msg, (case, msg)
        assert expected in one_line_error(capsys, evaluate_main, [str(path), "--episodes", "1"]), case


def test_bad_observations_are_refused_in_one_line(files):
    policy = load(files["gt"][2])
    for obs, expected in (
        (np.zeros(30), "has shape (30,)"),
        (np.zeros((2, 2, 31)), "has shape (2, 2, 31)"),
        (np.full(31, np.nan), "field q"),
        (np.r_[np.zeros(20), np.inf, np.zeros(10)], "field phase"),
        (["a"] * 31, "must be numbers"),
    ):
        with pytest.raises(StructPriorError, match=None) as err:
            policy.act(obs)
        assert expected in str(err.value), str(err.value)
    with pytest.raises(StructPriorError, match="missing a_prev"):
        policy.observation(**{n: np.zeros(f.size) for n, f in zip(policy.layout.names, policy.layout.fields[:-1])})
    with pytest.raises(StructPriorError, match="q needs 7 values"):
        policy.observation(**{f.name: np.zeros(3) for f in policy.layout.fields})


def test_export_of_a_trained_run_then_evaluate_the_file(tmp_path, capsys):
    from tools.evaluate import load_policy
    from tools.structprior_cli import main as cli

    run = tmp_path / "run"
    assert quick_train(["--robot", "iiwa", "--task", "tracking", "--steps", "200", "--warmup", "100",
                        "--eval-episodes", "1", "--device", "cpu", "--out", str(run)]) == 0  # fmt: skip
    out = tmp_path / "policy.onnx"
    assert cli(["export", str(run), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "max |torch − file|" in printed and "gt on iiwa" in printed
    policy = load(out)
    digest = hashlib.sha256((run / "checkpoint.pt").read_bytes()).hexdigest()
    assert policy.source_sha256 == digest and policy.meta["source"]["step"] == 200
    torch_policy, _, _ = load_policy(str(run))
    env = TrackingEnv(robots.resolve("iiwa"), TASK)
    obs, _ = env.reset(seed=0)
    env.close()
    assert np.abs(policy.act(obs) - torch_policy.act(obs)).max() <= 1e-5
    from tools.evaluate import main as evaluate_main

    assert evaluate_main([str(out), "--episodes", "1"]) == 0
    assert "gt (policy file) on iiwa" in capsys.readouterr().out
    for argv, expected in (
        (["export", str(run), "--out", str(tmp_path / "p.zip")], "name a .onnx"),
        (["export", str(run), "--out", str(run / "checkpoint.pt")], "name a .onnx"),
        (["export", str(run), "--out", str(tmp_path / "q.onnx"), "--robot", "ur5"], "drop --robot"),
        (["export", str(tmp_path / "none"), "--out", str(tmp_path / "q.onnx")], "no checkpoint"),
        (["export", str(out), "--out", str(tmp_path / "q.onnx")], "not a checkpoint"),
    ):
        assert expected in one_line_error(capsys, cli, argv), argv
