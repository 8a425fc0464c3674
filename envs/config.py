"""Every constant of the tracking task (SPEC §6) in one immutable config; defaults = the paper's."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskConfig:
    time_step: float = 1.0 / 240.0  # s, PyBullet physics step
    physics_steps: int = 10  # per control step → 24 Hz control
    episode_steps: int = 200  # truncation
    reference_horizon: int = 200  # T of p_ref(t) = p_0 + min(t/T, 1)(g − p_0)
    success_threshold: float = 0.05  # m
    w_goal: float = 0.3
    w_track: float = 0.4
    w_success: float = 0.3
    goal_exp_scale: float = 10.0  # r_goal = −tanh(d) + exp(−10 d)
    track_exp_scale: float = 5.0  # r_track = exp(−5 ||p_ee − p_ref||)
    default_force: float = 150.0  # N·m when the URDF gives no effort
    gravity: float = -9.81
    init_noise_std: float = 0.0  # σ_q of the initial joint perturbation (stability study), rad
    terminate_on_success: bool = False
    min_target_distance: float = 0.10  # m from the home end-effector position (ours: no trivial episodes)
    max_target_tries: int = 20000  # FK samples before the target box is declared unreachable

    @property
    def control_dt(self) -> float:
        return self.time_step * self.physics_steps
