"""Environments: the SPEC §6 tracking task in PyBullet, its metrics and the DLS reference controller."""

import gymnasium as gym

from envs.config import TaskConfig
from envs.tracking_env import TrackingEnv

ENV_ID = "structprior/Tracking-v0"
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="envs.tracking_env:TrackingEnv", max_episode_steps=None)

__all__ = ["ENV_ID", "TaskConfig", "TrackingEnv"]
