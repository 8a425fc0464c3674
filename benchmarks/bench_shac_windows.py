"""Cheaper SHAC windows against the time to the goal, beside TD3: GT on the iiwa tracking task (issue 13).

    .venv/bin/python benchmarks/bench_shac_windows.py [--configs NAME ...] [--seeds 0 1 2] [--minutes 0.25]
        [--eval-every 1024] [--out runs/shac_windows] [--record NAME]
    .venv/bin/python benchmarks/bench_shac_windows.py --table-only --out runs/shac_windows

A SHAC window costs one differentiable rollout of h steps for E envs plus ``critic_iterations``
passes of the value fit (method §9); the ``*_b0`` configurations drop the value (no bootstrap, no
fit: the tracking recipe of method §9). Shorter windows and fewer critic passes give more actor
updates per second; this measures whether that reaches the goal (held-out PyBullet success ≥ 0.9
and RMSE ≤ 2 cm) sooner. Each run is one ``train --algo shac`` process (quick preset, one torch
thread, one after the other), evaluated on the 10 held-out targets every ``--eval-every`` steps
(the TD3 baselines: ``--sim pybullet``, 0.75 min, evaluated every 250 or 80 steps); times are
``train_s`` (evaluations excluded) at the first evaluation that meets each threshold.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from bench_algos import GOAL_RMSE, GOAL_SUCCESS, first_goal, first_tracked, metrics, train

from results import recorded

SHAC = ["--algo", "shac"]
NO_VALUE = ["--set", "shac.critic_iterations=0", "--set", "shac.bootstrap_grad=0"]  # the *_b0 runs
H4, H8, H16 = (["--set", f"shac.horizon={h}"] for h in (4, 8, 16))
H8B0, H8C2 = [*H8, *NO_VALUE], [*H8, "--set", "shac.critic_iterations=2"]
LR2 = ["--set", "shac.actor_lr=2e-4"]
# name: (label, train flags, evaluation interval or None for --eval-every, minutes or None for --minutes)
CONFIGS = {
    "h16": ("SHAC defaults (h 16, 8 critic passes, E 16)", SHAC, None, None),
    "h8": ("SHAC h 8", [*SHAC, *H8], None, None),
    "h8_c2": ("SHAC h 8, 2 critic passes", [*SHAC, *H8C2], None, None),
    "h8_c2_lr": ("SHAC h 8, 2 passes, actor_lr 1e-3",
                 [*SHAC, *H8C2, "--set", "shac.actor_lr=1e-3"],
                 None, None),
    "h4_e32_c2": ("SHAC h 4, E 32, 2 passes",
                  [*SHAC, "--num-envs", "32", *H4, "--set", "shac.critic_iterations=2"],
                  None, None),
    "h8_c2_n05": ("SHAC h 8, 2 passes, noise σ 0.05", [*SHAC, *H8C2, "--set", "shac.noise_std=0.05"], None, None),
    "h8_c2_n0": ("SHAC h 8, 2 passes, no noise", [*SHAC, *H8C2, "--set", "shac.noise_std=0"], None, None),
    "h8_c2_e32": ("SHAC h 8, 2 passes, E 32", [*SHAC, *H8C2, "--num-envs", "32"], None, None),
    # no value bootstrap in the actor's gradient (tracking rewards are local), so no critic fit either
    "h8_b0": ("SHAC h 8, no bootstrap, no critic fit", [*SHAC, *H8B0], None, None),
    "h4_b0": ("SHAC h 4, no bootstrap, no critic fit", [*SHAC, *H4, *NO_VALUE], None, None),
    "h8_b0_lr": ("SHAC h 8, no bootstrap, actor_lr 1e-3", [*SHAC, *H8B0, "--set", "shac.actor_lr=1e-3"], None, None),
    "h16_b0": ("SHAC h 16, no bootstrap, no critic fit", [*SHAC, *H16, *NO_VALUE], None, None),
    "h4_b0_e32": ("SHAC h 4, no bootstrap, E 32", [*SHAC, *H4, *NO_VALUE, "--num-envs", "32"],
                  None, None),
    "h8_b0_n01": ("SHAC h 8, no bootstrap, noise σ 0.1", [*SHAC, *H8B0, "--set", "shac.noise_std=0.1"], None, None),
    "h8_b0_b9": ("SHAC h 8, no bootstrap, Adam β (0.9, 0.999)", [*SHAC, *H8B0, "--set", "shac.betas=[0.9,0.999]"],
                 None, None),
    "h8_b0_lr3": ("SHAC h 8, no bootstrap, actor_lr 3e-4", [*SHAC, *H8B0, "--set", "shac.actor_lr=3e-4"], None, None),
    "h8_b0_lr2": ("SHAC h 8, no bootstrap, actor_lr 2e-4", [*SHAC, *H8B0, *LR2], None, None),
    "h4_b0_lr3": ("SHAC h 4, no bootstrap, actor_lr 3e-4",
                  [*SHAC, *H4, *NO_VALUE, "--set", "shac.actor_lr=3e-4"], None, None),
    "h8_b0_d12k": ("SHAC h 8, no bootstrap, lr decay over 12k steps", [*SHAC, *H8B0, "--steps", "12000"], None, None),
    "h8_b0_lr1": ("SHAC h 8, no bootstrap, actor_lr 1e-4", [*SHAC, *H8B0, "--set", "shac.actor_lr=1e-4"], None, None),
    "h8_b0_lr2_clip": ("SHAC h 8, no bootstrap, lr 2e-4, grad clip 100",
                       [*SHAC, *H8B0, *LR2, "--set", "shac.grad_clip=100"], None, None),
    "h8_b0_lr2_n03": ("SHAC h 8, no bootstrap, lr 2e-4, noise σ 0.3",
                      [*SHAC, *H8B0, *LR2, "--set", "shac.noise_std=0.3"], None, None),
    # the baseline: ttg_fine_eval's fastest TD3 (PyBullet, one env), evaluated every 250 steps
    "td3_pybullet": ("TD3 in PyBullet, 1 env (eval / 250 steps)", ["--sim", "pybullet", "--steps", "100000000"],
                     250, 0.75),
    # the same, evaluated every 80 steps: ~2 s of training once its updates start (250 steps were ~4.7 s)
    "td3_pybullet_fine": ("TD3 in PyBullet, 1 env (eval / 80 steps)", ["--sim", "pybullet", "--steps", "100000000"],
                          80, 0.75),
}  # fmt: skip


# the comparison of RESULTS.md shac_no_value: the tracking recipe, the best critic window, the defaults, TD3
DEFAULT = ("h8_b0_lr2", "h8_c2", "h16", "td3_pybullet_fine")


def seconds(rows: list[dict], goal: bool | str) -> float | None:
    if goal == "tracked":
        hit = first_tracked(rows)
    else:
        hit = first_goal(rows) if goal else next((r for r in rows if r["success"] >= GOAL_SUCCESS), None)
    return hit["train_s"] if hit else None


def _median(xs: list[float | None]) -> float | None:
    got = [x for x in xs if x is not None]
    return statistics.median(got) if got else None


def table(out: Path, configs: list[str], seeds: list[int]) -> str:
    fmt = lambda s: "—" if s is None else f"{s:.1f}"  # noqa: E731
    rows = []
    for name in configs:
        runs = [r for r in (metrics(out / f"{name}_seed{s}") for s in seeds) if r]
        if runs:
            t90 = [seconds(r, goal=False) for r in runs]
            tg = [seconds(r, goal=True) for r in runs]
            tt = [seconds(r, goal="tracked") for r in runs]
            rate = statistics.median(r[-1]["step"] / r[-1]["train_s"] for r in runs)
            final = statistics.median(1000 * r[-1]["rmse"] for r in runs)
            rows.append((CONFIGS[name][0], f"{rate:.0f}", " / ".join(map(fmt, t90)), fmt(_median(t90)),
                         " / ".join(map(fmt, tg)), fmt(_median(tg)), " / ".join(map(fmt, tt)), fmt(_median(tt)),
                         f"{final:.1f}"))  # fmt: skip
    head = ("config", "steps/s", "to 90 %: per seed", "median", "to goal: per seed", "median",
            "to 90 % tracked: per seed", "median", "final mm")
    width = [max(len(c) for c in col) + 2 for col in zip(head, *rows)]
    line = lambda cells: cells[0].ljust(width[0]) + "".join(c.rjust(w) for c, w in zip(cells[1:], width[1:]))  # noqa: E731
    return "\n".join([
        f"training seconds to held-out success ≥ {GOAL_SUCCESS:.0%} (to 90 %) and to that with RMSE ≤ "
        f"{1000 * GOAL_RMSE:.0f} mm (to goal), and to ≥ 90 % of episodes tracked (strict: max deviation ≤ 2 cm, "
        "end-point ≤ 1 cm); — = not within the budget; median over the seeds that got there",
        line(head), *map(line, rows)])  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--configs",
        nargs="+",
        choices=list(CONFIGS),
        default=list(DEFAULT),
        help=f"runs to make (default: {' '.join(DEFAULT)}, RESULTS.md shac_no_value)",
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--minutes", type=float, default=0.25, help="training minutes per SHAC run")
    ap.add_argument("--eval-every", type=int, default=1024, help="held-out evaluation interval of SHAC runs (steps)")
    ap.add_argument("--actor", default="gt")
    ap.add_argument("--robot", default="iiwa")
    ap.add_argument("--out", type=Path, default=Path("runs/shac_windows"))
    ap.add_argument("--table-only", action="store_true", help="print the table of --out")
    ap.add_argument("--record", metavar="NAME", help="also write the table into RESULTS.md block NAME")
    args = ap.parse_args()
    if not args.table_only:
        if args.out.exists() and any(args.out.iterdir()):
            raise SystemExit(f"--out {args.out} exists and is not empty; pick another directory (or --table-only)")
        args.out.mkdir(parents=True, exist_ok=True)
        for seed in args.seeds:
            for name in args.configs:
                _, flags, every, minutes = CONFIGS[name]
                train(
                    args.out / f"{name}_seed{seed}",
                    args,
                    seed,
                    flags,
                    every or args.eval_every,
                    minutes or args.minutes,
                )
    with recorded(args.record or "shac_windows", args.record is not None):
        print(
            f"{args.actor} by SHAC on {args.robot}, tracking task, {args.minutes:g} training minutes per run, "
            f"evaluation every {args.eval_every} steps (10 held-out episodes), one torch thread"
        )
        print(table(args.out, args.configs, args.seeds))


if __name__ == "__main__":
    main()
