"""Typed configs with the `paper` (Tables 1–2 verbatim) and `quick` (2-core CPU) presets.

`quick` differs from the paper where a 2-core CPU forces it: 60k instead of 500k steps,
2k instead of 25k warm-up steps, batch 128 instead of 512, learning rate 1e-3 instead of 1e-5
(at 1e-5, 30k updates barely move the networks; 1e-3 beat 3e-4 in our MLP trials), τ = 0.005 and
one update per two env steps (the GT update costs ~70 ms at batch 128 on one core).
Network sizes stay the paper's, so `quick` trains the same architectures.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace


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
    """Table 2 (SPEC §5)."""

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
    action_reg: float = 0.001  # λ
    grad_clip: float = 1.0
    train_every: int = 1  # env steps per update round (PyBullet)
    updates_per_round: int = 1  # updates per round; with the kinematic twin: per vector step


@dataclass(frozen=True)
class RunConfig:
    robot: str = "iiwa"
    actor: str = "gt"
    preset: str = "paper"
    seed: int = 0
    device: str = "cpu"
    sim: str = "pybullet"  # or "kinematic": the batched twin (envs.kinematic_env)
    num_envs: int = 1  # kinematic twin copies; PyBullet runs one env
    compile: bool = False  # torch.compile actor, critics and (--sim kinematic) the twin's step
    eval_every: int = 10_000
    eval_episodes: int = 20
    checkpoint_every: int = 10_000
    net: NetConfig = field(default_factory=NetConfig)
    td3: TD3Config = field(default_factory=TD3Config)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        kw = {k: v for k, v in d.items() if k not in ("net", "td3")}
        return cls(net=_build(NetConfig, d["net"]), td3=_build(TD3Config, d["td3"]), **kw)


def _build(cls, d: dict):
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {', '.join(sorted(unknown))}")
    return cls(**d)


PRESETS = {
    "paper": RunConfig(),
    "quick": RunConfig(
        preset="quick",
        eval_every=5_000,
        eval_episodes=10,
        checkpoint_every=5_000,
        td3=TD3Config(
            total_steps=60_000,
            warmup_steps=2_000,
            batch_size=128,
            buffer_size=200_000,
            actor_lr=1e-3,
            critic_lr=1e-3,
            tau=0.005,
            train_every=2,
        ),
    ),
}


def preset(name: str, **overrides) -> RunConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown preset '{name}'; known: {', '.join(PRESETS)}")
    cfg = PRESETS[name]
    td3_over = {k: overrides.pop(k) for k in list(overrides) if k in {f.name for f in fields(TD3Config)}}
    return replace(cfg, td3=replace(cfg.td3, **td3_over), **overrides)
