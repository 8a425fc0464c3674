"""The task's reward and episode end (method §6), per arm, on numpy arrays and torch tensors alike.

Split from :mod:`envs.task`, which re-exports every name here. To add a reward term: one line in
:data:`REWARD_TERMS` and its weight in :class:`envs.task.TaskConfig`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import torch

if TYPE_CHECKING:  # the config type only annotates: task imports this module, not the reverse
    from envs.task import TaskConfig


def _xp(x):
    """The math namespace of ``x``: torch for tensors, ``math`` for one arm's scalars (numpy's
    scalar ufuncs cost ~1 µs each, which the PyBullet env would pay every step), else numpy."""
    if isinstance(x, torch.Tensor):
        return torch
    return math if np.ndim(x) == 0 else np


def _norm(x):
    if isinstance(x, np.ndarray) and x.ndim == 1:  # one arm: a dot product, not a reduction kernel
        return math.sqrt(float(x.dot(x)))
    return _xp(x).sqrt((x * x).sum(-1))


class StepView(NamedTuple):
    """What the reward terms read, per arm: positions (m), tracking error e and goal distance d (m),
    the applied action and the previous one (rad/s)."""

    p_ee: Any
    p_ref: Any
    goal: Any
    d: Any
    e: Any
    a: Any
    a_prev: Any
    a_max: float


def _smoothness(x: StepView):
    da = x.a - x.a_prev
    return -(da * da).mean(-1) / x.a_max**2


# name → (weight field of TaskConfig, term); a term is computed only when its weight is non-zero
REWARD_TERMS: dict[str, tuple[str, Callable[[StepView, TaskConfig], Any]]] = {
    "r_goal": ("w_goal", lambda x, c: -_xp(x.d).tanh(x.d) + _xp(x.d).exp(-c.goal_exp_scale * x.d)),
    "r_track": ("w_track", lambda x, c: _xp(x.e).exp(-c.track_exp_scale * x.e)),
    "r_track_lin": ("w_track_lin", lambda x, c: -x.e / c.track_lin_scale),
    "r_success": ("w_success", lambda x, c: (x.d < c.success_threshold) * 1.0),
    "r_smooth": ("w_smooth", lambda x, c: _smoothness(x)),
}


def reward(cfg: TaskConfig, p_ee, p_ref, goal, a=None, a_prev=None, a_max: float = 1.0) -> tuple[Any, dict]:
    """r = Σ_k w_k r_k over :data:`REWARD_TERMS` (method §6), per arm, and its terms (+ ``distance``)."""
    x = StepView(p_ee, p_ref, goal, _norm(p_ee - goal), _norm(p_ee - p_ref), a, a_prev, a_max)
    parts, r = {"distance": x.d}, 0.0
    for name, (weight, term) in REWARD_TERMS.items():
        w = getattr(cfg, weight)
        if w:
            parts[name] = term(x, cfg)
            r = r + w * parts[name]
    return r, parts


def episode_end(cfg: TaskConfig, distance, t) -> tuple[Any, Any, Any]:
    """(success, terminated, truncated) after step t."""
    success = distance < cfg.success_threshold
    terminated = success & cfg.terminate_on_success
    truncated = (t >= cfg.episode_steps) & ~terminated
    return success, terminated, truncated
