"""Mutation testing of the modules that hold the maths (issue 32), with mutmut.

    .venv/bin/pip install -e ".[mutation]"
    .venv/bin/python benchmarks/mutation.py [--rev REV] [--children 2] [--out results/mutation/NAME.json]

Copies the source (the working tree's tracked and untracked-not-ignored files, or ``git archive
REV`` with ``--rev``, to measure an older test suite) into a scratch directory, runs ``mutmut run``
there over ``MODULES`` with the fast unit-test files ``TESTS`` (mutmut runs, for each mutant,
only the selected tests that execute the mutated function, fastest first, and stops at the first
failure), and prints one row per module: mutants, killed, survived, no test reaches it, and the
score killed / (mutants − equivalent). ``EQUIVALENT`` (benchmarks/mutation_equivalent.toml) names
the survivors judged equivalent — no test can tell them from the original — each with its reason;
they are listed, not hidden. ``--out`` writes every mutant's status as JSON (the raw result
behind the RESULTS.md table). Long: ~1 hour for all modules on 2 cores; mutmut shows progress.

The end-to-end tests (training runs, Ray studies, CLIs) are left out of ``TESTS`` on purpose: a
surviving mutant runs every selected test that reaches its function, and a 2-minute study per
mutant would make the run take days. What they alone would kill counts here as a survivor.
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULES = [
    "structprior/prior.py",  # §2 the prior's matrices
    "envs/task.py",  # §6 reference, observation
    "envs/reward.py",  # §6 reward, episode end
    "envs/targets.py",  # §6 target sampling
    "envs/metrics.py",  # §7 metrics
    "envs/kinematic_env.py",  # §6 the differentiable twin
    "agents/td3.py",  # §5 TD3
    "agents/shac.py",  # §9 SHAC
    "agents/value.py",  # §9 SHAC's critic and observation statistics
    "agents/config.py",  # every TD3/SHAC/net setting's checks
    "agents/attention.py",  # §4 biased attention
    "tools/aggregate.py",  # §10 rliable aggregates
    "agents/checkpoint.py",  # checkpoint digest and refusals
]
# fast unit tests (seconds each); a file missing at --rev is left out
TESTS = [
    "tests/test_prior.py", "tests/test_metrics.py", "tests/test_kinematic_env.py", "tests/test_tracking_task.py",
    "tests/test_env.py", "tests/test_actors.py", "tests/test_td3.py", "tests/test_shac.py",
    "tests/test_run_safety.py", "tests/test_dls.py", "tests/test_pinned_maths.py", "tests/test_properties.py",
    "tests/test_learner_maths.py", "tests/test_aggregate_stats.py", "tests/test_refusals.py",
    "tests/test_shac_details.py", "tests/test_prior_files.py", "tests/test_task_contracts.py",
    "tests/test_twin_contracts.py", "tests/test_aggregate_curves.py",
]  # fmt: skip
# functions that draw, parse a command line or copy files: no equation in them. Their mutants are run
# and shown in the "whole module" rows; the "maths" rows leave them out.
NOT_MATHS = {
    "tools/aggregate.py": ("fig_*", "write_figures", "_plt", "_dump", "_main", "aggregate_study",
                           "_write_csv", "violin_data", "paths_data", "load_study", "_rows", "_json"),
}  # fmt: skip
EQUIVALENT = ROOT / "benchmarks" / "mutation_equivalent.toml"
NAME = re.compile(r"^\s*(?P<name>\S+): (?P<status>.+?)\s*$")


def copy_source(dst: Path, rev: str | None) -> None:
    if rev:
        archive = subprocess.run(["git", "archive", rev], cwd=ROOT, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dst)], input=archive, check=True)
        return
    files = (
        subprocess.run(
            ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=ROOT, check=True, capture_output=True
        )
        .stdout.decode()
        .split("\0")
    )
    for f in filter(None, files):
        src = ROOT / f
        if src.is_file():
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / f)


def configure(dst: Path, modules: list[str]) -> list[str]:
    """Append the [tool.mutmut] table to the copy's pyproject.toml; returns the test files used."""
    tests = [t for t in TESTS if (dst / t).is_file()]
    packages = ["structprior/", "envs/", "agents/", "tools/", "robots/"]
    table = (
        "\n[tool.mutmut]\n"
        f"source_paths = {json.dumps(packages)}\n"
        f"only_mutate = {json.dumps(modules)}\n"
        f"pytest_add_cli_args_test_selection = {json.dumps(tests)}\n"
        # torch.compile cannot trace mutmut's trampolines (fullgraph): the compile-parity tests are left out
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-k", "not compile"]\n'
    )
    with open(dst / "pyproject.toml", "a") as f:
        f.write(table)
    return tests


