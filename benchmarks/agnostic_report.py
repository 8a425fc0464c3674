"""One robot-agnostic GT zero-shot under issue 26's rules: policies trained by recipe C
(benchmarks/procedural_recipe.sh: iiwa, Panda, UR5 and 12 generated arms, SHAC's no-value recipe,
400k steps), each evaluated on its training arms and the validation arms (validation targets), then
once on the test arms (test targets, each use logged in results/test_log.jsonl); 20 episodes per arm,
DLS beside, the strict ``tracked`` criterion beside the paper's success.

    bash benchmarks/procedural_recipe.sh C 11 11          # one policy per (arm seed, training seed)
    .venv/bin/python benchmarks/agnostic_report.py runs/procedural/recipe_C_a11_s11/multi ... \\
        --out results/agnostic_zero_shot --record
    .venv/bin/python benchmarks/agnostic_report.py --out results/agnostic_zero_shot --aggregate-only --record

``--passes external`` (after the test pass, alone): the arms of robots.dh, written from published DH
tables and in no set, on test targets — block OUT_external.

Per policy, ``OUT/NAME/`` keeps the run's config.json and the two evaluation.json files
(validation.json, test.json); checkpoints stay under runs/. The table is rebuilt from those files
alone (tests/test_headlines.py checks the RESULTS.md block against them).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import robots  # noqa: E402
from robots.dh import ARMS as DH_ARMS  # noqa: E402
from structprior.errors import StructPriorError  # noqa: E402
from tools.common import run_cli  # noqa: E402

NAME = "agnostic_zero_shot"
EPISODES = 20
SEEN = ("iiwa", "panda", "ur5")  # the registered training arms recipe C trains on
PASSES = {"validation": (*SEEN, *robots.VALIDATION_ARMS), "test": robots.TEST_ARMS}
# arms no set contains, written from published DH tables (robots.dh): one report on test targets, after the
# test pass, on its own (--passes external); evaluated from robots/dh_arms/NAME.urdf
EXTERNAL = {"external": tuple(DH_ARMS)}
DH_DIR = ROOT / "robots" / "dh_arms"
ARMS_OF = {**PASSES, **EXTERNAL}  # each pass's arms by name
TRACKED_ARM = 0.9  # an arm counts as tracked when ≥ 90 % of its episodes are (strict criterion)


def evaluate_run(run: Path, out: Path, episodes: int, passes: tuple[str, ...] = tuple(PASSES),
                 followable: bool = False) -> None:  # fmt: skip
    """The passes of one policy; their evaluation.json files copied to ``out/<run's parent>/``;
    ``followable``: on references the arm can follow (evaluate --followable), whatever the run trained on."""
    dest = out / run.parent.name
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(run / "config.json", dest / "config.json")
    for targets in passes:
        arms = [str(DH_DIR / f"{a}.urdf") for a in EXTERNAL[targets]] if targets in EXTERNAL else PASSES[targets]
        seeds = "test" if targets in EXTERNAL else targets  # fresh targets, logged like the test pass
        cmd = [sys.executable, "-m", "tools.evaluate", str(run), "--episodes", str(episodes), "--targets", seeds,
               "--robot", ",".join(arms), *(["--followable"] if followable else [])]  # fmt: skip
        if subprocess.run(cmd, cwd=ROOT).returncode:  # evaluate has said why, in one line
            raise StructPriorError(f"evaluating {run} on the {targets} arms failed (above); nothing of it was kept")
        shutil.copyfile(run / "evaluation.json", dest / f"{targets}.json")


def _cell(m: dict) -> str:
    return f"{m['tracked']['mean']:.2f} / {1000 * m['rmse']['mean']:.0f} / {1000 * m['max_deviation']['mean']:.0f}"


def _metrics(doc: dict, arm: str) -> dict:
    """One arm's metrics of the policy an evaluation.json holds (keyed by its actor: ugt, ugt-task)."""
    return doc["robots"][arm]["metrics"][doc["actor"]]


