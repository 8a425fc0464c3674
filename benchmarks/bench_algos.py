"""GT on one wall-clock budget with three learners — TD3 in PyBullet, TD3 in the kinematic twin,
SHAC through the twin's gradients — then a TD3 fine-tune in PyBullet from the SHAC actor.

    .venv/bin/python benchmarks/bench_algos.py [--minutes 5] [--finetune-minutes 2] [--seeds 0]
        [--learners td3_pybullet td3_twin shac] [--shac-eval-every 20000] [--actor gt] [--robot iiwa]
        [--out runs/bench_algos] [--record NAME]
    .venv/bin/python benchmarks/bench_algos.py --table-only --out runs/bench_algos   # table + figure again

Every run is a `train` process (quick preset, tracking task, one torch thread) run one after the
other, so that each has a core to itself, stopped by ``train --minutes`` after the same budget of
*training* time (evaluations and the DLS reference are not counted: ``train_s`` in metrics.jsonl).
Held-out evaluation is always in PyBullet on the same 10 targets, every ``eval_every`` steps,
chosen per learner so that each is evaluated about every 30 training seconds:

| learner | train flags | eval every |
|---|---|---|
| td3_pybullet | `--sim pybullet` (one env) | 1,000 |
| td3_twin | `--sim kinematic --num-envs 16` (the best TD3 setting of bench_actors) | 2,000 |
| shac | `--algo shac` (16 envs, h = 16, 200k steps: its learning rates decay over them) | 20,000 |
| finetune | `--init-from shac --sim pybullet --warmup 0 --set td3.critic_warmup_steps=1000 --set td3.actor_lr=1e-4` | 1,000 |

Run directories are OUT/LEARNER_seedS (the fine-tune: OUT/finetune_seedS). Prints, per run, the first training minute at which held-out success ≥ 0.9 with RMSE ≤ 2 cm,
the final success / RMSE, and the best RMSE; writes OUT/curves.png (success and RMSE against
training minutes, DLS dashed), copied to ``--figure``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from results import recorded

ROOT = Path(__file__).resolve().parents[1]
MANY = ["--steps", "100000000"]  # TD3 has no schedule over the run: the budget alone ends it
LEARNERS = {
    "td3_pybullet": (["--sim", "pybullet", *MANY], 1_000),
    "td3_twin": (["--sim", "kinematic", "--num-envs", "16", *MANY], 2_000),
    # SHAC's learning rates decay over the run's steps: its default 200k is ~5 min of GT here
    "shac": (["--algo", "shac"], 20_000),
}
# the fine-tune: the actor fills the buffer from the start; for its first 1000 transitions only the
# critics learn (without that the fresh critic first pulled a 1.2 mm policy to 32 mm), then a slow actor
FINETUNE = (["--sim", "pybullet", "--warmup", "0", "--set", "td3.critic_warmup_steps=1000",
             "--set", "td3.actor_lr=1e-4", *MANY], 1_000)  # fmt: skip
GOAL_SUCCESS, GOAL_RMSE = 0.9, 0.02


def train(out: Path, args, seed: int, flags: list[str], eval_every: int, minutes: float) -> None:
    cmd = [sys.executable, "-m", "tools.train", "--robot", args.robot, "--actor", args.actor, "--preset", "quick"]
    cmd += ["--task", "tracking", "--seed", str(seed), "--device", "cpu", "--threads", "1"]
    cmd += ["--eval-every", str(eval_every), "--checkpoint-every", "100000000", "--minutes", str(minutes)]
    cmd += ["--out", str(out), *flags]
    print(f"\n$ {' '.join(cmd[2:])}", flush=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with out.with_suffix(".log").open("w") as log:
        code = subprocess.call(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    tail = out.with_suffix(".log").read_text().strip().splitlines()[-1:]
    print(f"  exit {code}: {tail[0] if tail else ''}", flush=True)
    if code != 0:
        raise SystemExit(f"{out.name} failed; see {out.with_suffix('.log')}")


def metrics(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.exists() else []


def first_goal(rows: list[dict]) -> dict | None:
    return next((r for r in rows if r["success"] >= GOAL_SUCCESS and r["rmse"] <= GOAL_RMSE), None)


def first_tracked(rows: list[dict]) -> dict | None:
    """The first evaluation with ≥ 90 % of its episodes *tracked* (the strict criterion of issue 26:
    max deviation ≤ 2 cm, end-point ≤ 1 cm; envs.metrics), which headlines use."""
    return next((r for r in rows if r.get("tracked", -1.0) >= GOAL_SUCCESS), None)


def runs(out: Path) -> list[Path]:
    """The run directories of OUT, learners in LEARNERS order, then the fine-tunes; by seed."""
    order = {name: i for i, name in enumerate((*LEARNERS, "finetune"))}
    found = [d for d in out.glob("*_seed*") if d.is_dir() and d.name.rsplit("_seed", 1)[0] in order]
    return sorted(found, key=lambda d: (order[d.name.rsplit("_seed", 1)[0]], int(d.name.rsplit("_seed", 1)[1])))


def reference(out: Path) -> dict | None:
    refs = [d / "reference.json" for d in runs(out) if (d / "reference.json").exists()]
    return json.loads(refs[0].read_text()) if refs else None  # the same held-out targets for every run


def table(out: Path) -> str:
    lines = [f"{'run':<20}{'steps':>10}{'train min':>10}{'to 90 % min':>12}{'to goal min':>12}{'tracked min':>12}"
             f"{'success':>9}{'tracked':>8}{'RMSE mm':>9}{'best mm':>9}"]  # fmt: skip
    for run in runs(out):
        rows = metrics(run)
        if not rows:
            continue
        last, hit = rows[-1], first_goal(rows)
        to_goal = f"{hit['train_s'] / 60:.2f}" if hit else "not reached"
        hit90 = next((r for r in rows if r["success"] >= GOAL_SUCCESS), None)
        to_90 = f"{hit90['train_s'] / 60:.2f}" if hit90 else "not reached"
        best = min(r["rmse"] for r in rows)
        tr = first_tracked(rows)
        to_tr = f"{tr['train_s'] / 60:.2f}" if tr else "not reached"
        lines.append(f"{run.name:<20}{last['step']:>10,}{last['train_s'] / 60:>10.2f}{to_90:>12}{to_goal:>12}{to_tr:>12}"
                     f"{last['success']:>9.2f}{last.get('tracked', float('nan')):>8.2f}{1000 * last['rmse']:>9.1f}"
                     f"{1000 * best:>9.1f}")  # fmt: skip
    ref = reference(out)
    if ref:
        lines.append(f"{'dls':<20}{'':>10}{'':>10}{'':>12}{'':>12}{'':>12}{ref['success']['mean']:>9.2f}"
                     f"{ref.get('tracked', {}).get('mean', float('nan')):>8.2f}{1000 * ref['rmse']['mean']:>9.1f}")  # fmt: skip
    goal = (f"times are training minutes (evaluations excluded) at the first evaluation with held-out success ≥ "
            f"{GOAL_SUCCESS:.0%} (to 90 %), with that and RMSE ≤ {1000 * GOAL_RMSE:.0f} mm (to goal), and with "
            f"≥ {GOAL_SUCCESS:.0%} of its episodes tracked (strict: max deviation ≤ 2 cm, end-point ≤ 1 cm)")
    return "\n".join([goal, *lines])


def plot(out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for run in runs(out):
        rows = metrics(run)
        if not rows:
            continue
        name, seed = run.name.rsplit("_seed", 1)
        source = out / f"shac_seed{seed}"  # the fine-tune continues after its SHAC run's budget
        shift = metrics(source)[-1]["train_s"] / 60 if name == "finetune" and metrics(source) else 0.0
        m = [shift + r["train_s"] / 60 for r in rows]
        label = "TD3 fine-tune in PyBullet from SHAC" if name == "finetune" else name.replace("_", " ")
        label += f" (seed {seed})"
        ax1.plot(m, [r["success"] for r in rows], "o-", ms=3, label=label)
        ax2.plot(m, [1000 * r["rmse"] for r in rows], "o-", ms=3, label=label)
    ref = reference(out)
    if ref:
        ax1.axhline(ref["success"]["mean"], color="k", lw=0.8, ls="--", label="DLS")
        ax2.axhline(1000 * ref["rmse"]["mean"], color="k", lw=0.8, ls="--", label="DLS")
    ax2.axhline(1000 * GOAL_RMSE, color="gray", lw=0.6, ls=":", label="2 cm goal")
    ax1.set(xlabel="training minutes (one core, evaluations excluded)", ylabel="held-out PyBullet success", ylim=(-0.05, 1.05))
    ax2.set(xlabel="training minutes (one core, evaluations excluded)", ylabel="held-out RMSE (mm)", yscale="log")
    ax1.legend(fontsize=7)
    ax2.legend(fontsize=7)
    fig.suptitle("GT on the iiwa tracking task: TD3 (PyBullet, twin) vs SHAC (twin gradients)", fontsize=10)
    fig.tight_layout()
    png = out / "curves.png"
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=5.0, help="training minutes per learner")
    ap.add_argument("--finetune-minutes", type=float, default=2.0, help="0: no fine-tune")
    ap.add_argument("--actor", default="gt")
    ap.add_argument("--robot", default="iiwa")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--learners", nargs="+", choices=list(LEARNERS), default=list(LEARNERS))
    ap.add_argument("--shac-eval-every", type=int, default=20_000, help="SHAC's evaluation interval (steps)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_algos"))
    ap.add_argument("--figure", type=Path, help="also copy the figure here (docs/algos_wallclock.png)")
    ap.add_argument("--table-only", action="store_true", help="print the table and redraw the figure of --out")
    ap.add_argument("--record", metavar="NAME", help="also write the table into RESULTS.md block NAME (bench_algos)")
    args = ap.parse_args()
    out = args.out
    if not args.table_only:
        if out.exists() and any(out.iterdir()):
            raise SystemExit(f"--out {out} exists and is not empty; pick another directory (or --table-only)")
        out.mkdir(parents=True, exist_ok=True)
        for seed in args.seeds:
            for name in args.learners:
                flags, every = LEARNERS[name]
                every = args.shac_eval_every if name == "shac" else every
                train(out / f"{name}_seed{seed}", args, seed, flags, every, args.minutes)
            if args.finetune_minutes > 0 and "shac" in args.learners:
                flags, every = FINETUNE
                flags = ["--init-from", str(out / f"shac_seed{seed}"), *flags]
                train(out / f"finetune_seed{seed}", args, seed, flags, every, args.finetune_minutes)
    with recorded(args.record or "bench_algos", args.record is not None):
        print(f"{args.actor} on {args.robot}, tracking task, {args.minutes:g} training minutes per learner, "
              f"one run after the other, one torch thread; fine-tune {args.finetune_minutes:g} min from the SHAC actor")  # fmt: skip
        print(table(out))
    png = plot(out)
    if args.figure:
        shutil.copyfile(png, args.figure)
    print(f"figure: {png}" + (f" (copied to {args.figure})" if args.figure else ""))


if __name__ == "__main__":
    main()