def module_of(mutant: str) -> str:
    """'agents.td3.xǁTD3ǁupdate__mutmut_3' → 'agents/td3.py'."""
    return mutant.split(".x", 1)[0].replace(".", "/") + ".py"


def function_of(mutant: str) -> str:
    """'agents.td3.xǁTD3ǁupdate__mutmut_3' → 'TD3.update'; 'tools.aggregate.x_iqm__mutmut_1' → 'iqm'."""
    tail = re.sub(r"__mutmut_\d+$", "", mutant.split(".x", 1)[1])
    return tail[1:].replace("ǁ", ".") if tail.startswith("ǁ") else tail[1:]


def in_maths(mutant: str) -> bool:
    return not any(fnmatch.fnmatch(function_of(mutant), pat) for pat in NOT_MATHS.get(module_of(mutant), ()))


def load_equivalent() -> dict[str, str]:
    if not EQUIVALENT.is_file():
        return {}
    doc = tomllib.loads(EQUIVALENT.read_text())
    return {k: str(v) for k, v in doc.get("equivalent", {}).items()}


def table(statuses: dict[str, str], equivalent: dict[str, str]) -> tuple[str, dict]:
    """One row per module (its whole file, and its maths functions where they differ) and a total."""
    groups = defaultdict(Counter)
    for name, st in statuses.items():
        if st == "not checked":  # a run stopped before it reached this mutant: not in the score
            continue
        keys = [module_of(name)] + ([f"{module_of(name)} (maths)"] if module_of(name) in NOT_MATHS else [])
        keys += ["all"] + (["all (maths)"] if in_maths(name) else [])
        for key in keys:
            if key.endswith("(maths)") and not in_maths(name):
                continue
            groups[key][st] += 1
            groups[key]["equivalent"] += st not in ("killed", "timeout") and name in equivalent
    head = f"{'module':34} {'mutants':>8} {'killed':>7} {'survived':>9} {'no test':>8} {'equiv.':>7} {'score':>7}"
    rows, summary = [head], {}
    order = [k for m in MODULES for k in (m, f"{m} (maths)") if k in groups] + ["all", "all (maths)"]
    for key in order:
        c = groups[key]
        n = sum(v for k, v in c.items() if k != "equivalent")
        killed = c["killed"] + c["timeout"]
        denom = n - c["equivalent"]
        score = killed / denom if denom else float("nan")
        summary[key] = {"mutants": n, "killed": killed, "survived": c["survived"], "no_tests": c["no tests"],
                        "equivalent": c["equivalent"], "score": round(score, 4)}  # fmt: skip
        rows.append(
            f"{key:34} {n:8d} {killed:7d} {c['survived']:9d} {c['no tests']:8d} {c['equivalent']:7d} {score:7.1%}"
        )
    return "\n".join(rows), summary


def merged_table(paths: list[str], out: str | None) -> int:
    docs = [json.loads(Path(p).read_text()) for p in paths]
    statuses: dict[str, str] = {}
    for doc in docs:
        statuses |= {k: v for k, v in doc["statuses"].items() if v != "not checked" or k not in statuses}
    equivalent = load_equivalent()
    text, summary = table(statuses, equivalent)
    revs = [r for d in docs for r in (d["rev"] if isinstance(d["rev"], list) else [d["rev"]])]  # merges nest
    print(f"mutation score ({'; '.join(map(str, revs))})\n{text}")
    if out:
        doc = {"rev": revs, "runs": [{k: d.get(k) for k in ("modules_mutated", "tests", "wall_s")}
               for d in docs], "modules": summary, "statuses": statuses,
               "equivalent": {k: v for k, v in equivalent.items() if k in statuses}}  # fmt: skip
        Path(out).write_text(json.dumps(doc, indent=0, sort_keys=True, ensure_ascii=False) + "\n")
    return 0


