"""Wall-clock time until the held-out PyBullet evaluation first reaches a success rate, for
PyBullet training and kinematic-twin training, run side by side (one torch thread each).

    .venv/bin/python benchmarks/bench_time_to_success.py [--actor mlp] [--target 0.9] [--budget 900]
        [--eval-every 2000] [--compile] [--out DIR]

Each run is a `train` process with the `quick` preset (the twin: --num-envs 16, 4 updates per
vector step, the same batch and learning rate) and evaluation every ``eval_every`` steps on 10
held-out targets (``--compile`` passes `train --compile` to both); a run stops at the target or
when ``budget`` seconds have passed. Times come from the ``wall_s`` column of metrics.jsonl
(training time, evaluations included). ``--out`` keeps the two run directories (default: a
temporary directory) so that `python -m tools.plot` can draw their curves.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import recorded

ROOT = Path(__file__).resolve().parents[1]


def launch(out: Path, actor: str, sim: list[str], eval_every: int) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "tools.train",
        "--actor",
        actor,
        "--preset",
        "quick",
        "--device",
        "cpu",
        "--threads",
        "1",
        "--steps",
        "1000000",
        "--eval-every",
        str(eval_every),
        "--out",
        str(out),
        *sim,
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.with_suffix(".log").open("w") as log:  # train's progress bar and errors, beside the run directory
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)


def rows(out: Path) -> list[dict]:
    path = out / "metrics.jsonl"
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()] if path.exists() else []


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--actor", default="mlp")
    ap.add_argument("--target", type=float, default=0.9)
    ap.add_argument("--budget", type=float, default=900.0)
    ap.add_argument("--eval-every", type=int, default=2000)
    ap.add_argument("--compile", action="store_true", help="train --compile (both runs)")
    ap.add_argument("--out", help="keep the run directories under OUT/pybullet and OUT/kinematic")
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    block = f"bench_time_to_success_{args.actor}" if args.actor != "mlp" else "bench_time_to_success"
    with recorded(block, args.record):
        extra = ["--compile"] if args.compile else []
        sims = {
            "pybullet": extra,
            "kinematic": ["--sim", "kinematic", "--num-envs", "16", "--updates-per-step", "4", *extra],
        }
        if args.out and Path(args.out).exists() and any(Path(args.out).iterdir()):
            sys.exit(f"--out {args.out} exists and is not empty; pick another directory")
        with tempfile.TemporaryDirectory() as tmp:
            d = args.out or tmp
            outs = {k: Path(d) / k for k in sims}
            procs = {k: launch(outs[k], args.actor, v, args.eval_every) for k, v in sims.items()}
            t0, hit = time.time(), {}
            while time.time() - t0 < args.budget and len(hit) < len(sims):
                time.sleep(5)
                for k in sims:
                    if k not in hit:
                        done = [r for r in rows(outs[k]) if r["success"] >= args.target]
                        if done:
                            hit[k] = done[0]
                            procs[k].terminate()
            for p in procs.values():
                p.terminate()
                p.wait()
            print(
                f"{args.actor}{' (compiled)' if args.compile else ''}: first held-out success ≥ {args.target:.2f} "
                f"(budget {args.budget:.0f} s each, run together, evaluation every {args.eval_every} steps)"
            )
            print(f"{'training sim':<12}{'wall s':>9}{'env steps':>11}{'best success':>14}")
            for k in sims:
                rs = rows(outs[k])
                best = max((r["success"] for r in rs), default=float("nan"))
                if k in hit:
                    print(f"{k:<12}{hit[k]['wall_s']:>9.0f}{hit[k]['step']:>11}{best:>14.2f}")
                else:
                    last = rs[-1] if rs else {"wall_s": float("nan"), "step": 0}
                    print(
                        f"{k:<12}{'> ' + format(last['wall_s'], '.0f'):>9}{last['step']:>11}{best:>14.2f}"
                        "  (not reached)"
                    )


if __name__ == "__main__":
    main()
