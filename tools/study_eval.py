"""A study trial's final evaluation: what ``tools.aggregate`` needs beyond ``metrics.jsonl``.

    python -m tools.study_eval RUN_DIR --trial NAME [--episodes K] [--paths P] [--threads T]

Loads the run's final actor (``tools.evaluate.load_policy``) and, in PyBullet on the run's task and
one target set (``--targets``: validation, seeds 10⁶ + i, by default; test, 2·10⁶ + i, for a
result's final report), records:

- ``final``: every method §7 metric of each of the K episodes (the same episodes as the trainer's
  last evaluation when K = eval_episodes, so their means are that evaluation's);
- ``stability``: the stability study (method §7; σ_q ∈ STABILITY_LEVELS, the arm starts perturbed,
  the reference line starts at the unperturbed home end-effector position) per episode, for the
  actor and for the DLS reference on the same episodes;
- ``paths``: end-effector path, reference and goal of the first P episodes, unperturbed and at the
  largest σ_q, for the actor and DLS (for the 3-D figures).

Writes ``RUN_DIR/study_eval.json`` atomically (``train`` never writes that name). Deterministic:
the same checkpoint gives the same file.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

import robots
from envs import TrackingEnv
from envs.dls import DLSController
from envs.evaluation import STABILITY_LEVELS, TARGET_SETS, run_episodes, summarize
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text
from tools.common import run_cli
from tools.study_plan import EVAL_NAME, EVAL_SCHEMA, EVAL_VERSION, read_eval  # noqa: F401


def _round(x, digits: int = 6):
    """JSON-safe floats (NaN → None), rounded so files stay small and diff cleanly."""
    if isinstance(x, dict):
        return {k: _round(v, digits) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_round(v, digits) for v in x]
    if isinstance(x, np.ndarray):
        return _round(x.tolist(), digits)
    if isinstance(x, float | np.floating):
        return None if not np.isfinite(x) else round(float(x), digits)
    return x


def _path(rec) -> dict:
    a = rec.arrays()
    return {"p_ee": _round(a["p_ee"], 5), "p_ref": _round(a["p_ref"], 5), "goal": _round(a["goal"], 5)}


def episodes_of(env, policy, k: int, sigma: float, ref: str, paths: int, seed0: int) -> dict:
    recs = run_episodes(env, policy, k, init_noise_std=sigma, seed0=seed0, reference_start=ref)
    rows = [r.metrics() for r in recs]
    return {"rows": _round(rows), "summary": _round(summarize(rows)), "paths": [_path(r) for r in recs[:paths]]}


def evaluate_trial(run_dir: Path, trial: str, episodes: int | None, paths: int, targets: str = "validation") -> dict:
    from tools.evaluate import load_policy  # torch and the actors: only in the evaluating process

    policy, cfg, ck = load_policy(str(run_dir))
    k = episodes or cfg.eval_episodes
    env = TrackingEnv(robots.RobotSpec.from_dict(cfg.robot_spec), cfg.task)
    dls = DLSController.for_env(env)
    out = {
        "schema": EVAL_SCHEMA,
        "version": EVAL_VERSION,
        "trial": trial,
        "step": ck["step"],
        "robot": cfg.robot_spec["name"],
        "actor": cfg.actor,
        "task": cfg.task.variant,
        "seed": cfg.seed,
        "episodes": k,
        "targets": targets,
        "levels": list(STABILITY_LEVELS),
    }
    seed0 = TARGET_SETS[targets]
    try:
        with torch.no_grad():
            out["final"] = episodes_of(env, policy, k, 0.0, "start", paths, seed0)
            out["dls_final"] = episodes_of(env, dls, k, 0.0, "start", paths, seed0)
            out["stability"] = {str(s): episodes_of(env, policy, k, s, "home", paths, seed0) for s in STABILITY_LEVELS}
            out["dls_stability"] = {str(s): episodes_of(env, dls, k, s, "home", paths, seed0) for s in STABILITY_LEVELS}
    finally:
        env.close()
    # only the largest σ keeps its paths (the 3-D figure's perturbed panel)
    top = str(STABILITY_LEVELS[-1])
    for key in ("stability", "dls_stability"):
        for s, v in out[key].items():
            if s != top:
                v.pop("paths")
    return out


def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="study_eval", description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("--trial", required=True)
    p.add_argument("--episodes", type=int, default=None, help="default: the run's eval_episodes")
    p.add_argument("--paths", type=int, default=3, help="episodes whose paths are kept")
    p.add_argument("--targets", choices=list(TARGET_SETS), default="validation", help="the target set (default validation)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    if args.episodes is not None and not 1 <= args.episodes <= 10_000:
        raise StructPriorError(f"--episodes must be between 1 and 10000, got {args.episodes}")
    torch.set_num_threads(max(1, args.threads))
    out = evaluate_trial(args.run, args.trial, args.episodes, max(0, args.paths), args.targets)
    atomic_write_text(args.run / EVAL_NAME, json.dumps(out, separators=(",", ":")))
    f = out["final"]["summary"]
    print(f"evaluated {args.run}: success {f['success']['mean']:.2f}  RMSE {f['rmse']['mean']:.4f} m")
    return 0


main = run_cli(_main, "study_eval")

if __name__ == "__main__":
    sys.exit(main())
