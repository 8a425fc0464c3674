"""Coverage of rliable's 95 % bootstrap CIs at n = 5 seeds, by interval method: how often the CI of
the IQM (and of the mean) of 5 draws contains the population's value, for a normal and a skewed
(lognormal) score distribution. The study's aggregate uses the method this favours (tools.aggregate).

    .venv/bin/python benchmarks/bench_bootstrap_coverage.py [--methods percentile bca basic]
        [--trials 200] [--reps 500] [--record]
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import scipy.stats
from results import recorded


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--methods", nargs="+", default=["percentile", "bca", "basic"])
    ap.add_argument("--trials", type=int, default=200, help="draws of 5 per cell (coverage's SE ≈ 0.015 at 200)")
    ap.add_argument("--reps", type=int, default=500, help="bootstrap resamples per CI")
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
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


if __name__ == "__main__":
    main()
