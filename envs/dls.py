"""Damped least-squares resolved-rate controller: the reference every comparison table carries.

q̇ = Jᵀ(JJᵀ + λ²I)⁻¹(ṗ_ref + K(p_ref − p_ee)), clipped to ±a_max, with J from Pinocchio; ṗ_ref is the
reference's velocity (the line's constant one, or any path's from reset info["path"]).
It is a policy like a learned actor (``act(obs) → action``), but it keeps the episode clock: the
paper's observation has no time, so ``reset(obs)`` records p_0 and each ``act`` advances t by one.
It aims at p_ref(t+1), the point the reward will measure after this action. It reads the
observation by field name (``layout``), so it serves any task variant that has q, p_ee and goal.
"""

from __future__ import annotations

import numpy as np

from envs.task import TaskConfig, observation_layout, path_point, reference_point
from structprior.kinematics import PinocchioArm
from structprior.layout import ObsLayout


class DLSController:
    name = "dls"

    def __init__(
        self,
        kin: PinocchioArm,
        a_max: float,
        cfg: TaskConfig | None = None,
        gain: float = 8.0,
        damping: float = 0.05,
        layout: ObsLayout | None = None,
    ):
        self.kin, self.a_max, self.cfg = kin, a_max, cfg or TaskConfig()
        self.gain, self.damping = gain, damping
        self.n = kin.n
        self.layout = layout or observation_layout(self.cfg, self.n)
        self.layout.require("q", "p_ee", "goal")
        self.t = 0
        self.p0 = np.zeros(3)
        self.path = None

    @classmethod
    def for_env(cls, env, **kw) -> DLSController:
        env = env.unwrapped
        return cls(env.kin, env.a_max, env.cfg, layout=env.layout, **kw)

    def reset(self, obs: np.ndarray, info: dict | None = None) -> None:
        """Start the clock; the line starts at the reset's ``info["p_ref"]`` (p_0) when given, else at
        the observed end-effector (the same unless the reference starts elsewhere: stability study)."""
        self.t = 0
        p0 = info.get("p_ref") if isinstance(info, dict) else None
        self.p0 = np.asarray(self.layout.get(obs, "p_ee") if p0 is None else p0, dtype=float)
        path = info.get("path") if isinstance(info, dict) else None  # any trajectory's whole reference
        self.path = None if path is None else np.asarray(path, dtype=float)

    def act(self, obs: np.ndarray) -> np.ndarray:
        T, dt, get = self.cfg.reference_horizon, self.cfg.control_dt, self.layout.get
        q, p, g = (np.asarray(get(obs, f), dtype=float) for f in ("q", "p_ee", "goal"))
        if self.path is None:  # the line p_0 → g at constant speed
            p_ref = reference_point(self.p0, g, self.t + 1, T)
            v_ref = (g - self.p0) / (T * dt) if self.t + 1 <= T else np.zeros(3)
        else:  # any path: its next point, and its velocity there as the feed-forward term
            p_ref = path_point(self.path, self.t + 1)
            v_ref = (p_ref - path_point(self.path, self.t)) / dt
        self.t += 1
        J = self.kin.jacobian(q)
        v = v_ref + self.gain * (p_ref - p)
        qd = J.T @ np.linalg.solve(J @ J.T + self.damping**2 * np.eye(3), v)
        return np.clip(qd, -self.a_max, self.a_max).astype(np.float32)

    __call__ = act


class GreedyController(DLSController):
    """The same damped least squares, aimed straight at the goal: q̇ = J⁺_λ K (g − p_ee), clipped.

    Not a tracker: it rushes to the target and ignores the timed reference line. It is the
    controller a reward that pays for reaching the goal early favours (compare with DLS).
    """

    name = "greedy"

    def act(self, obs: np.ndarray) -> np.ndarray:
        get = self.layout.get
        q, p, g = (np.asarray(get(obs, f), dtype=float) for f in ("q", "p_ee", "goal"))
        J = self.kin.jacobian(q)
        qd = J.T @ np.linalg.solve(J @ J.T + self.damping**2 * np.eye(3), self.gain * (g - p))
        return np.clip(qd, -self.a_max, self.a_max).astype(np.float32)

    __call__ = act
