"""GT trained on sampled trajectory families, evaluated per family, on shapes it never trained on, and on a
user's CSV path (issue 27's goals), beside DLS on the same references (validation targets).

    .venv/bin/python benchmarks/bench_trajectories.py [--robot iiwa] [--runs all,lines_arcs] [--steps 100000]
        [--seed 0] [--record]

Two runs of the default recipe (`train --robot iiwa`: SHAC in the twin, no value function) with the
preview of K = 3 points: `all` on line, arc, figure8, spline; `lines_arcs` on line and arc only. Each
is evaluated in PyBullet on 20 validation episodes of every family, and `all` on the 30 × 20 cm
figure-eight CSV of tests/test_trajectory.py through the arm's home end-effector position.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))
from results import recorded  # noqa: E402

from envs import TrackingEnv  # noqa: E402
from envs.dls import DLSController  # noqa: E402
from envs.evaluation import TARGET_SETS, evaluate_policy  # noqa: E402
from envs.trajectory import FAMILIES  # noqa: E402
from structprior.errors import StructPriorError  # noqa: E402
from tests.test_trajectory import figure_eight_csv  # noqa: E402
from tools.evaluate import load_policy  # noqa: E402
from tools.train import main as train  # noqa: E402

RUNS = {"all": "line,arc,figure8,spline", "lines_arcs": "line,arc"}
EPISODES = 20


def row(run: str, shape: str, seen: bool, env, policy) -> str:
    seed0 = TARGET_SETS["validation"]
    with torch.no_grad():
        s = evaluate_policy(env, policy, EPISODES, seed0=seed0)[0]
    d = evaluate_policy(env, DLSController.for_env(env), EPISODES, seed0=seed0)[0]
    return (f"| {run} | {shape} | {'yes' if seen else 'no'} | {s['tracked']['mean']:.2f} | {s['rmse']['mean'] * 1000:.1f} "
            f"| {s['max_tracking_error']['mean'] * 1000:.1f} | {d['tracked']['mean']:.2f} | {d['rmse']['mean'] * 1000:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="iiwa")
    ap.add_argument("--runs", default="all,lines_arcs", help="which of " + ", ".join(RUNS))
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.runs.split(","):
            fams, out = RUNS[name], Path(tmp) / name
            assert train(["--robot", args.robot, "--trajectory", fams, "--set", "task.preview=3", "--steps", str(args.steps),
                          "--seed", str(args.seed), "--out", str(out)]) == 0  # fmt: skip
            policy, cfg, _ = load_policy(str(out))
            for shape in FAMILIES:
                env = TrackingEnv(args.robot, replace(cfg.task, trajectory=shape))
                rows.append(row(name, shape, shape in fams.split(","), env, policy))
                env.close()
                print(rows[-1], flush=True)
            if name == "all":
                csv = Path(tmp) / "eight.csv"
                home = TrackingEnv(args.robot, cfg.task)
                figure_eight_csv(csv, home.home_ee)
                home.close()
                try:
                    env = TrackingEnv(args.robot, replace(cfg.task, trajectory=str(csv)))
                except StructPriorError as exc:  # the path is not followable by this arm: say so in the table
                    rows.append(f"| {name} | user CSV figure-eight 30×20 cm | no | refused: {exc} | | | | |")
                else:
                    rows.append(row(name, "user CSV figure-eight 30×20 cm", False, env, policy))
                    env.close()
                print(rows[-1], flush=True)
    block = "trajectory_families" + ("" if args.robot == "iiwa" else f"_{args.robot}")
    with recorded(block, args.record):
        print(f"GT, {args.robot}, default recipe with preview K = 3, {args.steps} steps, seed {args.seed}; {EPISODES} validation "
              "episodes per shape")
        print("| run | shape | trained on | tracked | RMSE mm | max error mm | DLS tracked | DLS RMSE mm |")
        print("|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(r)


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
