"""Aggregate statistics of a study (method §10): rliable interval estimates, tables and figures.

    python -m tools.aggregate STUDY_DIR [--reps 2000] [--results DIR]     (or: study STUDY_DIR --aggregate-only)

Reads only files: ``study.json`` and, per finished trial, ``metrics.jsonl`` (final metrics
= its last evaluation on the validation targets; learning curves = every evaluation),
``reference.json`` (the DLS controller on the same targets); with ``--targets test`` the finals and
DLS come from ``study_eval.json``, the final evaluation on the test targets and ``study_eval.json`` (stability study, per-episode rows, paths).
Per group (robot × task × algorithm) and actor, over seeds: IQM and mean of each final metric with
95 % stratified-bootstrap percentile CIs (rliable, Agarwal et al. 2021; at n = 5 seeds every
interval method undercovers, and the percentile one covers the IQM best — 0.88–0.91, RESULTS.md
bootstrap_coverage — so it stays, and more seeds are the remedy), the probability that GT
improves on each baseline (and on DLS), performance profiles, and the stability study over σ_q.
Writes ``STUDY_DIR/aggregate/``: ``aggregate.json`` (deterministic: the bootstrap is seeded, no
wall-clock in it), ``tables.md``, ``trials.csv`` (per-trial final metrics), and ``figures/*.png``,
each with the data behind it (``figures/*.json`` and ``.csv``). ``--results DIR`` copies the study
without checkpoints to DIR (``tools.study_results.copy_results``), from which ``--aggregate-only`` rebuilds all of it.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import zlib
from pathlib import Path

import numpy as np

from agents.runlog import read_json, read_jsonl
from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write_text
from tools.common import check_reps, run_cli
from tools.study_results import check_results_dir, copy_results

SCHEMA = "structprior.study_aggregate"
VERSION = 1
CONFIDENCE = 0.95
# final held-out metrics: name → (label, scale to display units, better: +1 higher, −1 lower, 0 neither)
METRICS = {
    "success": ("success", 1.0, +1),
    "tracked": ("tracked", 1.0, +1),  # the strict criterion (envs.metrics): max error ≤ 2 cm, end ≤ 1 cm
    "rmse": ("RMSE (mm)", 1000.0, -1),
    "max_deviation": ("max deviation (mm)", 1000.0, -1),
    "end_point_error": ("end-point error (mm)", 1000.0, -1),
    "path_length": ("path length (mm)", 1000.0, 0),
    "return": ("return", 1.0, +1),
    "time_to_success": ("time to success (steps)", 1.0, -1),
    "min_distance": ("min distance (mm)", 1000.0, -1),
    "action_smoothness": ("action smoothness (rad/s)", 1.0, -1),
}
CURVES = ("return", "success", "time_to_success", "min_distance")
FIDELITY = ("rmse", "max_deviation", "end_point_error", "path_length")
STABILITY = {
    "negative_dV_ratio": ("negative-dV ratio", 1.0, +1),
    "final_error": ("final error (mm)", 1000.0, -1),
    "recovery_step": ("recovery step", 1.0, -1),
    "rmse": ("RMSE (mm)", 1000.0, -1),
    "stability_success": ("stability success", 1.0, +1),
}
POI_METRICS = ("rmse", "max_deviation", "end_point_error", "return")
COLORS = {"mlp": "tab:blue", "gnn": "tab:green", "transformer": "tab:orange", "gt": "tab:red"}
MAIN = "gt"  # the paper's actor: probability of improvement is GT's over each other actor


# --- reading a study --------------------------------------------------------------------------------
def _rows(path: Path) -> list[dict]:
    """metrics.jsonl's evaluation rows; a line that is not one (torn, hand-edited) is left out."""
    try:
        return read_jsonl(path, numeric=True)[0]
    except StructPriorError:  # not a regular file: the trial counts as unfinished
        return []


