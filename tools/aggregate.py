"""Aggregate statistics of a study (method §10): rliable interval estimates, tables and figures.

    python -m tools.aggregate STUDY_DIR [--reps 2000] [--results DIR]     (or: study STUDY_DIR --aggregate-only)

Reads only files: ``study.json`` and, per finished trial, ``metrics.jsonl`` (final held-out metrics
= its last evaluation; learning curves = every evaluation), ``reference.json`` (the DLS controller on
the same held-out targets) and ``study_eval.json`` (stability study, per-episode rows, paths).
Per group (robot × task × algorithm) and actor, over seeds: IQM and mean of each final metric with
95 % stratified-bootstrap percentile CIs (rliable, Agarwal et al. 2021), the probability that GT
improves on each baseline (and on DLS), performance profiles, and the stability study over σ_q.
Writes ``STUDY_DIR/aggregate/``: ``aggregate.json`` (deterministic: the bootstrap is seeded, no
wall-clock in it), ``tables.md``, ``trials.csv`` (per-trial final metrics), and ``figures/*.png``,
each with the data behind it (``figures/*.json`` and ``.csv``). ``--results DIR`` copies these
small files (and study.json, timing.json) to DIR.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import shutil
import sys
import zlib
from pathlib import Path

import numpy as np

from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write_text
from tools.common import check_reps, read_json, read_jsonl, run_cli

SCHEMA = "structprior.study_aggregate"
VERSION = 1
CONFIDENCE = 0.95
# final held-out metrics: name → (label, scale to display units, better: +1 higher, −1 lower, 0 neither)
METRICS = {
    "success": ("success", 1.0, +1),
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
    from tools.study import STUDY_FILE, read_eval, read_study_file, trial_dir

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
        algo = cfg.get("algo", str(name).split("_")[-3] if str(name).count("_") >= 4 else "td3")
        trials.append({
            "name": name, "robot": ev["robot"], "task": ev["task"], "algo": algo, "actor": ev["actor"],
            "seed": ev["seed"], "step": ev["step"], "final": rows[-1], "curve": rows,
            "ref": read_json(run / "reference.json") or {}, "eval": ev,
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


# --- tables -----------------------------------------------------------------------------------------
def _fmt(v, scale=1.0, digits=None) -> str:
    if v is None:
        return "—"
    x = v * scale
    d = digits if digits is not None else (2 if abs(x) < 10 else 1)
    return f"{x:.{d}f}"


def _ci(e: dict, which: str, scale: float) -> str:
    lo, hi = e[f"{which}_ci"]
    return f"{_fmt(e[which], scale)} [{_fmt(lo, scale)}, {_fmt(hi, scale)}]"


def tables(agg: dict) -> str:
    out = []
    for g in agg["groups"]:
        head = f"{g['robot']}, task {g['task']}, {g['algo']}: step {g['step']}, {g['episodes']} held-out episodes"
        cols = ("success", "rmse", "max_deviation", "end_point_error", "return")
        for which in ("iqm", "mean"):
            out.append(f"**{head}: {which.upper() if which == 'iqm' else 'mean'} over seeds [95 % CI]**\n")
            out.append("| actor | seeds | " + " | ".join(METRICS[c][0] for c in cols) + " |")
            out.append("|---|---|" + "---|" * len(cols))
            for a in g["actors"]:
                f = g["final"][a]
                cells = [_ci(f[c], which, METRICS[c][1]) for c in cols]
                out.append(f"| {a} | {len(g['seeds'][a])} | " + " | ".join(cells) + " |")
            out.append("| DLS reference | — | " + " | ".join(_fmt(g["dls"][c], METRICS[c][1]) for c in cols) + " |")
            out.append("")
        poi = g.get("probability_of_improvement")
        if poi:
            others = [b for b in [*g["actors"], "dls"] if b != MAIN and b in next(iter(poi.values()))]
            out.append(f"**{head}: probability that GT improves on X [95 % CI]** (lower RMSE / deviation / "
                       "end-point error, higher return; 0.5 = no difference)\n")  # fmt: skip
            out.append("| metric | " + " | ".join(f"P(GT > {b if b != 'dls' else 'DLS'})" for b in others) + " |")
            out.append("|---|" + "---|" * len(others))
            for m, row in poi.items():
                cells = [f"{row[b]['p']:.2f} [{row[b]['ci'][0]:.2f}, {row[b]['ci'][1]:.2f}]" for b in others]
                out.append(f"| {METRICS[m][0]} | " + " | ".join(cells) + " |")
            out.append("")
        st = g["stability"]
        s_top = len(st["levels"]) - 1
        out.append(f"**{head}: stability study at σ_q = {st['violin_sigma']:.2f} rad, mean over seeds [95 % CI]**\n")
        out.append("| actor | " + " | ".join(v[0] for v in STABILITY.values()) + " |")
        out.append("|---|" + "---|" * len(STABILITY))
        for a in g["actors"]:
            cells = []
            for m, (_, scale, _) in STABILITY.items():
                e = st["actors"][m][a]
                cells.append(f"{_fmt(e['mean'][s_top], scale)} [{_fmt(e['lo'][s_top], scale)}, "
                             f"{_fmt(e['hi'][s_top], scale)}]")  # fmt: skip
            out.append(f"| {a} | " + " | ".join(cells) + " |")
        dls_cells = [_fmt(st["dls"][m][s_top], sc) for m, (_, sc, _) in STABILITY.items()]
        out.append("| DLS reference | " + " | ".join(dls_cells) + " |")
        out.append("")
    if agg["trials"]["missing"]:
        out.append(f"Not finished (left out): {', '.join(agg['trials']['missing'])}\n")
    return "\n".join(out)


def trial_rows(study: dict) -> list[dict]:
    rows = []
    for t in study["trials"]:
        r = {k: t[k] for k in ("name", "robot", "task", "algo", "actor", "seed", "step")}
        r |= {m: _g(t["final"].get(m, math.nan)) for m in METRICS}
        s = t["eval"]["stability"][str(t["eval"]["levels"][-1])]["summary"]
        r |= {f"stab_{m}": _g(_num(s[m]["mean"])) for m in STABILITY}
        rows.append(r)
    return rows


def _write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


# --- figures ----------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _arr(xs, scale=1.0) -> np.ndarray:
    return np.array([np.nan if x is None else x * scale for x in xs], dtype=float)


def fig_curves(g: dict, path: Path) -> list[dict]:
    plt = _plt()
    c = g["curves"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    rows = []
    for ax, m in zip(axes.flat, CURVES):
        label, scale, _ = METRICS[m]
        for a in g["actors"]:
            e = c[m][a]
            ax.plot(c["steps"], _arr(e["iqm"], scale), color=COLORS.get(a), label=a, marker="o", ms=3)
            ax.fill_between(c["steps"], _arr(e["lo"], scale), _arr(e["hi"], scale), color=COLORS.get(a), alpha=0.2)
            rows += [{"metric": m, "actor": a, "step": s, "iqm": e["iqm"][i], "lo": e["lo"][i], "hi": e["hi"][i]}
                     for i, s in enumerate(c["steps"])]  # fmt: skip
        if c["dls"][m] is not None:
            ax.axhline(c["dls"][m] * scale, color="k", ls="--", lw=1, label="DLS")
        ax.set_title(f"held-out {label}")
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    fig.suptitle(f"{g['robot']}, task {g['task']}: IQM over seeds, 95 % CI band")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return rows


def fig_fidelity(g: dict, path: Path) -> list[dict]:
    plt = _plt()
    fig, axes = plt.subplots(1, len(FIDELITY), figsize=(14, 3.2))
    rows = []
    ys = np.arange(len(g["actors"]))
    for ax, m in zip(axes, FIDELITY):
        label, scale, _ = METRICS[m]
        for y, a in zip(ys, g["actors"]):
            e = g["final"][a][m]
            lo, hi = e["iqm_ci"]
            ax.plot([lo * scale, hi * scale], [y, y], color=COLORS.get(a), lw=6, alpha=0.5, solid_capstyle="butt")
            ax.plot(e["iqm"] * scale, y, "|", color="k", ms=14)
            ax.plot(np.array(e["values"], dtype=float) * scale, [y] * len(e["values"]), ".", color="k", ms=4)
            rows.append({"metric": m, "actor": a, "iqm": e["iqm"], "lo": lo, "hi": hi, "mean": e["mean"],
                         "values": e["values"], "dls": g["dls"][m]})  # fmt: skip
        if g["dls"][m] is not None:
            ax.axvline(g["dls"][m] * scale, color="k", ls="--", lw=1, label="DLS")
        ax.set_yticks(ys, g["actors"])
        if METRICS[m][2] < 0:  # errors: one outlier seed would squash the others on a linear axis
            ax.set_xscale("log")
        ax.set_title(label)
        ax.grid(alpha=0.3, axis="x")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{g['robot']}, task {g['task']}: trajectory fidelity, IQM (bar: 95 % CI, dots: seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return rows


def fig_stability(g: dict, path: Path) -> list[dict]:
    plt = _plt()
    st = g["stability"]
    ms = ("negative_dV_ratio", "final_error", "recovery_step", "rmse")
    fig, axes = plt.subplots(1, len(ms), figsize=(15, 3.4))
    rows = []
    for ax, m in zip(axes, ms):
        label, scale, _ = STABILITY[m]
        for a in g["actors"]:
            e = st["actors"][m][a]
            ax.plot(st["levels"], _arr(e["mean"], scale), color=COLORS.get(a), marker="o", ms=3, label=a)
            ax.fill_between(st["levels"], _arr(e["lo"], scale), _arr(e["hi"], scale), color=COLORS.get(a), alpha=0.2)
            rows += [{"metric": m, "actor": a, "sigma": s, "mean": e["mean"][i], "lo": e["lo"][i], "hi": e["hi"][i]}
                     for i, s in enumerate(st["levels"])]  # fmt: skip
        ax.plot(st["levels"], _arr(st["dls"][m], scale), "k--", lw=1, label="DLS")
        rows += [{"metric": m, "actor": "dls", "sigma": s, "mean": st["dls"][m][i]} for i, s in enumerate(st["levels"])]
        ax.set_xlabel("σ_q (rad)")
        ax.set_title(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{g['robot']}, task {g['task']}: stability study (start perturbed off the reference), "
                 "mean over seeds, 95 % CI")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return rows


def violin_data(g: dict, trials: list[dict]) -> dict:
    s = str(g["stability"]["violin_sigma"])
    out = {"sigma": float(s), "metrics": {}}
    for m in ("final_error", "recovery_step", "negative_dV_ratio", "rmse"):
        d = {}
        for a in g["actors"]:
            d[a] = [_g(r[m]) for t in trials if t["actor"] == a for r in t["eval"]["stability"][s]["rows"]]
        d["dls"] = [_g(r[m]) for r in trials[0]["eval"]["dls_stability"][s]["rows"]]
        out["metrics"][m] = d
    return out


def fig_violins(g: dict, data: dict, path: Path) -> None:
    plt = _plt()
    ms = list(data["metrics"])
    fig, axes = plt.subplots(1, len(ms), figsize=(15, 3.6))
    names = [*g["actors"], "dls"]
    for ax, m in zip(axes, ms):
        label, scale, _ = STABILITY[m]
        vals = [np.array([v for v in data["metrics"][m][a] if v is not None], dtype=float) * scale for a in names]
        keep = [i for i, v in enumerate(vals) if len(v)]
        parts = ax.violinplot([vals[i] for i in keep], positions=keep, showmedians=True)
        for body, i in zip(parts["bodies"], keep):
            body.set_facecolor(COLORS.get(names[i], "0.5"))
            body.set_alpha(0.5)
        ax.set_xticks(range(len(names)), [n if n != "dls" else "DLS" for n in names])
        ax.set_title(label)
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(f"{g['robot']}, task {g['task']}: per-episode stability at σ_q = {data['sigma']:.2f} rad "
                 "(all seeds pooled)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def paths_data(g: dict, trials: list[dict]) -> dict:
    """Episode 0 of each actor's median-RMSE seed, unperturbed and at the largest σ, with DLS."""
    top = str(g["stability"]["violin_sigma"])
    out = {"episode": 0, "sigma": float(top), "actors": {}}
    for a in g["actors"]:
        ts = sorted((t for t in trials if t["actor"] == a), key=lambda t: (t["final"]["rmse"], t["seed"]))
        t = ts[(len(ts) - 1) // 2]
        ev = t["eval"]
        if not ev["final"]["paths"]:
            continue
        out["actors"][a] = {
            "seed": t["seed"],
            "unperturbed": ev["final"]["paths"][0],
            "perturbed": ev["stability"][top]["paths"][0],
        }
        out["dls"] = {"unperturbed": ev["dls_final"]["paths"][0], "perturbed": ev["dls_stability"][top]["paths"][0]}
    return out


def fig_paths(g: dict, data: dict, path: Path) -> None:
    plt = _plt()
    actors = list(data["actors"])
    if not actors:
        return
    fig = plt.figure(figsize=(4 * len(actors), 7.5))
    for row, kind in enumerate(("unperturbed", "perturbed")):
        for col, a in enumerate(actors):
            ax = fig.add_subplot(2, len(actors), row * len(actors) + col + 1, projection="3d")
            p = np.array(data["actors"][a][kind]["p_ee"])
            ref = np.array(data["actors"][a][kind]["p_ref"])
            d = np.array(data["dls"][kind]["p_ee"])
            goal = np.array(data["actors"][a][kind]["goal"])
            ax.plot(*ref.T, "k--", lw=1, label="reference")
            ax.plot(*d.T, color="0.5", lw=1.2, label="DLS")
            ax.plot(*p.T, color=COLORS.get(a), lw=1.8, label=a)
            ax.scatter(*p[0], color=COLORS.get(a), s=15)
            ax.scatter(*goal, color="k", marker="*", s=60, label="goal")
            sigma = "σ_q = 0" if kind == "unperturbed" else f"σ_q = {data['sigma']:.2f}"
            ax.set_title(f"{a} (seed {data['actors'][a]['seed']}), {sigma}", fontsize=9)
            ax.set_xlabel("x (m)", fontsize=7)
            ax.set_ylabel("y (m)", fontsize=7)
            ax.set_zlabel("z (m)", fontsize=7)
            ax.tick_params(labelsize=6)
            if col == 0:
                ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{g['robot']}, task {g['task']}: end-effector paths of held-out episode 0 "
                 "(median-RMSE seed of each actor)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def fig_profiles(g: dict, path: Path) -> None:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for ax, m in zip(axes, ("rmse", "return")):
        pr = g["profiles"][m]
        taus = _arr(pr["taus"])
        for a in g["actors"]:
            ax.plot(taus, _arr(pr[a]["profile"]), color=COLORS.get(a), label=a)
            ax.fill_between(taus, _arr(pr[a]["lo"]), _arr(pr[a]["hi"]), color=COLORS.get(a), alpha=0.15)
        if pr["dls"] is not None:
            ax.axvline(pr["dls"], color="k", ls="--", lw=1, label="DLS")
        if METRICS[m][2] < 0:
            ax.set_xscale("log")
        ax.set_xlabel(f"τ: {pr['unit']}")
        ax.set_ylabel("share of runs " + ("≤ τ" if METRICS[m][2] < 0 else "≥ τ"))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{g['robot']}, task {g['task']}: performance profiles (95 % CI bands)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def fig_poi(g: dict, path: Path) -> None:
    poi = g.get("probability_of_improvement")
    if not poi:
        return
    plt = _plt()
    fig, axes = plt.subplots(1, len(poi), figsize=(3.6 * len(poi), 3.0), sharey=True)
    for ax, (m, row) in zip(np.atleast_1d(axes), poi.items()):
        names = list(row)
        for y, b in enumerate(names):
            lo, hi = row[b]["ci"]
            ax.plot([lo, hi], [y, y], color=COLORS.get(b, "0.4"), lw=6, alpha=0.5, solid_capstyle="butt")
            ax.plot(row[b]["p"], y, "|", color="k", ms=14)
        ax.axvline(0.5, color="0.3", lw=0.8, ls=":")
        ax.set_yticks(range(len(names)), [f"GT > {b if b != 'dls' else 'DLS'}" for b in names])
        ax.set_xlim(-0.03, 1.03)  # P = 0 or 1 (e.g. GT > DLS) stays visible
        ax.set_title(METRICS[m][0], fontsize=9)
        ax.grid(alpha=0.3, axis="x")
    fig.suptitle(f"{g['robot']}, task {g['task']}: probability of improvement of GT (95 % CI)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _dump(path: Path, data, compact: bool = False) -> None:
    text = json.dumps(data, separators=(",", ":")) if compact else json.dumps(data, indent=1)
    atomic_write_text(path, text)


def write_figures(agg: dict, study: dict, fig_dir: Path) -> list[str]:
    fig_dir.mkdir(parents=True, exist_ok=True)
    made = []
    for g in agg["groups"]:
        name = f"{g['robot']}_{g['task']}_{g['algo']}"
        sub = [t for t in study["trials"] if (t["robot"], t["task"], t["algo"]) == (g["robot"], g["task"], g["algo"])]
        _write_csv(fig_dir / f"curves_{name}.csv", fig_curves(g, fig_dir / f"curves_{name}.png"))
        _dump(fig_dir / f"curves_{name}.json", g["curves"])
        fid = fig_fidelity(g, fig_dir / f"fidelity_{name}.png")
        _dump(fig_dir / f"fidelity_{name}.json", fid)
        _write_csv(fig_dir / f"fidelity_{name}.csv", [{k: v for k, v in r.items() if k != "values"} for r in fid])
        _write_csv(fig_dir / f"stability_{name}.csv", fig_stability(g, fig_dir / f"stability_{name}.png"))
        _dump(fig_dir / f"stability_{name}.json", g["stability"])
        vd = violin_data(g, sub)
        fig_violins(g, vd, fig_dir / f"stability_violins_{name}.png")
        _dump(fig_dir / f"stability_violins_{name}.json", vd)
        pd = paths_data(g, sub)
        fig_paths(g, pd, fig_dir / f"paths_{name}.png")
        _dump(fig_dir / f"paths_{name}.json", pd, compact=True)
        fig_profiles(g, fig_dir / f"profiles_{name}.png")
        _dump(fig_dir / f"profiles_{name}.json", g["profiles"])
        fig_poi(g, fig_dir / f"poi_{name}.png")
        _dump(fig_dir / f"poi_{name}.json", g.get("probability_of_improvement", {}))
        made.append(name)
    return made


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


def check_results_dir(study_dir: Path, results: Path) -> None:
    """``--results`` is a folder of its own: not the study, nor inside or above it (the copy would
    write over the files it reads), and not a file. Checked before anything is written."""
    res, study = results.resolve(), study_dir.resolve()
    if res == study or study in res.parents or res in study.parents:
        raise StructPriorError(f"--results {results} is the study folder, inside it or above it; "
                               "give a folder of its own (e.g. results/NAME)")  # fmt: skip
    if results.exists() and not results.is_dir():
        raise StructPriorError(f"--results {results} is a file; give a folder")


def copy_results(study_dir: Path, results: Path) -> None:
    """The aggregate's small files, study.json and timing.json, into ``results`` (no checkpoints)."""
    src = study_dir / "aggregate"
    if results.exists() and not results.is_dir():
        raise StructPriorError(f"--results {results} is a file; give a folder")
    (results / "figures").mkdir(parents=True, exist_ok=True)
    for f in sorted(src.rglob("*")):
        if f.is_file():
            dst = results / f.relative_to(src)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dst)
    for name in ("study.json", "timing.json"):
        if (study_dir / name).is_file():
            shutil.copyfile(study_dir / name, results / name)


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
