"""Environments: the tracking task (``envs.task``) in PyBullet and in a batched kinematic twin, its
metrics and the DLS reference controller.

``gym.make("structprior/Tracking-v0", robot=…)`` is the PyBullet env; ``gym.make_vec(
"structprior/Tracking-v0", num_envs=E, vectorization_mode="vector_entry_point", robot=…)`` the twin.
Bad input to either raises a one-line ``ValueError`` (the rules: ``envs.inputs``).
"""

import gymnasium as gym

from envs.inputs import EnvClosedError, ResetNeededError
from envs.task import TASKS, TaskConfig, make_task, observation_layout
from envs.tracking_env import TrackingEnv

ENV_ID = "structprior/Tracking-v0"
if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="envs.tracking_env:TrackingEnv",
        vector_entry_point="envs.kinematic_env:KinematicTrackingVectorEnv",
        max_episode_steps=None,
    )

__all__ = [
    "ENV_ID",
    "TASKS",
    "EnvClosedError",
    "ResetNeededError",
    "TaskConfig",
    "TrackingEnv",
    "make_task",
    "observation_layout",
]
