"""Learning curves of one or more runs: evaluation success, RMSE and return against steps, with the
DLS reference of each run as a dashed line.

    .venv/bin/python -m tools.plot runs/iiwa_gt_quick_seed0 runs/iiwa_mlp_quick_seed0 --out curves.png
    .venv/bin/python -m tools.plot RUN_A RUN_B --x wall     # against training wall-clock (minutes)
"""

from __future__ import annotations

import argparse
import sys
from math import nan
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from agents.runlog import read_json, read_jsonl  # noqa: E402
from structprior.errors import StructPriorError, printable  # noqa: E402
from tools.common import run_cli  # noqa: E402

PANELS = (("success", "success rate"), ("rmse", "tracking RMSE (m)"), ("return", "episode return"))


def load_run(run: Path) -> tuple[str, list[dict], dict]:
    metrics = run / "metrics.jsonl"
    if not metrics.is_file():
        raise StructPriorError(f"{run} has no metrics.jsonl; give run directories made by `train`")
    rows = read_jsonl(metrics, numeric=True)[0]  # torn or edited lines are left out
    cfg, ref = read_json(run / "config.json"), read_json(run / "reference.json")
    if not isinstance(cfg, dict):
        raise StructPriorError(f"{run}: its config.json is missing or not a JSON object; give run directories "
                               "made by `train`")  # fmt: skip
    ref = ref if isinstance(ref, dict) else {}  # no DLS line without a readable reference
    label = f"{cfg.get('actor', '?')} ({cfg.get('sim', 'pybullet')}, seed {cfg.get('seed', '?')})"
    return printable(label, 80), rows, ref


def _main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="plot", description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", default="curves.png")
    ap.add_argument("--x", choices=["steps", "wall"], default="steps", help="x axis: env steps or wall minutes")
    args = ap.parse_args(argv)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    refs = []
    for run in args.runs:
        label, rows, ref = load_run(run)
        if args.x == "wall" and any("wall_s" not in r for r in rows):
            raise StructPriorError(f"{run}/metrics.jsonl has no wall_s column (older run); plot it with --x steps")
        xs = [r["wall_s"] / 60 if args.x == "wall" else r["step"] for r in rows]
        for ax, (key, _) in zip(axes, PANELS):
            ax.plot(xs, [nan if r.get(key) is None else r[key] for r in rows], marker="o", ms=3, label=label)
        refs.append(ref)
    for ax, (key, _) in zip(axes, PANELS):
        for i, ref in enumerate(refs):
            mean = ref.get(key, {}).get("mean") if isinstance(ref.get(key), dict) else None
            if isinstance(mean, int | float):  # runs on one robot share the held-out targets: one DLS line
                ax.axhline(mean, ls="--", lw=1, color="k", label="DLS reference" if i == 0 else None)
    for ax, (_, title) in zip(axes, PANELS):
        ax.set_xlabel("training wall-clock (min)" if args.x == "wall" else "environment steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


main = run_cli(_main, "plot")

if __name__ == "__main__":
    sys.exit(main())
