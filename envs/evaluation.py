"""Run any policy on a robot's fixed held-out targets and summarise method §7 metrics (mean ± std).

A policy is anything that satisfies :class:`Policy` — ``act(obs) → action`` — or a bare callable;
``reset(obs)`` (or ``reset(obs, info)``, which also gets the reset's ``info``, e.g. ``p_ref`` = the
reference's start p_0), when present, is called at each episode start.

Targets come in three disjoint sets (issue 26), named once in :data:`TARGET_SETS`: *training*
draws (a run's first reset is seeded 2³² + a hash of the run seed, later resets continue that
stream), the *validation* set every choice is made on (episode i: ``reset(seed=1_000_000 + i)``;
what ``train`` evaluates on, and ``evaluate``'s default), and the *test* set kept for reporting a
result (``reset(seed=2_000_000 + i)``; ``evaluate --targets test``, each use logged in
results/test_log.jsonl). Each set holds up to :data:`TARGET_SET_SIZE` episodes.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Iterable
from typing import Protocol, runtime_checkable

import numpy as np

from envs.metrics import EpisodeRecorder
from envs.tracking_env import TrackingEnv

TARGET_SETS = {"validation": 1_000_000, "test": 2_000_000}  # the seed of each set's first episode
TARGET_SET_SIZE = 1_000_000  # episodes per set: the ranges cannot overlap, nor reach training's ≥ 2³²
HELD_OUT_SEED = TARGET_SETS["validation"]  # what training evaluates on


def target_seed0(name: str, episodes: int = 1) -> int:
    """The first reset seed of target set ``name`` (one line for an unknown set or too many episodes)."""
    if name not in TARGET_SETS:
        raise ValueError(f"unknown target set {name!r}; known: {', '.join(TARGET_SETS)}")
    if not 1 <= episodes <= TARGET_SET_SIZE:
        raise ValueError(f"a target set holds 1 to {TARGET_SET_SIZE} episodes, not {episodes}")
    return TARGET_SETS[name]


STABILITY_LEVELS = (0.05, 0.10, 0.15, 0.20, 0.25)


@runtime_checkable
class Policy(Protocol):
    """What evaluation, Rerun logging and the CLIs run: one observation (D,) in, one action (N,) out.

    ``name`` labels tables. Stateful policies (e.g. the DLS controller's episode clock) may also
    define ``reset(obs)``, called with each episode's first observation.
    """

    name: str

    def act(self, obs: np.ndarray) -> np.ndarray: ...


def _act_fn(policy) -> Callable[[np.ndarray], np.ndarray]:
    return policy.act if hasattr(policy, "act") else policy


def _takes_info(reset) -> bool:
    try:
        params = list(inspect.signature(reset).parameters.values())
    except (TypeError, ValueError):
        return False
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    return len(positional) >= 2 or any(p.kind is p.VAR_POSITIONAL for p in params)


def run_episode(
    env: TrackingEnv, policy, seed: int, init_noise_std: float = 0.0, reference_start: str = "start"
) -> EpisodeRecorder:
    """One episode; ``reference_start="home"``: the reference line starts at the unperturbed home
    end-effector position, not at the (perturbed) start — how the stability study runs (method §7)."""
    act = _act_fn(policy)
    rec = EpisodeRecorder(env.layout, env.cfg)
    options = {"init_noise_std": init_noise_std}
    if reference_start != "start":
        options["reference_start"] = reference_start
    obs, info = env.reset(seed=seed, options=options)
    if hasattr(policy, "reset"):
        policy.reset(obs, info) if _takes_info(policy.reset) else policy.reset(obs)
    rec.reset(obs, info)
    done = False
    while not done:
        a = act(obs)
        obs, r, term, trunc, info = env.step(a)
        rec.step(a, obs, r, info)
        done = term or trunc
    return rec


def summarize(rows: Iterable[dict[str, float]]) -> dict[str, dict[str, float]]:
    """{metric: {mean, std}} over episodes; NaN entries (time to success when never) are skipped."""
    rows = list(rows)
    out = {}
    for k in rows[0]:
        v = np.array([r[k] for r in rows], dtype=float)
        v = v[~np.isnan(v)]
        out[k] = {"mean": float(v.mean()) if len(v) else math.nan, "std": float(v.std()) if len(v) else math.nan}
    return out


def run_episodes(
    env: TrackingEnv,
    policy,
    episodes: int = 20,
    init_noise_std: float = 0.0,
    seed0: int = HELD_OUT_SEED,
    reference_start: str = "start",
) -> list[EpisodeRecorder]:
    return [run_episode(env, policy, seed0 + i, init_noise_std, reference_start) for i in range(episodes)]


def evaluate_policy(
    env: TrackingEnv,
    policy,
    episodes: int = 20,
    init_noise_std: float = 0.0,
    seed0: int = HELD_OUT_SEED,
    reference_start: str = "start",
) -> tuple[dict[str, dict[str, float]], list[dict[str, float]]]:
    rows = [r.metrics() for r in run_episodes(env, policy, episodes, init_noise_std, seed0, reference_start)]
    return summarize(rows), rows


def stability_study(
    env: TrackingEnv, policy, episodes: int = 20, levels: Iterable[float] = STABILITY_LEVELS, seed0: int = HELD_OUT_SEED
) -> dict[float, dict[str, dict[str, float]]]:
    """method §7: the same held-out targets at each initial joint perturbation σ_q; the arm starts
    perturbed and the reference line starts at the unperturbed home end-effector position, so the
    policy has an error to recover from (``reference_start="home"``)."""
    return {
        float(s): evaluate_policy(env, policy, episodes, init_noise_std=s, seed0=seed0, reference_start="home")[0]
        for s in levels
    }


def format_table(summaries: dict[str, dict[str, dict[str, float]]]) -> str:
    """Metric rows × policy columns, 'mean ± std'."""
    names = list(summaries)
    metrics = list(next(iter(summaries.values())))
    head = f"{'metric':<20}" + "".join(f"{n:>24}" for n in names)
    lines = [head, "-" * len(head)]
    for m in metrics:
        cells = "".join(f"{summaries[n][m]['mean']:>13.4f} ± {summaries[n][m]['std']:<8.4f}" for n in names)
        lines.append(f"{m:<20}{cells}")
    return "\n".join(lines)
