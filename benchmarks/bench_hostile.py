"""Issue 10's hostile-input corpus (tests/hostile), each case in its own process under its time and
memory limits, tallied in the issue's form: clean error, handled, traceback, data loss, leak,
hang / unbounded memory, accepted (bad input taken as good), wrong message.

    .venv/bin/python benchmarks/bench_hostile.py [--jobs 2] [-k SUBSTRING] [--record]

CI runs the same cases in-process (tests/test_hostile.py); this is the table for RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from results import recorded
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from hostile import CLASSES, all_cases  # noqa: E402

OUTCOMES = ("clean error", "handled", "traceback", "data loss", "leak", "hang", "accepted", "wrong message")


def classify(problem: str, code: int, expect: str) -> str:
    """Map a case's verdict (None = held) to one outcome of the issue's form."""
    if problem == "ok":
        return "clean error" if expect == "refused" else "handled"
    p = problem.lower()
    for key, outcome in (("traceback", "traceback"), ("leak", "leak"), ("hang", "hang"), ("memory", "hang"),
                         ("accepted", "accepted")):
        if key in p:
            return outcome
    if any(w in p for w in ("lost", "destroy", "overwr", "corrupt", "changed", "missing", "data")):
        return "data loss"
    return "wrong message"


def run_case(c, env: dict) -> tuple[str, str]:
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (c.limit_mb * 2**20, c.limit_mb * 2**20))

    with tempfile.TemporaryDirectory() as tmp:
        try:
            p = subprocess.run([sys.executable, "-m", "hostile", c.name, tmp], env=env, capture_output=True,
                               text=True, timeout=c.limit_s, preexec_fn=limit)
        except subprocess.TimeoutExpired:
            return "hang", f"no result within {c.limit_s:g} s"
    if p.returncode == 0:
        return classify("ok", 0, c.expect), ""
    last = (p.stdout.strip().splitlines() or [""])[-1]
    if "Traceback" in p.stderr:
        return "traceback", p.stderr.strip().splitlines()[-1][:160]
    if p.returncode < 0 or "MemoryError" in p.stderr:
        return "hang", f"killed (signal {-p.returncode}) or out of memory"
    return classify(last, p.returncode, c.expect), last[:160]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("-k", default="", help="only cases whose name contains this")
    ap.add_argument("--record", action="store_true", help="also write the table into RESULTS.md")
    args = ap.parse_args()
    cases = [c for c in all_cases() if args.k in c.name]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), str(ROOT)]), "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(tqdm(pool.map(lambda c: run_case(c, env), cases), total=len(cases), desc="cases"))
    with recorded("bench_hostile", args.record):
        by_class = {k: Counter() for k in CLASSES}
        for c, (outcome, _) in zip(cases, results):
            by_class[c.klass][outcome] += 1
        print(f"\n{len(cases)} hostile cases, each in its own process, {time.perf_counter() - t0:.0f} s\n")
        print("| class | cases | " + " | ".join(OUTCOMES) + " |")
        print("|---" * (len(OUTCOMES) + 2) + "|")
        total = Counter()
        for k, name in CLASSES.items():
            n = sum(by_class[k].values())
            total += by_class[k]
            print(f"| {k} {name} | {n} | " + " | ".join(str(by_class[k][o]) for o in OUTCOMES) + " |")
        print(f"| all | {len(cases)} | " + " | ".join(str(total[o]) for o in OUTCOMES) + " |")
        bad = [(c.name, o, why) for c, (o, why) in zip(cases, results) if o not in ("clean error", "handled")]
        if bad:
            print("\nnot holding:")
            for name, o, why in bad:
                print(f"- {name}: {o}: {why}")


if __name__ == "__main__":
    main()