def table(out: Path, passes: tuple[str, ...] = tuple(PASSES)) -> str:
    """Per arm: tracked / RMSE mm / max deviation mm of each policy and of DLS; tallies per set.
    Policies with every pass of ``passes`` (validation alone: before the final report)."""
    runs = sorted(p for p in out.iterdir() if all((p / f"{t}.json").is_file() for t in passes))
    if not runs:
        raise StructPriorError(f"{out} holds no policy's {' and '.join(passes)}.json; run this script on trained runs first")
    docs = {r.name: {t: json.loads((r / f"{t}.json").read_text()) for t in passes} for r in runs}
    head = ["arm", "set", "joints", *(f"{n}" for n in docs), "DLS"]
    follow = all(d.get("followable", False) for doc in docs.values() for d in doc.values())
    where = ", on lines each arm can follow (task.followable)" if follow else ""
    lines = [f"**Zero-shot, {EPISODES} episodes per arm{where}: tracked / RMSE mm / max deviation mm**", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    tally = {t: {n: [] for n in [*docs, "DLS"]} for t in passes}
    for targets in passes:
        for arm in ARMS_OF[targets]:
            first = docs[runs[0].name][targets]["robots"][arm]
            cells = [_cell(_metrics(docs[n][targets], arm)) for n in docs]
            cells.append(_cell(first["metrics"]["dls"]))
            kind = "train" if arm in SEEN else targets
            lines.append(f"| {arm} | {kind} | {first['joints']} | " + " | ".join(cells) + " |")
            if arm in SEEN:
                continue
            for n in docs:
                tally[targets][n].append(_metrics(docs[n][targets], arm))
            tally[targets]["DLS"].append(first["metrics"]["dls"])
    for targets in passes:
        rows = tally[targets]
        cnt = [f"{sum(m['tracked']['mean'] >= TRACKED_ARM for m in v)} of {len(v)}" for v in rows.values()]
        med = [f"{1000 * float(np.median([m['rmse']['mean'] for m in v])):.0f} mm" for v in rows.values()]
        lines.append(f"| {targets} arms tracked (≥ {TRACKED_ARM:.0%} of episodes) | | | " + " | ".join(cnt) + " |")
        lines.append(f"| {targets} arms, median RMSE | | | " + " | ".join(med) + " |")
        pooled = [f"{float(np.mean([m['tracked']['mean'] for m in v])):.2f}" for v in rows.values()]
        worst = [f"{1000 * max(m['rmse']['mean'] for m in v):.0f} mm" for v in rows.values()]
        lines.append(f"| {targets} episodes tracked (all {targets} arms) | | | " + " | ".join(pooled) + " |")
        lines.append(f"| {targets} arms, worst RMSE | | | " + " | ".join(worst) + " |")
    return "\n".join(lines) + "\n"


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="agnostic_report", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*", type=Path, help="run directories of recipe-C policies (…/multi)")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / NAME)
    ap.add_argument("--episodes", type=int, default=EPISODES)
    ap.add_argument("--passes", nargs="+", choices=(*PASSES, *EXTERNAL), default=tuple(PASSES),
                    help="which passes to run: validation alone to choose among recipes (the test arms stay "
                         "unseen), test alone for the final report of the chosen one; external alone: the "
                         "arms of robots.dh, on test targets, after that")
    ap.add_argument("--followable", action="store_true", help="evaluate on references the arm can follow "
                    "(evaluate --followable; DLS tracks all of them)")
    ap.add_argument("--aggregate-only", action="store_true", help="rebuild the table from OUT alone")
    ap.add_argument("--record", action="store_true",
                    help="write the table into RESULTS.md's block named as OUT (OUT_validation for --passes validation)")
    args = ap.parse_args(argv)
    passes = tuple(t for t in (*PASSES, *EXTERNAL) if t in args.passes)
    if any(t in EXTERNAL for t in passes) and len(passes) > 1:
        raise StructPriorError("--passes external is a report of its own; run it alone")
    if not args.aggregate_only:
        if not args.runs:
            raise StructPriorError("give the run directories to evaluate, or --aggregate-only")
        for run in args.runs:
            evaluate_run(run.resolve(), args.out, args.episodes, passes, args.followable)
    text = table(args.out, passes)
    print(text)
    both = passes == tuple(PASSES)
    (args.out / ("table.md" if both else f"{passes[0]}.md")).write_text(text)
    if args.record:  # the block is OUT's name (agnostic_zero_shot, …), with _validation for that pass alone
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from results import record

        block = args.out.name + ("" if both else f"_{passes[0]}")
        record(block, text.rstrip("\n"), command=f"benchmarks/agnostic_report.py; raw files: results/{args.out.name}/")
    return 0


main = run_cli(_main, "agnostic_report")

if __name__ == "__main__":
    sys.exit(main())
