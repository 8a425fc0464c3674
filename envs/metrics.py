"""method §7 metrics as pure functions of recorded arrays, and the recorder that collects them.

Arrays of one episode of T control steps: ``p_ee`` and ``p_ref`` are (T+1, 3) with row 0 the
reset state (p_ref(0) = p_0), ``rewards`` (T,), ``actions`` (T, N), ``goal`` (3,).

The success threshold has one source, the task's ``TaskConfig.success_threshold`` (the env's
``is_success`` uses it too): :class:`EpisodeRecorder` reads it from the task config it is given, and
the pure functions default to the default task's.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from envs.task import TaskConfig
from structprior.errors import StructPriorError
from structprior.layout import ObsLayout


def _threshold(threshold: float | None) -> float:
    """``threshold`` (m), or the default task's ``success_threshold`` when None."""
    if threshold is None:
        return TaskConfig.success_threshold
    if isinstance(threshold, bool) or not (
        isinstance(threshold, numbers.Real) and math.isfinite(threshold) and threshold > 0
    ):
        raise StructPriorError(f"success threshold must be a finite number > 0 (m), got {threshold!r}")
    return float(threshold)


def distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each row of ``p`` to the segment a–b."""
    ab = b - a
    denom = float(ab @ ab)
    s = np.zeros(len(p)) if denom == 0 else np.clip((p - a) @ ab / denom, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def distance_to_polyline(p: np.ndarray, points: np.ndarray, block: int = 256) -> np.ndarray:
    """Distance of each row of ``p`` to the polyline through ``points`` (K, 3) (a curved reference's path)."""
    a, ab = points[:-1], np.diff(points, axis=0)
    denom = np.einsum("ij,ij->i", ab, ab)
    out = np.empty(len(p))
    for i in range(0, len(p), block):  # blocks keep the pairs table small for long user paths
        rel = p[i : i + block, None, :] - a[None]
        s = np.clip(np.einsum("bkj,kj->bk", rel, ab) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
        out[i : i + block] = np.linalg.norm(rel - s[..., None] * ab[None], axis=-1).min(axis=1)
    return out


# the strict tracking criterion (issue 26): an episode is *tracked* when its time-aligned error stays
# within TRACKED_MAX_ERROR at every step and it ends within TRACKED_END_ERROR of the goal; the paper's
# "success" (within 5 cm of the goal at any step) also credits a controller that rushes to the goal
TRACKED_MAX_ERROR = 0.02  # m
TRACKED_END_ERROR = 0.01  # m


def episode_metrics(
    p_ee: np.ndarray,
    p_ref: np.ndarray,
    goal: np.ndarray,
    rewards: np.ndarray,
    actions: np.ndarray,
    threshold: float | None = None,
    path: np.ndarray | None = None,
) -> dict[str, float]:
    """Per-episode metrics of method §7. Steps are counted from 1 (the state after action 1).

    ``path``: a curved reference's whole path (T+1, 3); the path deviation is then the distance to it,
    for the paper's line (None) the distance to the segment from the start to the goal.

    ``time_to_success`` is NaN when the episode never comes within ``threshold`` (m; None: the
    default task's ``success_threshold``) of the goal.
    """
    threshold = _threshold(threshold)
    d = np.linalg.norm(p_ee[1:] - goal, axis=1)
    hit = np.flatnonzero(d < threshold)
    track = np.linalg.norm(p_ee[1:] - p_ref[1:], axis=1)
    steps = np.diff(p_ee, axis=0)
    da = np.diff(actions, axis=0)
    return {
        "return": float(np.sum(rewards)),
        "success": float(len(hit) > 0),
        "time_to_success": float(hit[0] + 1) if len(hit) else math.nan,
        "min_distance": float(d.min()),
        "rmse": float(np.sqrt(np.mean(track**2))),
        "max_deviation": float((distance_to_segment(p_ee, p_ee[0], goal) if path is None
                                else distance_to_polyline(p_ee, path)).max()),  # fmt: skip
        "end_point_error": float(d[-1]),
        "path_length": float(np.linalg.norm(steps, axis=1).sum()),
        "action_smoothness": float(np.linalg.norm(da, axis=1).mean()) if len(da) else 0.0,
        "max_tracking_error": float(track.max()),
        "tracked": float(track.max() <= TRACKED_MAX_ERROR and d[-1] <= TRACKED_END_ERROR),
    }


def stability_metrics(p_ee: np.ndarray, p_ref: np.ndarray, threshold: float | None = None) -> dict[str, float]:
    """method §7 stability study metrics: e_k = p_ee(k) − p_ref(k), V = ||e_k||², k = 0..T.

    negative-dV ratio: share of k in 0..T−1 with V(k+1) < V(k). Recovery step: the first k after
    which ||e_j|| < threshold for all j ≥ k (T when the final error is not below it); ``threshold``
    as in :func:`episode_metrics`.
    """
    threshold = _threshold(threshold)
    e = np.linalg.norm(p_ee - p_ref, axis=1)
    V = e**2
    T = len(e) - 1
    above = np.flatnonzero(e >= threshold)
    if len(above) == 0:
        recovery = 0
    elif above[-1] == T:
        recovery = T
    else:
        recovery = int(above[-1] + 1)
    return {
        "negative_dV_ratio": float(np.mean(np.diff(V) < 0)),
        "final_error": float(e[-1]),
        "recovery_step": float(recovery),
        "stability_success": float(e[-1] < threshold),
    }


class EpisodeRecorder:
    """Collects what the metrics need, one ``reset`` and T ``step`` calls per episode.

    Observations are read by field name through the env's ``layout`` (fields q, p_ee, goal); the
    success threshold is the task's (``cfg.success_threshold``, the one the env's ``is_success`` uses).
    """

    def __init__(self, layout: ObsLayout, cfg: TaskConfig):
        if not isinstance(cfg, TaskConfig):
            raise StructPriorError(
                f"EpisodeRecorder needs the env's TaskConfig (env.cfg) for its success threshold, got {cfg!r}"
            )
        layout.require("q", "p_ee", "goal")
        self.layout, self.cfg = layout, cfg
        self.threshold = cfg.success_threshold
        q = layout.slice("q")
        self.n = q.stop - q.start
        self.p_ee: list[np.ndarray] = []
        self.p_ref: list[np.ndarray] = []
        self.q: list[np.ndarray] = []
        self.obs: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.actions: list[np.ndarray] = []
        self.goal = np.zeros(3)
        self.path: np.ndarray | None = None

    def reset(self, obs: np.ndarray, info: dict) -> None:
        self.__init__(self.layout, self.cfg)
        self.goal = np.asarray(self.layout.get(obs, "goal"), dtype=float)
        self.path = None if info.get("path") is None else np.asarray(info["path"], dtype=float)
        self._add(obs, info)

    def _add(self, obs: np.ndarray, info: dict) -> None:
        self.obs.append(np.asarray(obs, dtype=np.float32))
        self.q.append(np.asarray(self.layout.get(obs, "q"), dtype=float))
        self.p_ee.append(np.asarray(self.layout.get(obs, "p_ee"), dtype=float))
        self.p_ref.append(np.asarray(info["p_ref"], dtype=float))

    def step(self, action: np.ndarray, obs: np.ndarray, reward: float, info: dict) -> None:
        self.actions.append(np.asarray(action, dtype=float))
        self.rewards.append(float(reward))
        self._add(obs, info)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "p_ee": np.array(self.p_ee),
            "p_ref": np.array(self.p_ref),
            "q": np.array(self.q),
            "obs": np.array(self.obs),
            "goal": self.goal,
            "rewards": np.array(self.rewards),
            "actions": np.array(self.actions).reshape(-1, self.n),
        }

    def metrics(self) -> dict[str, float]:
        a = self.arrays()
        out = episode_metrics(a["p_ee"], a["p_ref"], a["goal"], a["rewards"], a["actions"], self.threshold, self.path)
        out.update(stability_metrics(a["p_ee"], a["p_ref"], self.threshold))
        return out
