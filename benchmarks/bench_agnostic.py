"""One policy for many arms (method §11): specialists vs one multi-robot policy on the same total
training wall-clock, zero-shot transfer to arms never trained on, and fine-tuning vs from scratch.

    .venv/bin/python benchmarks/bench_agnostic.py [--minutes 2] [--zero-shot ARM ...]
        [--finetune ARM ...] [--finetune-minutes 1.5] [--seed 0] [--out runs/bench_agnostic] [--record]
    .venv/bin/python benchmarks/bench_agnostic.py --table-only --out runs/bench_agnostic

All learners are SHAC through the twin (tracking task, one torch thread, one run at a time),
evaluated in PyBullet on each arm's 10 held-out targets (``--eval-episodes``):

1. specialists: the paper's GT (``--actor gt``) on each training arm (robots.TRAIN_ARMS) for
   ``--minutes`` each, 16 envs;
2. multi: the robot-agnostic GT (``--actor ugt``) on all training arms at once, 8 envs per arm,
   for the specialists' total (3 × ``--minutes``);
3. zero-shot: ``evaluate`` of the multi policy on every arm of ``--zero-shot`` (default: the
   held-out and the test arms of ``robots.EXAMPLE_ARMS``), beside DLS;
4. fine-tune vs scratch on each ``--finetune`` arm (default: the held-out arms): ugt from the
   multi policy (``--init-from``) and ugt from scratch, each ``--finetune-minutes``, evaluated every
   4096 steps; the table gives the first training minute at ≥ 90 % success.

Writes OUT/summary.json and prints the tables (``--record``: into RESULTS.md, block bench_agnostic).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from results import recorded

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import robots  # noqa: E402

COMMON = ["--preset", "quick", "--algo", "shac", "--task", "tracking", "--device", "cpu", "--threads", "1",
          "--checkpoint-every", "100000000"]


def run(cmd: list[str], log: Path) -> None:
    print(f"$ {' '.join(cmd)}", flush=True)
    with log.open("w") as fh:
        code = subprocess.call([sys.executable, "-m", *cmd], cwd=ROOT, env={**os.environ, "OMP_NUM_THREADS": "1"},
                               stdout=fh, stderr=subprocess.STDOUT)  # fmt: skip
    if code != 0:
        raise SystemExit(f"failed ({code}); see {log}")


def train(out: Path, seed: int, minutes: float, eval_every: int, episodes: int, *flags: str) -> None:
    cmd = ["tools.train", *COMMON, "--seed", str(seed), "--minutes", str(minutes), "--eval-every", str(eval_every),
           "--eval-episodes", str(episodes), "--out", str(out), *flags]  # fmt: skip
    run(cmd, out.with_suffix(".log"))


def rows(run_dir: Path) -> list[dict]:
    return [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x.strip()]


def first_at(rs: list[dict], key: str = "success", target: float = 0.9) -> float | None:
    hit = next((r for r in rs if r[key] >= target), None)
    return None if hit is None else hit["train_s"] / 60


def tables(out: Path, args) -> str:
    lines = []
    multi = rows(out / "multi")[-1]
    ref = json.loads((out / "multi" / "reference.json").read_text())["per_robot"]
    spec_min = sum(rows(out / f"specialist_{a}")[-1]["train_s"] for a in robots.TRAIN_ARMS) / 60
    lines.append(f"1. specialists (gt, {args.minutes:g} min each, {spec_min:.1f} min in all) vs one ugt policy on all "
                 f"({multi['train_s'] / 60:.1f} min), final held-out evaluation ({args.eval_episodes} episodes per arm)")  # fmt: skip
    lines.append(f"{'arm':<10}{'spec. success':>14}{'spec. mm':>10}{'multi success':>14}{'multi mm':>10}"
                 f"{'success ratio':>14}{'RMSE ratio':>11}{'DLS mm':>8}")  # fmt: skip
    for arm in robots.TRAIN_ARMS:
        s = rows(out / f"specialist_{arm}")[-1]
        ms, mr = multi[f"{arm}/success"], multi[f"{arm}/rmse"]
        ratio = ms / s["success"] if s["success"] else float("nan")
        lines.append(f"{arm:<10}{s['success']:>14.2f}{1000 * s['rmse']:>10.1f}{ms:>14.2f}{1000 * mr:>10.1f}"
                     f"{ratio:>14.2f}{mr / s['rmse']:>11.2f}{1000 * ref[arm]['rmse']['mean']:>8.1f}")  # fmt: skip
    zs = json.loads((out / "zero_shot.json").read_text()) if (out / "zero_shot.json").exists() else None
    if zs:
        lines.append(f"\n2. zero-shot: the multi policy on arms it never trained on ({args.eval_episodes} episodes each)")
        lines.append(f"{'arm':<18}{'set':>9}{'joints':>7}{'success':>9}{'RMSE mm':>9}{'DLS success':>12}{'DLS mm':>8}")
        for arm, r in zs["robots"].items():
            m, d = r["metrics"]["ugt"], r["metrics"]["dls"]
            kind = robots.arm_set(arm) or "—"
            lines.append(f"{arm:<18}{kind:>9}{r['joints']:>7}{m['success']['mean']:>9.2f}{1000 * m['rmse']['mean']:>9.1f}"
                         f"{d['success']['mean']:>12.2f}{1000 * d['rmse']['mean']:>8.1f}")  # fmt: skip
    ft = [a for a in args.finetune if (out / f"finetune_{a}").exists()]
    if ft:
        lines.append(f"\n3. fine-tune from the multi policy vs from scratch (ugt, {args.finetune_minutes:g} min each, "
                     "evaluation every 4096 steps): first training minute at ≥ 90 % success, final success / RMSE")  # fmt: skip
        lines.append(f"{'arm':<12}{'fine-tune min':>14}{'scratch min':>12}{'ratio':>7}{'ft success':>11}{'ft mm':>7}"
                     f"{'scratch success':>16}{'scratch mm':>11}")  # fmt: skip
        for arm in ft:
            f, s = rows(out / f"finetune_{arm}"), rows(out / f"scratch_{arm}")
            tf, ts = first_at(f), first_at(s)
            ratio = f"{tf / ts:.2f}" if tf is not None and ts else "—"
            show = lambda t: "not reached" if t is None else f"{t:.2f}"  # noqa: E731
            lines.append(f"{arm:<12}{show(tf):>14}{show(ts):>12}{ratio:>7}{f[-1]['success']:>11.2f}"
                         f"{1000 * f[-1]['rmse']:>7.1f}{s[-1]['success']:>16.2f}{1000 * s[-1]['rmse']:>11.1f}")  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=2.0, help="training minutes per specialist")
    # validation arms only by default: the test arms are for a result's final report (issue 26)
    ap.add_argument("--zero-shot", nargs="+", default=list(robots.VALIDATION_ARMS))
    ap.add_argument("--finetune", nargs="*", default=list(robots.VALIDATION_ARMS))
    ap.add_argument("--finetune-minutes", type=float, default=1.5)
    ap.add_argument("--eval-episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/bench_agnostic"))
    ap.add_argument("--table-only", action="store_true")
    ap.add_argument("--record", action="store_true", help="also write the tables into RESULTS.md")
    args = ap.parse_args()
    out, k = args.out, len(robots.TRAIN_ARMS)
    if not args.table_only:
        if out.exists() and any(out.iterdir()):
            raise SystemExit(f"--out {out} exists and is not empty; pick another (or --table-only)")
        out.mkdir(parents=True, exist_ok=True)
        ep, every = args.eval_episodes, 20_000
        for arm in robots.TRAIN_ARMS:
            train(out / f"specialist_{arm}", args.seed, args.minutes, every, ep, "--actor", "gt", "--robot", arm)
        train(out / "multi", args.seed, k * args.minutes, every * k // 2, ep, "--actor", "ugt",
              "--robot", ",".join(robots.TRAIN_ARMS), "--num-envs", str(8 * k), "--steps", str(k * 100_000))  # fmt: skip
        run(["tools.evaluate", str(out / "multi"), "--episodes", str(ep), "--robot", ",".join(args.zero_shot)],
            out / "zero_shot.log")  # fmt: skip
        os.replace(out / "multi" / "evaluation.json", out / "zero_shot.json")
        for arm in args.finetune:
            for name, extra in (("finetune", ["--init-from", str(out / "multi")]), ("scratch", ["--actor", "ugt"])):
                train(out / f"{name}_{arm}", args.seed, args.finetune_minutes, 4096, ep, "--robot", arm,
                      "--num-envs", "16", *extra)  # fmt: skip
    with recorded("bench_agnostic", args.record):
        print(tables(out, args))


if __name__ == "__main__":
    main()
