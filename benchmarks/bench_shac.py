"""SHAC (method §9) through the kinematic twin, against wall-clock, evaluated in PyBullet.

    .venv/bin/python benchmarks/bench_shac.py [--actors gt mlp] [--robot iiwa] [--task tracking]
        [--minutes 5] [--num-envs 16] [--eval-every 1] [--eval-episodes 10] [--seed 0] [--device cpu]
        [--set shac.horizon=32 ...] [--out runs/bench_shac] [--record]
    .venv/bin/python benchmarks/bench_shac.py --plot runs/bench_shac   # redraw curves from the JSON

Per actor: one SHAC run (one torch thread) for ``--minutes`` of *training* wall-clock (evaluation
time is measured separately and not counted), evaluated every ``--eval-every`` training minutes
and at the end on the held-out targets (seeds 10⁶ + i, ``envs.evaluation``) in PyBullet — and,
to measure the sim-to-sim gap, on the same targets in the twin (a 10-env twin whose goals are
overwritten with PyBullet's held-out goals; both start at the home pose, so the episodes are the
same task). Prints a table per actor (minutes, env steps, PyBullet success, RMSE, max deviation,
return, and twin success/RMSE), the DLS controller's line on the same PyBullet targets, and writes
OUT/curve_ACTOR.json (every evaluation row, the config, the DLS line) and OUT/curves.png.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import robots  # noqa: E402
from agents import NetConfig, make_actor  # noqa: E402
from agents.policy import ActorPolicy  # noqa: E402
from agents.shac import SHAC, SHACConfig  # noqa: E402
from envs.dls import DLSController  # noqa: E402
from envs.evaluation import HELD_OUT_SEED, run_episodes, summarize  # noqa: E402
from envs.kinematic_env import KinematicTrackingVectorEnv  # noqa: E402
from envs.metrics import episode_metrics  # noqa: E402
from envs.task import make_task  # noqa: E402
from envs.tracking_env import TrackingEnv  # noqa: E402
from results import recorded  # noqa: E402
from tools.common import spec_chain_and_prior  # noqa: E402

TRAIN_SEED = 2**32 + 12345  # the twin's training resets: far from the held-out seeds
METRICS = ("success", "rmse", "max_deviation", "return")


def parse_sets(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set takes key=value, got {item!r}")
        key = key.removeprefix("shac.")
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


def held_out_goals(env: TrackingEnv, episodes: int) -> np.ndarray:
    return np.array([env.layout.get(env.reset(seed=HELD_OUT_SEED + i)[0], "goal") for i in range(episodes)])


@torch.no_grad()
def twin_eval(twin: KinematicTrackingVectorEnv, actor, goals: np.ndarray) -> dict[str, float]:
    """The held-out PyBullet targets in the twin: method §7 metrics, mean over episodes."""
    obs, info = twin.reset(seed=0)
    twin.goal = torch.as_tensor(goals, dtype=twin.dtype, device=twin.device)  # same episodes as PyBullet
    obs = twin.obs()
    p_ee, p_ref, rewards, actions = [twin.p.clone()], [twin.p0.clone()], [], []
    for _ in range(twin.cfg.episode_steps):
        a = actor(obs)
        obs, r, _, _, info = twin.step(a)
        p_ee.append(twin.p.clone()), p_ref.append(info["p_ref"].clone()), rewards.append(r), actions.append(a)
    P, R = torch.stack(p_ee, 1).cpu().numpy(), torch.stack(p_ref, 1).cpu().numpy()
    rw, ac = torch.stack(rewards, 1).cpu().numpy(), torch.stack(actions, 1).cpu().numpy()
    rows = [episode_metrics(P[k], R[k], goals[k], rw[k], ac[k], twin.cfg.success_threshold) for k in range(len(goals))]
    return {m: float(np.mean([r[m] for r in rows])) for m in METRICS}


def pybullet_eval(env: TrackingEnv, policy, episodes: int) -> dict[str, float]:
    s = summarize(r.metrics() for r in run_episodes(env, policy, episodes))
    return {m: s[m]["mean"] for m in METRICS}


def fmt_row(r: dict) -> str:
    return (
        f"{r['minutes']:>7.2f} {r['env_steps']:>10d} {r['success']:>8.0%} {1000 * r['rmse']:>8.1f} "
        f"{1000 * r['max_deviation']:>8.1f} {r['return']:>8.1f} {r['twin_success']:>8.0%} "
        f"{1000 * r['twin_rmse']:>8.1f} {r['twin_return']:>8.1f}"
    )


HEADER = (
    f"{'minutes':>7} {'steps':>10} {'success':>8} {'rmse mm':>8} {'maxdev':>8} {'return':>8} "
    f"{'twin ok':>8} {'twin mm':>8} {'twin ret':>8}"
)


def train_one(args, actor_kind: str, cfg: SHACConfig, spec, prior, task, eval_env, goals, out: Path) -> dict:
    torch.manual_seed(args.seed)
    env = KinematicTrackingVectorEnv(spec, args.num_envs, device=args.device, config=task)
    twin_eval_env = KinematicTrackingVectorEnv(spec, len(goals), device=args.device, config=task)
    actor = make_actor(actor_kind, prior, NetConfig(), env.a_max, env.layout)
    agent = SHAC(actor, env.layout.dim, cfg, args.device, seed=args.seed)
    env.reset(seed=TRAIN_SEED + args.seed)
    budget = 60.0 * args.minutes
    rows, train_s, eval_s, next_eval = [], 0.0, 0.0, 0.0
    last_print, recent = 0.0, []

    def evaluate():
        nonlocal eval_s
        t0 = time.perf_counter()
        pb = pybullet_eval(eval_env, ActorPolicy(agent.actor, args.device), args.eval_episodes)
        agent.actor.train()
        tw = twin_eval(twin_eval_env, agent.actor, goals)
        eval_s += time.perf_counter() - t0
        row = {"minutes": train_s / 60, "env_steps": agent.env_steps, "windows": agent.windows, **pb}
        row |= {f"twin_{k}": v for k, v in tw.items()}
        row["train_return"] = float(np.mean(recent)) if recent else float("nan")
        rows.append(row)
        print(fmt_row(row), flush=True)

    print(f"\n{actor_kind} — SHAC {cfg.to_dict()}\n{HEADER}", flush=True)
    while True:
        if train_s >= next_eval:
            evaluate()
            next_eval += 60.0 * args.eval_every
        if train_s >= budget:
            break
        t0 = time.perf_counter()
        st = agent.learn(env, progress=min(train_s / budget, 1.0) if args.decay else None)
        train_s += time.perf_counter() - t0
        if st["episodes"]:
            recent = (recent + [st["return"]])[-8:]
        if train_s - last_print >= args.progress_every:
            last_print = train_s
            rate = agent.env_steps / max(train_s, 1e-9)
            eta = max(budget - train_s, 0.0)
            print(
                f"  [{train_s / 60:5.2f}/{args.minutes:g} min] steps {agent.env_steps} ({rate:,.0f}/s, ETA {eta:.0f}s) "
                f"r {st['reward']:+.3f} ret {np.mean(recent) if recent else float('nan'):+.1f} "
                f"Lπ {st['actor_loss']:+.3f} LV {st.get('critic_loss', float('nan')):.3g} |g| {st['grad_norm']:.3g} "
                f"|u| {st.get('preact_abs', float('nan')):.2f}",
                file=sys.stderr,
                flush=True,
            )
    if rows[-1]["minutes"] < train_s / 60 - 1e-9:
        evaluate()
    env.close(), twin_eval_env.close()
    result = {
        "actor": actor_kind,
        "robot": spec.name,
        "task": args.task,
        "num_envs": args.num_envs,
        "seed": args.seed,
        "shac": cfg.to_dict(),
        "train_s": train_s,
        "eval_s": eval_s,
        "rows": rows,
    }
    return result


def plot(out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
    dls = None
    for path in sorted(out.glob("curve_*.json")):
        run = json.loads(path.read_text())
        m = [r["minutes"] for r in run["rows"]]
        ax1.plot(m, [r["success"] for r in run["rows"]], "o-", label=f"{run['actor']} (PyBullet)")
        ax1.plot(m, [r["twin_success"] for r in run["rows"]], ":", label=f"{run['actor']} (twin)")
        ax2.plot(m, [1000 * r["rmse"] for r in run["rows"]], "o-", label=f"{run['actor']} (PyBullet)")
        ax2.plot(m, [1000 * r["twin_rmse"] for r in run["rows"]], ":", label=f"{run['actor']} (twin)")
        dls = run.get("dls", dls)
    if dls:
        ax1.axhline(dls["success"], color="k", lw=0.8, ls="--", label="DLS")
        ax2.axhline(1000 * dls["rmse"], color="k", lw=0.8, ls="--", label="DLS")
    ax1.set(xlabel="training minutes (1 core)", ylabel="held-out success", ylim=(-0.05, 1.05))
    ax2.set(xlabel="training minutes (1 core)", ylabel="RMSE (mm)", yscale="log")
    ax2.axhline(20, color="gray", lw=0.6, ls=":")
    ax1.legend(fontsize=7), ax2.legend(fontsize=7)
    fig.suptitle("SHAC through the kinematic twin, evaluated on held-out targets")
    fig.tight_layout()
    png = out / "curves.png"
    fig.savefig(png, dpi=110)
    return png


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--actors", nargs="+", default=["gt"], choices=["mlp", "gnn", "transformer", "gt"])
    ap.add_argument("--robot", default="iiwa")
    ap.add_argument("--task", default="tracking")
    ap.add_argument("--minutes", type=float, default=5.0, help="training wall-clock per actor")
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--eval-every", type=float, default=1.0, help="training minutes between evaluations")
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--device", default="cpu", help="training device (PyBullet evaluation runs on the CPU)")
    ap.add_argument("--no-decay", dest="decay", action="store_false", help="no lr decay over the budget")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="SHACConfig overrides")
    ap.add_argument("--progress-every", type=float, default=15.0, help="seconds between progress lines")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_shac")
    ap.add_argument("--plot", type=Path, default=None, help="only redraw OUT/curves.png from its JSON")
    ap.add_argument("--record", action="store_true", help="write the tables into RESULTS.md")
    args = ap.parse_args(argv)
    if args.plot is not None:
        print(plot(args.plot))
        return 0
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)
    cfg = replace(SHACConfig(), **parse_sets(args.set)) if args.set else SHACConfig()
    spec = robots.resolve(args.robot)
    _, prior = spec_chain_and_prior(spec, "urdf")
    task = make_task(args.task)
    eval_env = TrackingEnv(spec, task)
    goals = held_out_goals(eval_env, args.eval_episodes)
    args.out.mkdir(parents=True, exist_ok=True)
    with recorded(f"bench_shac_{args.robot}_{args.task}", args.record):
        t0 = time.perf_counter()
        dls = pybullet_eval(eval_env, DLSController.for_env(eval_env), args.eval_episodes)
        print(
            f"{spec.name}, task {args.task}, {args.num_envs} twin envs, {args.eval_episodes} held-out PyBullet "
            f"episodes; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
        )
        print(
            f"DLS: success {dls['success']:.0%}, RMSE {1000 * dls['rmse']:.1f} mm, "
            f"max deviation {1000 * dls['max_deviation']:.1f} mm, return {dls['return']:.1f} "
            f"({time.perf_counter() - t0:.1f} s)"
        )
        for kind in args.actors:
            result = train_one(args, kind, cfg, spec, prior, task, eval_env, goals, args.out)
            result["dls"] = dls
            path = args.out / f"curve_{kind}.json"
            path.write_text(json.dumps(result, indent=1))
            best = result["rows"][-1]
            goal = next((r for r in result["rows"] if r["success"] >= 0.9 and r["rmse"] <= 0.02), None)
            reached = (
                f"goal (≥ 90 % and ≤ 20 mm) first met at {goal['minutes']:.2f} min, {goal['env_steps']} steps"
                if goal
                else "goal (≥ 90 % and ≤ 20 mm) not met"
            )
            print(
                f"{kind}: final success {best['success']:.0%}, RMSE {1000 * best['rmse']:.1f} mm after "
                f"{result['train_s'] / 60:.2f} training min ({best['env_steps']} env steps; evaluation "
                f"{result['eval_s']:.0f} s extra); {reached}; load average {os.getloadavg()[0]:.1f} → {path}"
            )
    eval_env.close()
    print(plot(args.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
