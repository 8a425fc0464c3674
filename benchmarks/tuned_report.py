"""Tuned learners on the test targets (issue 26, item 3): each search's best settings (OUT/tune.json of
``structprior-tune``), trained again from fresh seeds for the search's own budget of training time, then
evaluated once on the test targets; IQM and 95 % stratified-bootstrap CIs (rliable) per learner.

    .venv/bin/python benchmarks/tuned_report.py results/tuning/td3_twin.json results/tuning/shac_no_value.json \\
        --seeds 100 101 102 103 104 --out results/tuned_iiwa_tracking --record
    .venv/bin/python benchmarks/tuned_report.py --out results/tuned_iiwa_tracking --aggregate-only

Every learner gets the same interval of training time (the search's ``minutes``; evaluations not
counted), so the comparison is at equal training time, as the tuning was; ``--eval-every-s S`` also
evaluates every learner on the same clock (every S training seconds, whatever its step rate), so
curves and "time to 90 % tracked" compare at the same resolution. The seeds must be fresh:
none of them may be a search's own training seed. Per trial, ``OUT/NAME_seedS/`` keeps config.json,
the validation curve (metrics.jsonl) and test_eval.json (the policy's and DLS's episodes on the test
targets); checkpoints stay under ``runs/tuned/``. Each test-target use is logged in results/test_log.jsonl.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from structprior.errors import StructPriorError  # noqa: E402
from structprior.files import atomic_write_text  # noqa: E402
from tools.common import run_cli  # noqa: E402

EPISODES = 10
TRACKED_LEVEL = 0.9  # "time to 90 % tracked" (issue 26)
METRICS = {"rmse": -1, "max_deviation": -1, "tracked": 1, "success": 1}  # sign: +1 higher is better


def load_search(path: Path) -> tuple:
    from tools.tune import Search

    try:
        doc = json.loads(path.read_text())
        search = Search(**doc["search"])
        params = doc["best"]["params"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise StructPriorError(f"{path}: not a tune.json with a best trial ({exc}); run structprior-tune first") from None
    return search, params


def train_and_test(search, params: dict, seed: int, out: Path, runs: Path, targets: str = "test") -> dict:
    """One fresh-seed run of ``params`` for the search's budget, then its episodes on ``targets``
    (the test targets, each use logged; benchmarks that choose nothing may use validation)."""
    import torch

    import robots
    from envs import TrackingEnv
    from envs.dls import DLSController
    from envs.evaluation import TARGET_SETS
    from tools.common import log_test_use, set_threads
    from tools.evaluate import load_policy
    from tools.study_eval import episodes_of
    from tools.trainer import build_trainer

    set_threads(1)
    name = f"{search.name}_seed{seed}"
    run_dir, keep = runs / name, out / name
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    if search.sb3:
        from envs import TASKS
        from tools.sb3_learner import SB3Policy, train_sb3

        atomic_write_text(run_dir / "config.json", json.dumps({"search": dataclasses.asdict(search), "params": params,
                                                              "seed": seed}, indent=1))
        model = train_sb3(search.algo, search.set | params, search.robot, search.task, seed, search.minutes,
                          search.eval_every, search.eval_episodes, run_dir, eval_every_s=search.eval_every_s)
        policy, step, spec, task = SB3Policy(model), int(model.num_timesteps), robots.resolve(search.robot), TASKS[search.task]
    else:
        cfg = dataclasses.replace(search, seed=seed).config(params)
        atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict(), indent=1))
        trainer = build_trainer(cfg, run_dir, [])
        trainer.time_limit_s = 60 * search.minutes
        try:
            trainer.train()
        finally:
            trainer.close()
        policy, cfg, ck = load_policy(str(run_dir))
        step, spec, task = ck["step"], robots.RobotSpec.from_dict(cfg.robot_spec), cfg.task
    if targets == "test":
        log_test_use(["tuned_report", search.name, str(seed)], targets="test", robot=search.robot, learner=search.name)
    env = TrackingEnv(spec, task)
    try:
        with torch.no_grad():
            seed0 = TARGET_SETS[targets]
            result = {"learner": search.name, "seed": seed, "step": step, "targets": targets, "params": params,
                      "final": episodes_of(env, policy, EPISODES, 0.0, "start", 0, seed0),
                      "dls_final": episodes_of(env, DLSController.for_env(env), EPISODES, 0.0, "start", 0, seed0)}
    finally:
        env.close()
    keep.mkdir(parents=True, exist_ok=True)
    for f in ("config.json", "metrics.jsonl"):
        shutil.copy(run_dir / f, keep / f)
    atomic_write_text(keep / f"{targets}_eval.json", json.dumps(result, indent=1))  # test_eval.json: a report
    return result


def search_table(out: Path) -> str:
    """Each search of OUT/searches/: its budget, how many trials ASHA stopped early, the best settings and
    the best trial's last validation evaluation."""
    lines = ["| learner | trials × min | stopped early | best settings | best: val. RMSE mm | val. tracked | steps |",
             "|---|---|---|---|---|---|---|"]
    for f in sorted((out / "searches").glob("*.json")):
        doc = json.loads(f.read_text())
        s, best = doc["search"], doc["best"]
        budget = 60 * s["minutes"] * 0.99  # a trial that trained its whole budget reached it (to the second)
        early = sum(1 for t in doc["trials"] if (t.get("reports") or [{}])[-1].get("train_s", 0) < budget)
        params = ", ".join(f"{k.split('.', 1)[1]} {_short(v)}" for k, v in best["params"].items())
        fin = best["final"]
        lines.append(f"| {s['name']} | {s['trials']} × {s['minutes']:g} | {early} | {params} | {fin['rmse'] * 1000:.1f} "
                     f"| {fin.get('tracked', float('nan')):.2f} | {fin['step']} |")
    return "\n".join(lines)


