"""`structprior export RUN --out policy.onnx|policy.pt2 [--robot R]`: a trained actor as one file that
runs without the trainer (agents/export.py writes it, structprior/policy.py reads it)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

import robots
from agents import AGNOSTIC_ACTORS
from agents.checkpoint import resolve_checkpoint
from agents.export import EXPORTERS, DeployedActor, policy_metadata
from structprior.errors import StructPriorError, printable
from structprior.files import check_output_path
from structprior.layout import ObsLayout
from structprior.torch_kinematics import TorchArm
from structprior.universal import RobotTable
from tools.common import probe_folder, resolve_robots, spec_chain_and_prior
from tools.evaluate import load_policy
from tools.pretrained import resolve_run

PARITY_SAMPLES = 1000


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def deployed(run: str, robot: str | None, ee: str | None) -> tuple[DeployedActor, dict]:
    """The checkpoint's actor as a :class:`DeployedActor` and the policy file's metadata."""
    policy, cfg, ck = load_policy(run)
    specs = cfg.robot_spec if isinstance(cfg.robot_spec, list) else [cfg.robot_spec]
    trained = [s["name"] for s in specs]
    common = {"actor": cfg.actor, "task": cfg.task.to_dict(), "step": int(ck["step"]), "trained_on": trained,
              "source_sha256": sha256_file(resolve_checkpoint(run))}  # fmt: skip
    from envs.task import observation_layout

    if cfg.actor not in AGNOSTIC_ACTORS:
        if robot is not None or ee is not None:
            raise StructPriorError(f"{run} is a policy of robot '{cfg.robot}', bound to its joints; drop --robot/--ee "
                                   "(only the robot-agnostic actor ugt is exported for another arm)")  # fmt: skip
        spec = robots.RobotSpec.from_dict(specs[0])
        layout = ObsLayout.from_dict(ck["layout"])
        meta = policy_metadata(robot_spec=spec.to_dict(), layout=layout, joint_names=list(ck["prior"]["joint_names"]),
                               a_max=float(ck["a_max"]), unit=_unit(ck["prior"]), **common)  # fmt: skip
        return DeployedActor(policy.actor), meta
    spec = resolve_robots(robot, ee=ee)[0] if robot else robots.RobotSpec.from_dict(specs[0])
    if robot and "," in robot:
        raise StructPriorError("--robot names one arm: a policy file drives one robot")
    prior = spec_chain_and_prior(spec, cfg.prior)[1]
    layout = observation_layout(cfg.task, prior.n)
    arm = TorchArm(spec.urdf, spec.base, spec.ee)
    a_max = float(spec.velocity_bound)
    table = RobotTable(prior, layout, a_max, arm)
    meta = policy_metadata(robot_spec=spec.to_dict(), layout=layout, joint_names=list(prior.joint_names),
                           a_max=a_max, unit=_unit(prior.to_dict()), **common)  # fmt: skip
    return DeployedActor(policy.actor, table), meta


def _unit(prior: dict) -> str:
    types = set(prior.get("joint_types", ["revolute"]))
    return "rad/s" if types <= {"revolute", "continuous"} else "rad/s or m/s (revolute / prismatic joints)"


def parity(module: DeployedActor, out: Path, dim: int, seed: int = 0) -> float:
    """Largest |torch − file| over PARITY_SAMPLES random observations (a batch, then one at a time for 20)."""
    x = torch.as_tensor(np.random.default_rng(seed).normal(0.0, 1.0, (PARITY_SAMPLES, dim)), dtype=torch.float32)
    with torch.no_grad():
        ref = module(x).numpy()
    if out.suffix == ".onnx":
        from structprior.policy import load

        run = load(out).act
    else:
        program = torch.export.load(str(out)).module()

        def run(obs):
            with torch.no_grad():
                return program(torch.as_tensor(obs)).numpy()

    single = np.stack([run(x[i].numpy()[None])[0] for i in range(20)])
    return float(max(np.abs(run(x.numpy()) - ref).max(), np.abs(single - ref[:20]).max()))


def cmd_export(args) -> int:
    out = Path(args.out)
    if out.suffix not in EXPORTERS:
        raise StructPriorError(f"--out {printable(str(out))}: name a .onnx (onnxruntime) or .pt2 (torch.export) file")
    args.run = resolve_run(args.run)
    ckpt = resolve_checkpoint(args.run)
    check_output_path(out, inputs=[ckpt], flag="--out")
    probe_folder(out, "--out")
    module, meta = deployed(args.run, args.robot, args.ee)
    dim = meta_dim(meta)
    size = EXPORTERS[out.suffix](module, dim, meta, out)
    gap = parity(module, out, dim)
    print(f"{meta['actor']} on {printable(meta['robot'])}: obs {dim}, action {len(meta['joint_names'])} "
          f"{meta['action_unit']}, step {meta['source']['step']}")
    print(f"wrote {printable(str(out))} ({size / 1e6:.2f} MB); max |torch − file| on {PARITY_SAMPLES} random "
          f"observations {gap:.1e}")  # fmt: skip
    if gap > 1e-4:
        raise StructPriorError(f"{out}: the exported actor differs from the checkpoint's by {gap:.1e}; not usable")
    return 0


def meta_dim(meta: dict) -> int:
    return sum(int(f["size"]) for f in meta["layout"]["fields"])