def unkilled(paths: list[str], modules: list[str]) -> list[str]:
    """The mutants of earlier runs, in ``modules``, that no test killed and that are not marked equivalent."""
    statuses: dict[str, str] = {}
    for p in paths:  # merged as --table merges: a later "not checked" does not undo an earlier verdict
        doc = json.loads(Path(p).read_text())["statuses"]
        statuses |= {k: v for k, v in doc.items() if v != "not checked" or k not in statuses}
    equivalent = load_equivalent()
    return sorted(n for n, st in statuses.items() if st not in ("killed", "timeout") and n not in equivalent
                  and module_of(n) in modules)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rev", help="measure the tests and code of this git revision (default: the working tree)")
    ap.add_argument("--children", type=int, default=2, help="parallel mutant runs (default 2)")
    ap.add_argument("--out", help="write every mutant's status and the table here (JSON)")
    ap.add_argument("--keep", help="run in this directory and keep it (default: a temporary one)")
    ap.add_argument("--modules", nargs="+", choices=MODULES, default=MODULES, help="mutate only these (default: all)")
    ap.add_argument("--mutants", nargs="+", metavar="NAME", help="run only these mutants (mutmut names, * wildcards)")
    ap.add_argument("--rerun", metavar="JSON", nargs="+",
                    help="run only the mutants these earlier --out files did not kill and do not mark equivalent "
                    "(in --modules): the re-measure after new tests, without the hour of the full run")
    ap.add_argument("--table", metavar="JSON", nargs="+",
                    help="only print the table of earlier runs' --out files (merged in order: a later run's "
                    "verdict on a mutant replaces an earlier one's; with --out, write the merge)")  # fmt: skip
    args = ap.parse_args(argv)
    if args.table:
        return merged_table(args.table, args.out)
    mutmut = Path(sys.executable).with_name("mutmut")
    if not mutmut.is_file():
        print('mutmut is not installed: .venv/bin/pip install -e ".[mutation]"', file=sys.stderr)
        return 2
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="structprior-mutation-"))
    work.mkdir(parents=True, exist_ok=True)
    copy_source(work, args.rev)
    tests = configure(work, args.modules)
    names = list(args.mutants or []) + (unkilled(args.rerun, args.modules) if args.rerun else [])
    if (args.mutants or args.rerun) and not names:
        print("nothing to re-run: every mutant of those runs is killed or marked equivalent", file=sys.stderr)
        return 2
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    t0 = time.time()
    subprocess.run([str(mutmut), "run", "--max-children", str(args.children), *names], cwd=work, env=env, check=True)
    wall = time.time() - t0
    out = subprocess.run([str(mutmut), "results", "--all", "true"], cwd=work, env=env, check=True,
                         capture_output=True, text=True).stdout  # fmt: skip
    statuses = {m["name"]: m["status"] for m in map(NAME.match, out.splitlines()) if m}
    equivalent = load_equivalent()
    text, summary = table(statuses, equivalent)
    rev = args.rev or "working tree"
    print(f"\nmutation score ({rev}; {len(tests)} test files; {wall / 60:.1f} min, {args.children} children)\n{text}")
    survivors = [n for n, s in sorted(statuses.items()) if s not in ("killed", "timeout") and n not in equivalent]
    survivors = [n for n in survivors if in_maths(n)]
    print(f"\n{len(survivors)} survivors in the maths, not marked equivalent (`mutmut show NAME` in {work}):")
    for n in survivors:
        print(f"  {n} ({function_of(n)}): {statuses[n]}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        doc = {"rev": rev, "modules_mutated": args.modules, "tests": tests, "wall_s": round(wall),
               "children": args.children, "modules": summary,
               "statuses": statuses, "equivalent": {k: v for k, v in equivalent.items() if k in statuses}}  # fmt: skip
        Path(args.out).write_text(json.dumps(doc, indent=0, sort_keys=True, ensure_ascii=False) + "\n")
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