def _short(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def aggregate(out: Path, reps: int = 2000) -> str:
    """The searches' table and every learner's final test metrics (IQM [95 % CI] over seeds), from OUT's raw
    files."""
    from tools.aggregate import estimate, improvement

    rows: dict[str, list[dict]] = {}
    for f in sorted(out.glob("*/test_eval.json")):
        r = json.loads(f.read_text())
        rows.setdefault(r["learner"], []).append(r)
    if not rows:
        raise StructPriorError(f"{out}: no */test_eval.json; train the learners first")
    per = {k: {m: [x["final"]["summary"][m]["mean"] for x in v] for m in METRICS} for k, v in rows.items()}
    dls = {m: [x["dls_final"]["summary"][m]["mean"] for v in rows.values() for x in v] for m in METRICS}
    lines = ["| learner | seeds | steps reached | tracked | success | RMSE mm | max dev mm |", "|---|---|---|---|---|---|---|"]
    stats = {}
    for name, v in [*per.items(), ("DLS", dls)]:
        est = {m: estimate(v[m], f"tuned/{name}/{m}", reps) for m in METRICS}
        stats[name] = est
        steps = "–" if name == "DLS" else f"{int(np.median([x['step'] for x in rows[name]]))} (median)"
        cell = {m: _cell(est[m], 1000 if m in ("rmse", "max_deviation") else 1) for m in METRICS}
        n = len(v["rmse"])
        lines.append(f"| {name} | {n} | {steps} | {cell['tracked']} | {cell['success']} | {cell['rmse']} "
                     f"| {cell['max_deviation']} |")
    best = min(per, key=lambda k: stats[k]["rmse"]["iqm"])  # the lowest test RMSE (IQM) against each other
    stats["improvement"] = {}
    for other in (k for k in per if k != best):
        p = improvement(np.array(per[best]["rmse"]), np.array(per[other]["rmse"]), -1, f"tuned/{best}>{other}", reps)
        lines.append(f"\nP({best} RMSE < {other} RMSE) = {p['p']:.2f} [{p['ci'][0]:.2f}, {p['ci'][1]:.2f}]")
        stats["improvement"][f"{best}<{other} rmse"] = p
    lines += ["", *time_table(out, rows, stats, reps)]
    atomic_write_text(out / "aggregate.json", json.dumps(stats, indent=1))
    table = "\n".join(lines)
    if (out / "searches").is_dir():
        table = "Searches (validation targets):\n\n" + search_table(out) + "\n\nTest targets, fresh seeds:\n\n" + table
    atomic_write_text(out / "tables.md", table + "\n")
    return table


def time_to_tracked(run: Path, level: float = TRACKED_LEVEL) -> tuple[float, bool]:
    """Training seconds to the first validation evaluation with ``tracked`` ≥ level, and whether it was
    reached; unreached: the last evaluation's training seconds (the budget), a lower bound."""
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    hit = next((r for r in rows if r.get("tracked", 0.0) >= level), None)
    return (float(hit["train_s"]), True) if hit else (float(rows[-1]["train_s"]), False)


def eval_clock(run: Path) -> str:
    """How often a run's validation curve was evaluated: every S training seconds, or every N steps."""
    doc = json.loads((run / "config.json").read_text())
    cfg = doc.get("search", doc)  # an SB3 run keeps its search; ours, its RunConfig
    return f"{cfg['eval_every_s']:g} s" if cfg.get("eval_every_s") else f"{cfg['eval_every']} steps"


def ratio_ci(a: np.ndarray, b: np.ndarray, key: str, reps: int) -> tuple[float, float, float]:
    """IQM(a) / IQM(b) and its 95 % percentile-bootstrap CI, each learner's seeds resampled on their own."""
    from tools.aggregate import iqm

    rng = np.random.default_rng(zlib.crc32(key.encode()))
    r = iqm(rng.choice(a, (reps, len(a))), axis=1) / iqm(rng.choice(b, (reps, len(b))), axis=1)
    lo, hi = np.percentile(r, [2.5, 97.5])
    return float(iqm(a) / iqm(b)), float(lo), float(hi)


def time_table(out: Path, rows: dict, stats: dict, reps: int) -> list[str]:
    """Time to 90 % tracked on the validation curve of each fresh-seed run (training seconds; evaluations
    not counted), IQM [95 % CI] over seeds with unreached runs at their budget, and each learner's
    ratio to the fastest."""
    from tools.aggregate import estimate

    times = {}
    for name, v in rows.items():
        runs = [out / f"{name}_seed{x['seed']}" for x in v]
        if not all((r / "metrics.jsonl").is_file() for r in runs):
            continue  # a learner without its validation curves has no time to report
        got = [time_to_tracked(r) for r in runs]
        times[name] = (np.array([t for t, _ in got]), sum(ok for _, ok in got))
    if not times:
        return []
    lines = [f"Time to {TRACKED_LEVEL:.0%} tracked (validation curve, training seconds; a run that never got "
             "there counts at its budget, so those IQMs are lower bounds):", "",
             "| learner | evaluated every | reached | time s, IQM [95 % CI] | ratio to the fastest [95 % CI] |",
             "|---|---|---|---|---|"]
    est = {k: estimate(list(t), f"tuned/{k}/time90", reps) for k, (t, _) in times.items()}
    fastest = min(times, key=lambda k: est[k]["iqm"])
    for name, (t, ok) in times.items():
        e = est[name]
        r = ratio_ci(t, times[fastest][0], f"tuned/{name}/{fastest}/time90", reps)
        low = "" if ok == len(t) else "≥ "
        ratio = "1 (the fastest)" if name == fastest else f"{low}{r[0]:.2f} [{r[1]:.2f}, {r[2]:.2f}]"
        clock = " / ".join(sorted({eval_clock(out / f"{name}_seed{x['seed']}") for x in rows[name]}))
        lines.append(f"| {name} | {clock} | {ok} of {len(t)} | {low}{e['iqm']:.0f} [{e['iqm_ci'][0]:.0f}, {e['iqm_ci'][1]:.0f}] "
                     f"| {ratio} |")
        stats[name]["time_to_90_tracked"] = e | {"reached": ok, "ratio_to_fastest": r}
    return lines


def _cell(e: dict, scale: float) -> str:
    if e["iqm"] is None:
        return "–"
    lo, hi = e["iqm_ci"]
    return f"{e['iqm'] * scale:.2f} [{lo * scale:.2f}, {hi * scale:.2f}]" if scale == 1 else \
        f"{e['iqm'] * scale:.1f} [{lo * scale:.1f}, {hi * scale:.1f}]"


def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tuned_report", description=__doc__.split("\n")[0])
    p.add_argument("tunes", nargs="*", type=Path, metavar="TUNE.json")
    p.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102, 103, 104])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "tuned", help="checkpoints (not committed)")
    p.add_argument("--eval-every-s", type=float, default=None, metavar="S",
                   help="evaluate every learner every S training seconds (default: each search's own schedule)")
    p.add_argument("--aggregate-only", action="store_true")
    p.add_argument("--record", action="store_true", help="write the table into RESULTS.md")
    args = p.parse_args(argv)
    if not args.aggregate_only:
        if not args.tunes:
            raise StructPriorError("name at least one TUNE.json (or --aggregate-only)")
        for path in args.tunes:
            search, params = load_search(path)
            if args.eval_every_s is not None:  # the same interval of training time for every learner (issue 26)
                search = dataclasses.replace(search, eval_every_s=args.eval_every_s).checked()
            if search.seed in args.seeds:
                raise StructPriorError(f"seed {search.seed} trained {path}'s search: report on fresh seeds")
            kept = args.out / "searches" / f"{search.name}.json"  # the search's raw results, beside
            kept.parent.mkdir(parents=True, exist_ok=True)
            if not kept.exists() or not kept.samefile(path):  # a rerun may read the kept copy itself
                shutil.copy(path, kept)
            for seed in args.seeds:
                r = train_and_test(search, params, seed, args.out, args.runs)
                s = r["final"]["summary"]
                print(f"{search.name} seed {seed}: step {r['step']}  tracked {s['tracked']['mean']:.2f}  "
                      f"RMSE {s['rmse']['mean'] * 1000:.1f} mm", flush=True)
    table = aggregate(args.out)
    print(table)
    if args.record:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from results import record

        record("tuned_iiwa_tracking", table)
    return 0


main = run_cli(_main, "tuned_report")

if __name__ == "__main__":
    sys.exit(main())
