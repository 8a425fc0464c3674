"""Kinematic similarity of every registered arm (robots.similarity): each arm's set, its nearest arms,
and every pair under twice the near-duplicate threshold, sorted — the data the threshold and the
arm sets (robots.ARM_SETS) were chosen from.

    .venv/bin/python benchmarks/bench_arm_similarity.py [--record]
"""

from __future__ import annotations

import argparse
import itertools

from results import recorded

import robots
from robots.similarity import NEAR_DUPLICATE, describe, distance


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--generated", type=int, default=5, help="arm seeds of recipe C's generated arms to compare")
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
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


if __name__ == "__main__":
    main()
