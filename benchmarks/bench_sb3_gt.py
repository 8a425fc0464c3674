"""The GT inside Stable-Baselines3's TD3 (agents.sb3.GTPolicy) beside this project's TD3 with the GT, on the
same env (PyBullet, one env, iiwa, tracking task), the same training clock and the same validation targets.

    .venv/bin/python benchmarks/bench_sb3_gt.py [--minutes 3] [--seeds 0 1] [--record]

Neither is tuned: ours at the `quick` preset's TD3 settings (benchmarks/tuning/td3_pybullet.toml without
its search), SB3's at its defaults with Gaussian exploration 0.1·a_max (benchmarks/tuning/sb3_td3_gt.toml
without its search). Each trains for ``minutes`` of training time (evaluations not counted), then 10
validation episodes. Per-seed files: results/sb3_gt/NAME_seedS/ (config, curve, final evaluation).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from results import recorded  # noqa: E402
from tuned_report import train_and_test  # noqa: E402

from tools.tune import Search  # noqa: E402

LEARNERS = ("td3_pybullet", "sb3_td3_gt")


def row(r: dict) -> str:
    s = r["final"]["summary"]
    m = lambda k, f=1.0: s[k]["mean"] * f  # noqa: E731
    return (f"| {r['learner']} | {r['seed']} | {r['step']} | {m('tracked'):.2f} | {m('success'):.2f} | "
            f"{m('rmse', 1000):.1f} | {m('max_deviation', 1000):.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "sb3_gt")
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    results = []
    for seed in args.seeds:
        for name in LEARNERS:
            search = dataclasses.replace(Search.from_file(ROOT / "benchmarks" / "tuning" / f"{name}.toml"),
                                         minutes=args.minutes)  # fmt: skip
            results.append(train_and_test(search, {}, seed, args.out, ROOT / "runs" / "sb3_gt", targets="validation"))
            print(row(results[-1]), flush=True)
    with recorded("sb3_gt", args.record):
        print(f"GT actor, iiwa, tracking, PyBullet, {args.minutes:g} training minutes each, 10 validation episodes")
        print("| learner | seed | steps | tracked | success | RMSE mm | max dev mm |")
        print("|---|---|---|---|---|---|---|")
        for r in results:
            print(row(r))
        for name in LEARNERS:
            rm = [r["final"]["summary"]["rmse"]["mean"] * 1000 for r in results if r["learner"] == name]
            print(f"| {name}: mean over seeds | | | | | {np.mean(rm):.1f} | |")
        dls = results[0]["dls_final"]["summary"]
        print(f"| DLS | | | {dls['tracked']['mean']:.2f} | {dls['success']['mean']:.2f} | "
              f"{dls['rmse']['mean'] * 1000:.1f} | {dls['max_deviation']['mean'] * 1000:.1f} |")
    (args.out / "summary.json").write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
