"""A headline of RESULTS.md from a named study config: run the study (``study``, on Ray), copy it
without checkpoints to results/NAME/ and write its tables into RESULTS.md block NAME.

    .venv/bin/python benchmarks/study_headline.py benchmarks/studies/NAME.toml [--workers 2] [--runs runs]
    .venv/bin/python benchmarks/study_headline.py benchmarks/studies/NAME.toml --aggregate-only

``--aggregate-only`` rebuilds the aggregate, its tables and the RESULTS block from the committed raw
files in results/NAME/ alone (no training): every figure of the block is regenerable from the
repository. tests/test_headlines.py checks that each block matches its files.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from results import record

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("config", type=Path, help="benchmarks/studies/NAME.toml")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--runs", type=Path, default=ROOT / "runs", help="where the study's run folders go")
    ap.add_argument("--aggregate-only", action="store_true", help="rebuild from results/NAME only")
    args = ap.parse_args()
    args.config = args.config.resolve()
    name = args.config.stem
    results = ROOT / "results" / name
    study = [sys.executable, "-m", "tools.study"]
    if args.aggregate_only:
        cmd = [*study, str(results), "--aggregate-only"]
    else:
        cmd = [*study, str(args.runs / name), "--config", str(args.config), "--workers", str(args.workers),
               "--results", str(results)]  # fmt: skip
    print("$ " + " ".join(cmd[2:]), flush=True)
    if subprocess.call(cmd, cwd=ROOT) != 0:
        return 1
    tables = (results / "aggregate" / "tables.md").read_text().rstrip("\n")
    config = args.config.relative_to(ROOT)
    record(name, tables, f".venv/bin/python benchmarks/study_headline.py {config}; raw files: results/{name}/")
    print(f"recorded block '{name}' in RESULTS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