def load_study(study_dir: Path) -> dict:
    """{"grid", "trials": [{name, robot, task, algo, actor, seed, final, curve, ref, eval}], "missing"}."""
    from tools.study_plan import STUDY_FILE, read_eval, read_study_file, trial_dir

    grid = read_study_file(study_dir)
    doc = read_json(study_dir / STUDY_FILE)
    if grid is None or not isinstance(doc, dict) or not isinstance(doc.get("trials"), list):
        raise StructPriorError(f"{study_dir} holds no study ({STUDY_FILE}); run `study {study_dir} ...` first")
    trials, missing = [], []
    for name in doc["trials"]:
        run = trial_dir(study_dir, name)
        ev, cfg = read_eval(run), read_json(run / "config.json")
        rows = _rows(run / "metrics.jsonl")
        if ev is None or ev.get("trial") != name or not rows or rows[-1]["step"] != ev.get("step") or cfg is None:
            missing.append(name)
            continue
        kinds = {"robot": str, "task": str, "actor": str, "seed": int, "step": int}
        if not isinstance(cfg, dict) or not all(type(ev.get(k)) is t for k, t in kinds.items()):
            missing.append(name)  # a hand-edited study_eval.json: made again when the study runs
            continue
        if ev.get("targets", "validation") != grid.targets:
            missing.append(name)  # evaluated on the other target set: evaluated again when the study runs
            continue
        algo = cfg.get("algo", str(name).split("_")[-3] if str(name).count("_") >= 4 else "td3")
        final, ref = rows[-1], read_json(run / "reference.json") or {}  # training's last (validation) evaluation
        if grid.targets == "test":  # the report is on the test targets: the final evaluation's, DLS on the same
            final = {k: v["mean"] for k, v in ev["final"]["summary"].items()}
            ref = ev["dls_final"]["summary"]
        trials.append({
            "name": name, "robot": ev["robot"], "task": ev["task"], "algo": algo, "actor": ev["actor"],
            "seed": ev["seed"], "step": ev["step"], "final": final, "curve": rows, "ref": ref, "eval": ev,
        })  # fmt: skip
    return {"grid": grid, "trials": trials, "missing": missing}


# --- statistics (rliable) ---------------------------------------------------------------------------
@contextlib.contextmanager
def seeded(key: str):
    """rliable's bootstrap draws from numpy's global generator: seed it per estimate (from the
    estimate's name, so results do not depend on what else was computed), restore it after."""
    state = np.random.get_state()
    np.random.seed(zlib.crc32(key.encode()) & 0x7FFFFFFF)
    try:
        yield
    finally:
        np.random.set_state(state)


def _g(x) -> float | None:
    """A number for JSON at 6 significant digits; None for a missing or non-finite one."""
    if x is None:
        return None
    x = float(x)
    return None if not math.isfinite(x) else float(f"{x:.6g}")


def iqm(x: np.ndarray, axis=None):
    import scipy.stats

    return scipy.stats.trim_mean(x, proportiontocut=0.25, axis=axis)


def interval(scores: np.ndarray, func, key: str, reps: int) -> tuple[np.ndarray, np.ndarray]:
    """Point estimate and 95 % CI (2 × k) of ``func`` over runs (rows) of ``scores`` (runs × tasks),
    by rliable's stratified bootstrap (percentile)."""
    from rliable import library as rly

    with seeded(key):
        point, ci = rly.get_interval_estimates(
            {"x": scores}, func, reps=reps, confidence_interval_size=CONFIDENCE, method="percentile"
        )
    return np.atleast_1d(point["x"]), np.asarray(ci["x"]).reshape(2, -1)


