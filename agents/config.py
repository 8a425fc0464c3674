"""Typed, immutable configs of the networks (Table 1) and of TD3 (Table 2); defaults = the paper's.

The run presets that combine them with a task and a robot live in ``tools.config``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields


def build_dataclass(cls, d: dict):
    """``cls(**d)`` that names unknown fields instead of a TypeError."""
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {', '.join(sorted(unknown))}")
    return cls(**d)


@dataclass(frozen=True)
class NetConfig:
    """Table 1 sizes."""

    mlp_hidden: int = 256
    gnn_hidden: int = 64  # d_g
    gnn_layers: int = 2
    d_model: int = 128
    heads: int = 4
    ff_dim: int = 256
    layers: int = 2
    head_hidden: int = 256
    critic_hidden: int = 256


@dataclass(frozen=True)
class TD3Config:
    """Table 2 (method §5)."""

    total_steps: int = 500_000
    warmup_steps: int = 25_000
    batch_size: int = 512
    buffer_size: int = 500_000
    actor_lr: float = 1e-5
    critic_lr: float = 1e-5
    gamma: float = 0.99
    tau: float = 0.003
    policy_delay: int = 2
    exploration_noise: float = 0.1  # × a_max
    policy_noise: float = 0.2  # σ, × a_max
    noise_clip: float = 0.5  # c, × a_max
    action_reg: float = 0.001  # λ, on (π/a_max)²
    preact_reg: float = 0.0  # λ_u, on the pre-tanh output u² (ours; 0 = the paper's loss)
    grad_clip: float = 1.0
    train_every: int = 1  # env steps per update round (PyBullet)
    updates_per_round: int = 1  # updates per round; with the kinematic twin: per vector step
