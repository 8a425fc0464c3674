"""Per-action latency of each actor at batch 1 on one core: torch eager, torch.compile, the torch.export
program, onnxruntime (the raw session) and ``structprior.policy`` (onnxruntime plus its input checks).

    .venv/bin/python benchmarks/bench_policy_latency.py [--calls 3000] [--record]

Paper sizes (d = 128, 4 heads, 2 layers), iiwa on the tracking task (ugt: its universal encoding with the
Jacobian, for the iiwa, inside the graph); weights freshly initialised (latency does not depend on
them). One observation of a real episode, the same for every call; 300 warm-up calls, then ``calls``
timed one by one with ``perf_counter_ns``; p50 and p99 in µs. The goal of issue 28: GT p99 ≤ 100 µs
(≤ 10 % of a 1 kHz control cycle).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from results import recorded

import robots
from agents import make_actor
from agents.config import NetConfig
from agents.export import DeployedActor, export_onnx, export_torch, policy_metadata
from envs import TrackingEnv, make_task, observation_layout
from structprior.policy import INPUT, load
from structprior.torch_kinematics import TorchArm
from structprior.universal import RobotTable, universal_layout
from tools.common import spec_chain_and_prior

KINDS = ("mlp", "gnn", "transformer", "gt", "ugt")
WARMUP = 300


def module_and_meta(kind: str) -> tuple[DeployedActor, dict]:
    spec = robots.resolve("iiwa")
    prior = spec_chain_and_prior(spec)[1]
    task = make_task("tracking")
    layout, a_max = observation_layout(task, prior.n), float(spec.velocity_bound)
    if kind == "ugt":
        table = RobotTable(prior, layout, a_max, TorchArm(spec.urdf, spec.base, spec.ee))
        module = DeployedActor(make_actor("ugt", None, NetConfig(), 1.0, universal_layout()), table)
    else:
        module = DeployedActor(make_actor(kind, prior, NetConfig(), a_max, layout))
    meta = policy_metadata(actor=kind, robot_spec=spec.to_dict(), task=task.to_dict(), layout=layout,
                           joint_names=list(prior.joint_names), a_max=a_max, unit="rad/s", source_sha256="0" * 64,
                           step=0, trained_on=["iiwa"])  # fmt: skip
    return module, meta


def percentiles(fn, x, calls: int) -> tuple[float, float]:
    for _ in range(WARMUP):
        fn(x)
    ts = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        fn(x)
        ts[i] = time.perf_counter_ns() - t0
    return float(np.percentile(ts, 50)) / 1e3, float(np.percentile(ts, 99)) / 1e3


def runners(module: DeployedActor, meta: dict, folder: Path, kind: str) -> dict:
    """name → (callable, its input) for one actor; a runner that cannot be built maps to its reason."""
    dim = sum(f["size"] for f in meta["layout"]["fields"])
    out = {}

    def eager(x):
        with torch.inference_mode():
            return module(x)

    out["torch eager"] = eager
    try:
        compiled = torch.compile(module, dynamic=False)
        with torch.inference_mode():
            compiled(torch.zeros(1, dim))

        def comp(x):
            with torch.inference_mode():
                return compiled(x)

        out["torch.compile"] = comp
    except Exception as exc:  # inductor needs a C++ compiler; say why instead of failing the table
        out["torch.compile"] = f"— ({type(exc).__name__})"
    export_torch(module, dim, meta, folder / f"{kind}.pt2")
    program = torch.export.load(str(folder / f"{kind}.pt2")).module()

    def exported(x):
        with torch.inference_mode():
            return program(x)

    out["torch.export"] = exported
    export_onnx(module, dim, meta, folder / f"{kind}.onnx")
    policy = load(folder / f"{kind}.onnx")
    session = policy._session
    out["onnxruntime"] = lambda x: session.run(None, {INPUT: x})
    out["structprior.policy"] = policy.act
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=3000)
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    torch.set_num_threads(1)
    env = TrackingEnv(robots.resolve("iiwa"), make_task("tracking"))
    obs, _ = env.reset(seed=1_000_000)
    env.close()
    x_np = obs.astype(np.float32)[None]
    with recorded("bench_policy_latency", args.record), tempfile.TemporaryDirectory() as tmp:
        print(f"batch 1, one thread, {args.calls} calls after {WARMUP} warm-up; µs per action, p50 / p99")
        names = ("torch eager", "torch.compile", "torch.export", "onnxruntime", "structprior.policy")
        print("| actor | " + " | ".join(names) + " |")
        print("|---" * (len(names) + 1) + "|")
        for kind in KINDS:
            module, meta = module_and_meta(kind)
            cells = []
            for name, fn in runners(module, meta, Path(tmp), kind).items():
                if isinstance(fn, str):
                    cells.append(fn)
                    continue
                x = x_np if name in ("onnxruntime", "structprior.policy") else torch.as_tensor(x_np)
                p50, p99 = percentiles(fn, x, args.calls)
                cells.append(f"{p50:.0f} / {p99:.0f}")
            print(f"| {kind} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
