"""The properties the evidence rests on (issue 26), each a RESULTS.md section:

- ``arms`` (arm_similarity): the kinematic similarity of every registered arm (robots.similarity) —
  each arm's set, its nearest arms, every pair under twice the near-duplicate threshold, and recipe
  C's generated training arms against the validation and test arms: the data the threshold and the
  arm sets (robots.ARM_SETS) were chosen from;
- ``bootstrap`` (bootstrap_coverage): how often rliable's 95 % bootstrap CI of the IQM (and of the
  mean) of n = 5 draws contains the population's value, by interval method, for normal and
  lognormal scores — what the study's aggregate (tools.aggregate) chose its method by.

    .venv/bin/python benchmarks/bench_evidence.py arms [--generated 5] [--record]
    .venv/bin/python benchmarks/bench_evidence.py bootstrap [--methods percentile bca basic] [--trials 200]
        [--reps 500] [--record]
"""

from __future__ import annotations

import argparse
import itertools
import warnings

import numpy as np
import scipy.stats
from results import recorded

import robots
from robots.similarity import NEAR_DUPLICATE, describe, distance


def arms(args) -> None:
    """Each arm's set and nearest arms; every close pair; recipe C's generated arms against the held arms."""
    names = [*robots.names(), *(a for a in robots.EXAMPLE_ARMS if a not in robots.names())]
    d = {n: describe(robots.get(n) if n in robots.names() else robots.example_arm(n)) for n in names}
    with recorded("arm_similarity", args.record):
        print(f"near-duplicate threshold {NEAR_DUPLICATE} (robots.similarity); * = a pair below it\n")
        print(f"{'arm':<17}{'set':<12}{'joints':>6}  nearest three")
        for n in names:
            near = sorted((distance(d[n], d[m]), m) for m in names if m != n)[:3]
            shown = ", ".join(f"{m} {x:.3f}{'*' if x < NEAR_DUPLICATE else ''}" for x, m in near)
            print(f"{n:<17}{robots.arm_set(n) or '—':<12}{d[n].n:>6}  {shown}")
        print(f"\npairs under {2 * NEAR_DUPLICATE:.2f}, closest first")
        for x, a, b in sorted((distance(d[a], d[b]), a, b) for a, b in itertools.combinations(names, 2)):
            if x < 2 * NEAR_DUPLICATE:
                sets = f"{robots.arm_set(a)} / {robots.arm_set(b)}"
                print(f"  {x:.3f}{'*' if x < NEAR_DUPLICATE else ' '} {a:<17}{b:<17}{sets}")
        generated(d, args.generated)


def generated(d: dict, seeds: int) -> None:
    """The generated training arms of recipe C (benchmarks/procedural_recipe.sh) against the
    validation and test arms: a generated arm must not be one of them in disguise either."""
    import tempfile

    from robots.auto import derive_spec
    from robots.procedural import write_random_arms

    held = [*robots.VALIDATION_ARMS, *robots.TEST_ARMS]
    nearest = {n: (float("inf"), "") for n in held}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(seeds):
            for path in write_random_arms(tmp, 12, seed=seed, six_share=0.67, planar_share=1.0, reach=(0.6, 1.6)):
                g = describe(derive_spec(path, ee="tool0"))
                for n in held:
                    nearest[n] = min(nearest[n], (distance(g, d[n]), path.stem))
    print(f"\ngenerated arms of recipe C, arm seeds 0–{seeds - 1} ({12 * seeds} arms): the nearest to each held arm")
    for n, (x, arm) in nearest.items():
        print(f"  {n:<17}{robots.arm_set(n):<12}{x:.3f}{'*' if x < NEAR_DUPLICATE else ' '} {arm}")


def bootstrap(args) -> None:
    """How often rliable's CI of the IQM (and mean) of 5 draws holds the population's value, by method."""
    warnings.filterwarnings("ignore")
    from rliable import library as rly

    def iqm(a):
        return np.array([scipy.stats.trim_mean(a, 0.25, axis=None)])

    def mean(a):
        return np.array([np.mean(a)])

    rng = np.random.default_rng(0)
    dists = {"normal": lambda k: rng.normal(0, 1, k), "lognormal": lambda k: rng.lognormal(0, 1, k)}
    big = {k: f(2_000_000) for k, f in dists.items()}
    truth = {(k, "iqm"): scipy.stats.trim_mean(v, 0.25) for k, v in big.items()}
    truth |= {(k, "mean"): v.mean() for k, v in big.items()}
    with recorded("bootstrap_coverage", args.record):
        print(f"n = 5 draws, {args.trials} draws per cell, {args.reps} resamples, nominal 0.95\n")
        print(f"{'scores':<10}{'of':<6}{'method':<12}{'coverage':>9}{'median width':>14}")
        for dname, f in dists.items():
            for fname, fn in (("iqm", iqm), ("mean", mean)):
                for m in args.methods:
                    hit, width = 0, []
                    np.random.seed(1)  # rliable draws from numpy's global generator
                    for _ in range(args.trials):
                        x = f(5).reshape(-1, 1)
                        _, ci = rly.get_interval_estimates({"x": x}, fn, reps=args.reps, confidence_interval_size=0.95,
                                                           method=m)  # fmt: skip
                        lo, hi = np.asarray(ci["x"]).reshape(-1)
                        hit += lo <= truth[(dname, fname)] <= hi
                        width.append(hi - lo)
                    print(f"{dname:<10}{fname:<6}{m:<12}{hit / args.trials:>9.3f}{np.median(width):>14.3f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    a = sub.add_parser("arms", help="arm similarity and the arm sets")
    a.add_argument("--generated", type=int, default=5, help="arm seeds of recipe C's generated arms to compare")
    b = sub.add_parser("bootstrap", help="coverage of the bootstrap CIs at n = 5")
    b.add_argument("--methods", nargs="+", default=["percentile", "bca", "basic"])
    b.add_argument("--trials", type=int, default=200, help="draws of 5 per cell (coverage's SE ≈ 0.02 at 200)")
    b.add_argument("--reps", type=int, default=500, help="bootstrap resamples per CI")
    for p in (a, b):
        p.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    (arms if args.what == "arms" else bootstrap)(args)


if __name__ == "__main__":
    main()
