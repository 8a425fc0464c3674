"""Every actor, several seeds, both task variants, on one robot: final held-out metrics and learning
curves against wall-clock, with the DLS line and (when present) SB3 TD3's runs on the same targets.

    .venv/bin/python benchmarks/bench_actors.py --out runs/bench_actors [--jobs 2] [--record]
        [--actors mlp gnn transformer gt] [--tasks tracking paper] [--seeds 0 1 2] [--steps 20000]
        [--sim kinematic] [--num-envs 16] [--sb3-steps 30000 --sb3-seeds 0]

Runs are ordinary ``train`` run directories (OUT/TASK_ACTOR_seedS), trained one torch thread each,
``--jobs`` at a time; a finished run is not trained again, so the command can be re-run to add
seeds or to redraw. Every run uses the same preset (quick) and the same settings for all actors.
Prints, per task and actor: final success, RMSE, max deviation and return as median [min, max]
over seeds, the wall-clock to the first evaluation with ≥ 90 % success, and how many runs
collapsed (final actions saturated: ≥ 90 % of the held-out evaluation's |a| ≥ 0.99 a_max).
Writes OUT/curves_TASK.png (success and RMSE against wall-clock).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from results import recorded  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COLORS = {"mlp": "tab:blue", "gnn": "tab:green", "transformer": "tab:orange", "gt": "tab:red", "sb3_td3": "tab:gray"}


def rows(run: Path) -> list[dict]:
    p = run / "metrics.jsonl"
    return [json.loads(ln) for ln in p.read_text().splitlines() if ln.strip()] if p.exists() else []


def finished(run: Path, steps: int) -> bool:
    r = rows(run)
    return bool(r) and r[-1]["step"] >= steps and (run / "checkpoint.pt").exists()


def train_cmd(args, task: str, actor: str, seed: int, run: Path) -> list[str]:
    return [
        sys.executable, "-m", "tools.train", "--preset", "quick",
        "--robot", args.robot, "--actor", actor, "--task", task,
        "--sim", args.sim, "--num-envs", str(args.num_envs), "--steps", str(args.steps), "--seed", str(seed),
        "--threads", "1", "--device", "cpu", "--eval-every", str(args.eval_every),
        "--eval-episodes", str(args.eval_episodes), "--out", str(run),
    ]  # fmt: skip


def sb3_cmd(args, task: str, seed: int, run: Path) -> list[str]:
    return [
        sys.executable, str(ROOT / "benchmarks" / "sb3_train.py"), "--robot", args.robot, "--task", task,
        "--steps", str(args.sb3_steps), "--seed", str(seed), "--eval-every", str(args.eval_every),
        "--eval-episodes", str(args.eval_episodes), "--out", str(run),
    ]  # fmt: skip


def run_queue(jobs: list[tuple[Path, list[str]]], parallel: int) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    running: list[tuple[Path, subprocess.Popen]] = []
    todo = list(jobs)
    t0 = time.perf_counter()
    while todo or running:
        while todo and len(running) < parallel:
            run, cmd = todo.pop(0)
            if (run / "checkpoint.pt").exists():  # an unfinished run of an interrupted study: resume it
                cmd = [sys.executable, "-m", "tools.train", "--resume", str(run), "--threads", "1"]
            elif run.exists():  # started but never checkpointed (or an SB3 run): start it again
                shutil.rmtree(run)
            log = run.with_suffix(".log").open("w")
            running.append((run, subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)))
            print(f"[{time.perf_counter() - t0:6.0f} s] start {run.name} ({len(todo)} queued)", flush=True)
        time.sleep(2)
        for item in list(running):
            if item[1].poll() is not None:
                running.remove(item)
                status = "done" if item[1].returncode == 0 else f"FAILED ({item[1].returncode})"
                print(f"[{time.perf_counter() - t0:6.0f} s] {status} {item[0].name}", flush=True)


def saturated_fraction(run: Path) -> float | None:
    """Share of |a| ≥ 0.99 a_max over one held-out episode of the final actor (None for SB3 runs)."""
    if not (run / "checkpoint.pt").exists():
        return None
    import numpy as np

    from envs import TrackingEnv
    from envs.evaluation import run_episode
    from robots import RobotSpec
    from tools.evaluate import load_policy

    policy, cfg, ck = load_policy(str(run))
    env = TrackingEnv(RobotSpec.from_dict(cfg.robot_spec), cfg.task)
    acts = run_episode(env, policy, 1_000_000).arrays()["actions"]
    env.close()
    return float(np.mean(np.abs(acts) >= 0.99 * float(ck["a_max"])))


def med_range(xs: list[float], scale: float = 1.0, fmt: str = ".2f") -> str:
    xs = [x * scale for x in xs]
    return f"{statistics.median(xs):{fmt}} [{min(xs):{fmt}}, {max(xs):{fmt}}]"


def time_to(rs: list[dict], target: float = 0.9) -> float | None:
    hit = [r["wall_s"] for r in rs if r["success"] >= target]
    return hit[0] / 60 if hit else None


def summarise(args, out: Path, task: str, actors: list[str]) -> None:
    ref_runs = [out / f"{task}_{a}_seed{s}" for a in actors for s in args.seeds]
    ref = next(
        (json.loads((r / "reference.json").read_text()) for r in ref_runs if (r / "reference.json").exists()), None
    )
    print(
        f"\ntask {task}, robot {args.robot}: final held-out evaluation ({args.eval_episodes} episodes), "
        "median [min, max]"
    )
    print(f"{'actor':<12}{'seeds':>6}{'success':>20}{'RMSE mm':>22}{'max dev mm':>22}{'return':>24}"
          f"{'min to 90 %':>22}{'collapsed':>10}")  # fmt: skip
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for actor in actors:
        runs = [out / f"{task}_{actor}_seed{s}" for s in (args.sb3_seeds if actor == "sb3_td3" else args.seeds)]
        runs = [r for r in runs if rows(r)]
        if not runs:
            continue
        finals = [rows(r)[-1] for r in runs]
        ttos = [time_to(rows(r)) for r in runs]
        tto = ", ".join("—" if t is None else f"{t:.1f}" for t in ttos)
        sat = [saturated_fraction(r) for r in runs]
        collapsed = "—" if sat[0] is None else f"{sum(s >= 0.9 for s in sat)}/{len(sat)}"
        print(
            f"{actor:<12}{len(runs):>6}{med_range([f['success'] for f in finals]):>20}"
            f"{med_range([f['rmse'] for f in finals], 1000, '.1f'):>22}"
            f"{med_range([f['max_deviation'] for f in finals], 1000, '.1f'):>22}"
            f"{med_range([f['return'] for f in finals], 1, '.1f'):>24}{tto:>22}{collapsed:>10}"
        )
        for i, r in enumerate(runs):
            rs = rows(r)
            x = [q["wall_s"] / 60 for q in rs]
            kw = {"color": COLORS.get(actor), "alpha": 0.8, "label": actor if i == 0 else None, "marker": "o", "ms": 2}
            axes[0].plot(x, [q["success"] for q in rs], **kw)
            axes[1].plot(x, [1000 * q["rmse"] for q in rs], **kw)
    if ref:
        print(f"{'dls':<12}{'':>6}{ref['success']['mean']:>20.2f}{1000 * ref['rmse']['mean']:>22.1f}"
              f"{1000 * ref['max_deviation']['mean']:>22.1f}{ref['return']['mean']:>24.1f}")  # fmt: skip
        axes[0].axhline(ref["success"]["mean"], ls="--", color="k", lw=1, label="DLS")
        axes[1].axhline(1000 * ref["rmse"]["mean"], ls="--", color="k", lw=1, label="DLS")
    for ax, title in zip(axes, ("held-out success", "held-out tracking RMSE (mm)")):
        ax.set_xlabel("training wall-clock (min, one core per run)")
        ax.set_title(f"{args.robot}, task {task}: {title}")
        ax.grid(alpha=0.3)
    axes[1].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"curves_{task}.png", dpi=110)
    plt.close(fig)
    print(f"figure: {out / f'curves_{task}.png'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_actors")
    ap.add_argument("--robot", default="iiwa")
    ap.add_argument("--actors", nargs="+", default=["mlp", "gnn", "transformer", "gt"])
    ap.add_argument("--tasks", nargs="+", default=["tracking", "paper"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--sim", default="kinematic")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--eval-every", type=int, default=2_500)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--sb3-steps", type=int, default=0, help="also train SB3 TD3 for this many steps (0: no)")
    ap.add_argument("--sb3-seeds", nargs="+", type=int, default=[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--summary-only", action="store_true")
    ap.add_argument("--record", action="store_true", help="also write the tables into RESULTS.md")
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    jobs = []
    for seed in args.seeds:
        for task in args.tasks:
            for actor in args.actors:
                run = out / f"{task}_{actor}_seed{seed}"
                if not finished(run, args.steps):
                    jobs.append((run, train_cmd(args, task, actor, seed, run)))
            run = out / f"{task}_sb3_td3_seed{seed}"
            if args.sb3_steps and seed in args.sb3_seeds and not rows(run):
                jobs.append((run, sb3_cmd(args, task, seed, run)))
    if not args.summary_only:
        run_queue(jobs, args.jobs)
    actors = [*args.actors, *(["sb3_td3"] if any(out.glob("*_sb3_td3_seed*")) else [])]
    trained_by = [a for a in sys.argv if a not in ("--record", "--summary-only")]
    with recorded(f"bench_actors_{args.robot}", args.record):
        print("runs trained by: .venv/bin/python " + " ".join(trained_by))
        print(f"{args.sim} training, E = {args.num_envs}, {args.steps} steps per run (SB3: PyBullet, its own loop), "
              f"preset quick, one torch thread per run, {args.jobs} runs at a time on this machine")  # fmt: skip
        for task in args.tasks:
            summarise(args, out, task, actors)


if __name__ == "__main__":
    main()
