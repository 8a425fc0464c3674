"""Damped least-squares resolved-rate controller: the reference every comparison table carries.

q̇ = Jᵀ(JJᵀ + λ²I)⁻¹(ṗ_ref + K(p_ref − p_ee)), clipped to ±a_max, with J from Pinocchio.
It is a policy like a learned actor (``act(obs) → action``), but it keeps the episode clock: the
observation has no time, so ``reset(obs)`` records p_0 and each ``act`` advances t by one. It
aims at p_ref(t+1), the point the reward will measure after this action.
"""

from __future__ import annotations

import numpy as np

from envs.config import TaskConfig
from envs.kinematics import PinocchioArm
from envs.tracking_env import reference_point


class DLSController:
    name = "dls"

    def __init__(self, kin: PinocchioArm, a_max: float, cfg: TaskConfig | None = None, gain=8.0, damping=0.05):
        self.kin, self.a_max, self.cfg = kin, a_max, cfg or TaskConfig()
        self.gain, self.damping = gain, damping
        self.n = kin.n
        self.t = 0
        self.p0 = np.zeros(3)

    @classmethod
    def for_env(cls, env, **kw) -> DLSController:
        env = env.unwrapped
        return cls(env.kin, env.a_max, env.cfg, **kw)

    def reset(self, obs: np.ndarray) -> None:
        self.t = 0
        self.p0 = np.asarray(obs[2 * self.n : 2 * self.n + 3], dtype=float)

    def act(self, obs: np.ndarray) -> np.ndarray:
        n, T, dt = self.n, self.cfg.reference_horizon, self.cfg.control_dt
        q = np.asarray(obs[:n], dtype=float)
        p = np.asarray(obs[2 * n : 2 * n + 3], dtype=float)
        g = np.asarray(obs[2 * n + 3 : 2 * n + 6], dtype=float)
        p_ref = reference_point(self.p0, g, self.t + 1, T)
        v_ref = (g - self.p0) / (T * dt) if self.t + 1 <= T else np.zeros(3)
        self.t += 1
        J = self.kin.jacobian(q)
        v = v_ref + self.gain * (p_ref - p)
        qd = J.T @ np.linalg.solve(J @ J.T + self.damping**2 * np.eye(3), v)
        return np.clip(qd, -self.a_max, self.a_max).astype(np.float32)

    __call__ = act
