"""The reference controllers on both task variants: return, success, RMSE and max deviation on the
held-out targets, per robot. Shows what each reward pays for: the paper's reward ranks the greedy
goal-seeker above the DLS tracker, the tracking reward ranks them the other way.

.venv/bin/python benchmarks/bench_controllers.py [--episodes 20] [--record]
"""

from __future__ import annotations

import argparse

from results import recorded

import robots
from envs import TASKS, TrackingEnv
from envs.dls import DLSController, GreedyController
from envs.evaluation import evaluate_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    with recorded("bench_controllers", args.record):
        print(f"{args.episodes} held-out episodes; mean over episodes")
        print(f"{'robot':<7}{'task':<10}{'controller':<12}{'return':>9}{'success':>9}{'RMSE mm':>9}{'max dev mm':>12}")
        for robot in robots.names():
            for variant in TASKS:
                env = TrackingEnv(robot, TASKS[variant])
                for ctl in (DLSController, GreedyController):
                    s, _ = evaluate_policy(env, ctl.for_env(env), args.episodes)
                    print(
                        f"{robot:<7}{variant:<10}{ctl.name:<12}{s['return']['mean']:>9.1f}{s['success']['mean']:>9.2f}"
                        f"{1000 * s['rmse']['mean']:>9.1f}{1000 * s['max_deviation']['mean']:>12.1f}"
                    )
                env.close()


if __name__ == "__main__":
    main()