def estimate(values: list[float], key: str, reps: int) -> dict:
    """IQM and mean of per-run values (NaN runs left out) with their CIs."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    out = {"n": int(len(v)), "values": [_g(x) for x in values]}
    if len(v) == 0:
        return out | {"iqm": None, "iqm_ci": [None, None], "mean": None, "mean_ci": [None, None]}
    s = v.reshape(-1, 1)
    for name, fn in (("iqm", lambda a: np.array([iqm(a)])), ("mean", lambda a: np.array([np.mean(a)]))):
        p, ci = interval(s, fn, f"{key}/{name}", reps)
        out[name], out[f"{name}_ci"] = _g(p[0]), [_g(ci[0, 0]), _g(ci[1, 0])]
    return out


def curve_estimate(mat: np.ndarray, key: str, reps: int) -> dict:
    """Per-column IQM with CI of a runs × steps matrix (NaN cells left out column by column)."""
    k = mat.shape[1]
    mid, lo, hi = np.full(k, np.nan), np.full(k, np.nan), np.full(k, np.nan)
    if not np.isnan(mat).any():
        p, ci = interval(mat[:, None, :], lambda a: iqm(a[:, 0, :], axis=0), key, reps)
        mid, lo, hi = p, ci[0], ci[1]
    else:
        for j in range(k):
            col = mat[:, j][~np.isnan(mat[:, j])]
            if len(col):
                p, ci = interval(col.reshape(-1, 1), lambda a: np.array([iqm(a)]), f"{key}/{j}", reps)
                mid[j], lo[j], hi[j] = p[0], ci[0, 0], ci[1, 0]
    return {"iqm": [_g(x) for x in mid], "lo": [_g(x) for x in lo], "hi": [_g(x) for x in hi]}


def mean_curve(mat: np.ndarray, key: str, reps: int) -> dict:
    """Per-column mean with CI of a runs × levels matrix (the stability study over σ)."""
    p, ci = interval(mat[:, None, :], lambda a: np.mean(a[:, 0, :], axis=0), key, reps)
    return {"mean": [_g(x) for x in p], "lo": [_g(x) for x in ci[0]], "hi": [_g(x) for x in ci[1]]}


def improvement(x: np.ndarray, y: np.ndarray, sign: int, key: str, reps: int) -> dict:
    """P(X > Y) (rliable's probability of improvement; for a lower-is-better metric, of X below Y)."""
    from rliable import library as rly
    from rliable import metrics

    sx, sy = (sign * x).reshape(-1, 1), (sign * y).reshape(-1, 1)
    with seeded(key):
        point, ci = rly.get_interval_estimates(
            {"x": [sx, sy]}, metrics.probability_of_improvement, reps=reps, confidence_interval_size=CONFIDENCE
        )
    c = np.asarray(ci["x"]).reshape(-1)
    return {"p": _g(point["x"]), "ci": [_g(c[0]), _g(c[1])], "n": [int(len(x)), int(len(y))]}


def profile(values: np.ndarray, taus: np.ndarray, sign: int, key: str, reps: int) -> dict:
    """Performance profile: the share of runs at least as good as τ (score ≥ τ, or ≤ τ when lower
    is better), with CI bands (rliable.create_performance_profile)."""
    from rliable import library as rly

    def fn(scores, tau_list):
        return np.array([np.mean(scores >= t) if sign > 0 else np.mean(scores <= t) for t in tau_list])

    with seeded(key):
        prof, cis = rly.create_performance_profile(
            {"x": values.reshape(-1, 1)}, taus, custom_profile_func=fn, reps=reps, confidence_interval_size=CONFIDENCE
        )
    return {
        "profile": [_g(v) for v in prof["x"]],
        "lo": [_g(v) for v in cis["x"][0]],
        "hi": [_g(v) for v in cis["x"][1]],
    }


# --- the aggregate ----------------------------------------------------------------------------------
def _ordered(names, order) -> list[str]:
    return [a for a in order if a in names] + sorted(a for a in names if a not in order)


def group_stats(trials: list[dict], actor_order, reps: int) -> dict:
    """Everything one group (robot × task × algorithm) reports, as plain data."""
    key0 = f"{trials[0]['robot']}/{trials[0]['task']}/{trials[0]['algo']}"
    actors = _ordered({t["actor"] for t in trials}, actor_order)
    by = {a: sorted((t for t in trials if t["actor"] == a), key=lambda t: t["seed"]) for a in actors}
    ref = next((t["ref"] for t in trials if t["ref"]), {})
    dls = {m: _g(ref[m]["mean"]) if isinstance(ref.get(m), dict) else None for m in METRICS}
    g = {
        "robot": trials[0]["robot"], "task": trials[0]["task"], "algo": trials[0]["algo"],
        "actors": actors, "episodes": trials[0]["eval"]["episodes"], "step": trials[0]["step"],
        "targets": trials[0]["eval"].get("targets", "validation"),
        "seeds": {a: [t["seed"] for t in by[a]] for a in actors}, "dls": dls, "final": {},
    }  # fmt: skip
    for a in actors:
        g["final"][a] = {m: estimate([t["final"].get(m, math.nan) for t in by[a]], f"{key0}/{a}/{m}", reps)
                         for m in METRICS}  # fmt: skip
    # probability of improvement: GT over each other actor, and over the DLS reference
    if MAIN in actors:
        g["probability_of_improvement"] = {}
        for m in POI_METRICS:
            sign = METRICS[m][2]
            x = np.array([t["final"][m] for t in by[MAIN]], dtype=float)
            row = {}
            for b in [a for a in actors if a != MAIN]:
                y = np.array([t["final"][m] for t in by[b]], dtype=float)
                row[b] = improvement(x, y, sign, f"{key0}/poi/{m}/{b}", reps)
            if dls[m] is not None:
                row["dls"] = improvement(x, np.array([dls[m]]), sign, f"{key0}/poi/{m}/dls", reps)
            g["probability_of_improvement"][m] = row
    # performance profiles of RMSE (mm) and return
    g["profiles"] = {}
    for m in ("rmse", "return"):
        label, scale, sign = METRICS[m]
        allv = np.array([t["final"][m] * scale for t in trials] + ([dls[m] * scale] if dls[m] is not None else []))
        lo, hi = float(np.min(allv)), float(np.max(allv))
        taus = np.geomspace(max(lo * 0.8, 1e-3), hi * 1.25, 60) if sign < 0 else np.linspace(lo - 1, hi + 1, 60)
        prof = {"taus": [_g(x) for x in taus], "unit": label, "dls": _g(dls[m] * scale) if dls[m] is not None else None}
        for a in actors:
            v = np.array([t["final"][m] * scale for t in by[a]])
            prof[a] = profile(v, taus, sign, f"{key0}/profile/{m}/{a}", reps)
        g["profiles"][m] = prof
    # learning curves: held-out metrics at every evaluation, IQM across seeds
    steps = sorted({r["step"] for t in trials for r in t["curve"]})
    g["curves"] = {"steps": steps, "dls": {m: dls[m] for m in CURVES}}
    for m in CURVES:
        g["curves"][m] = {}
        for a in actors:
            mat = np.array([[_cell(t["curve"], s, m) for s in steps] for t in by[a]], dtype=float)
            g["curves"][m][a] = curve_estimate(mat, f"{key0}/curve/{m}/{a}", reps)
    # stability study over σ: per-trial means, mean across seeds with CIs; DLS on the same episodes
    levels = [str(s) for s in trials[0]["eval"]["levels"]]
    st = {"levels": [float(s) for s in levels], "violin_sigma": float(levels[-1]), "dls": {}, "actors": {}}
    ev0 = trials[0]["eval"]
    for m in STABILITY:
        st["dls"][m] = [_g(ev0["dls_stability"][s]["summary"][m]["mean"]) for s in levels]
        st["actors"][m] = {}
        for a in actors:
            mat = np.array([[_num(t["eval"]["stability"][s]["summary"][m]["mean"]) for s in levels] for t in by[a]])
            st["actors"][m][a] = mean_curve(mat, f"{key0}/stability/{m}/{a}", reps)
    g["stability"] = st
    return g


def _num(x) -> float:
    return math.nan if x is None else float(x)


def _cell(rows: list[dict], step: int, m: str) -> float:
    for r in rows:
        if r["step"] == step:
            return _num(r.get(m))
    return math.nan


def aggregate(study: dict, reps: int = 2000) -> dict:
    """The study's aggregate statistics (plain, deterministic data)."""
    grid = study["grid"]
    trials = study["trials"]
    groups = []
    for robot in _ordered({t["robot"] for t in trials}, []):
        for task in _ordered({t["task"] for t in trials}, list(grid.tasks)):
            for algo in _ordered({t["algo"] for t in trials}, list(grid.algos)):
                sub = [t for t in trials if (t["robot"], t["task"], t["algo"]) == (robot, task, algo)]
                if sub:
                    groups.append(group_stats(sub, list(grid.actors), reps))
    return {
        "schema": SCHEMA,
        "version": VERSION,
        "grid": grid.to_dict(),
        "statistics": {
            "estimator": "IQM (25 % trimmed mean) and mean over seeds of each run's held-out mean",
            "interval": f"{int(CONFIDENCE * 100)} % percentile CI, stratified bootstrap over seeds (rliable)",
            "reps": reps,
        },
        "trials": {"finished": [t["name"] for t in trials], "missing": list(study["missing"])},
        "groups": groups,
    }


def aggregate_study(study_dir: str | Path, reps: int = 2000, results: str | Path | None = None,
                    figures: bool = True) -> dict:  # fmt: skip
    """Aggregate the finished trials of ``study_dir`` into ``study_dir/aggregate`` (and ``results``).
    Returns the aggregate with ``table`` (Markdown) and ``out`` (the folder) added."""
    study_dir = Path(study_dir)
    check_reps(reps)
    if results is not None:
        check_results_dir(study_dir, Path(results))
    study = load_study(study_dir)
    if not study["trials"]:
        raise StructPriorError(f"{study_dir}: no trial has finished yet; nothing to aggregate")
    from tools.aggregate_report import _dump, _write_csv, tables, trial_rows, write_figures  # matplotlib: here only

    agg = aggregate(study, reps)
    out = study_dir / "aggregate"
    out.mkdir(parents=True, exist_ok=True)
    _dump(out / "aggregate.json", agg)
    table = tables(agg)
    atomic_write_text(out / "tables.md", table + "\n")
    _write_csv(out / "trials.csv", trial_rows(study))
    if figures:
        write_figures(agg, study, out / "figures")
    if results is not None:
        copy_results(study_dir, Path(results))
    return agg | {"table": table, "out": str(out)}


def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="aggregate", description=__doc__.split("\n")[0])
    p.add_argument("study_dir", type=Path)
    p.add_argument("--reps", type=int, default=2000)
    p.add_argument("--results", type=Path)
    p.add_argument("--no-figures", action="store_true")
    args = p.parse_args(argv)
    check_reps(args.reps)
    if not args.study_dir.is_dir():
        raise StructPriorError(f"{printable(str(args.study_dir), 200)} is not a study directory")
    agg = aggregate_study(args.study_dir, args.reps, args.results, figures=not args.no_figures)
    print(agg["table"])
    print(f"aggregate: {agg['out']}")
    return 0


main = run_cli(_main, "aggregate")

if __name__ == "__main__":
    sys.exit(main())
