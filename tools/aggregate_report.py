"""The tables and figures of a study's aggregate (``tools.aggregate``): ``tables.md``, ``trials.csv``
and ``figures/*.png``, each figure with the data behind it (``figures/*.json`` and ``.csv``)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from structprior.files import atomic_write_text
from tools.aggregate import COLORS, CURVES, FIDELITY, MAIN, METRICS, STABILITY, _g, _num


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
        head = (f"{g['robot']}, task {g['task']}, {g['algo']}: step {g['step']}, {g['episodes']} "
                f"{g.get('targets', 'validation')} episodes")
        cols = ("tracked", "success", "rmse", "max_deviation", "end_point_error", "return")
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


def _where(g: dict) -> str:
    """A figure's title head: the group and the target set of its final evaluation."""
    return f"{g['robot']}, task {g['task']}, {g.get('targets', 'validation')} targets"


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
        ax.set_title(f"{label} (validation targets, during training)")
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
    fig.suptitle(f"{_where(g)}: trajectory fidelity, IQM (bar: 95 % CI, dots: seeds)")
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
    fig.suptitle(f"{_where(g)}: stability study (start perturbed off the reference), "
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
    fig.suptitle(f"{_where(g)}: per-episode stability at σ_q = {data['sigma']:.2f} rad "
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
    fig.suptitle(f"{_where(g)}: end-effector paths of episode 0 "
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
    fig.suptitle(f"{_where(g)}: performance profiles (95 % CI bands)")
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
    fig.suptitle(f"{_where(g)}: probability of improvement of GT (95 % CI)")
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


