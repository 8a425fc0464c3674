"""Typed, immutable configs of the networks (Table 1), of TD3 (Table 2; defaults = the paper's) and of SHAC
(method §9; defaults = what worked here, the paper's values in brackets).

Every config checks itself when it is made (``__post_init__``), whatever made it: a preset, a
``--set`` override, or a ``config.json`` read back on resume (hand-edited files are untrusted too).
:func:`check_fields` is the one checker: each field must have the type of its default (an integral
float such as ``1e5`` becomes an int) and lie in its :class:`Range`. The run presets that combine
these with a task and a robot live in ``tools.config``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

from structprior.errors import StructPriorError


def build_dataclass(cls, d: dict):
    """``cls(**d)`` that names unknown fields instead of a TypeError."""
    if not isinstance(d, dict):
        raise StructPriorError(f"{cls.__name__} must be a JSON object of fields, got {type(d).__name__}")
    known = {f.name for f in fields(cls)}
    unknown = set(d) - known
    if unknown:
        raise StructPriorError(f"unknown {cls.__name__} fields: {', '.join(sorted(map(str, unknown)))}")
    return cls(**d)


@dataclass(frozen=True)
class Range:
    """Allowed values of a number: ``lo ≤ v ≤ hi`` (``<`` where open); None = unbounded."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False

    def holds(self, v: float) -> bool:
        above = self.lo is None or (v > self.lo if self.lo_open else v >= self.lo)
        return above and (self.hi is None or v <= self.hi)

    def text(self) -> str:
        lo = None if self.lo is None else f"{'>' if self.lo_open else '≥'} {_num(self.lo)}"
        hi = None if self.hi is None else f"≤ {_num(self.hi)}"
        return " and ".join(p for p in (lo, hi) if p)


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else f"{v:g}"


POSITIVE = Range(0, lo_open=True)
NON_NEGATIVE = Range(0)
COUNT = Range(1)  # an integer count: 1, 2, …


def coerce(value, kind: type, name: str):
    """``value`` as a ``kind`` (bool, int, float or str), or one line saying what ``name`` must be."""
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise StructPriorError(f"{name} must be true or false, got {value!r}")
    if kind is str:
        if isinstance(value, str):
            return value
        raise StructPriorError(f"{name} must be a string, got {value!r}")
    # bool is an int subclass in Python; `--set num_envs=true` is a mistake, not 1
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise StructPriorError(f"{name} must be {'an integer' if kind is int else 'a number'}, got {value!r}")
    if not math.isfinite(value):
        raise StructPriorError(f"{name} must be a finite number, got {value!r}")
    if kind is int:
        if isinstance(value, float) and not value.is_integer():  # an int is exact: no float round trip
            raise StructPriorError(f"{name} must be an integer, got {value!r}")
        return int(value)
    return float(value)


def check_fields(obj, ranges: dict[str, Range], prefix: str = "") -> None:
    """Type-check (and coerce, in place) every field of the frozen dataclass ``obj`` that has a
    bool/int/float/str default, then check ``ranges``; raise one line naming ``prefix + field``."""
    for f in fields(obj):
        kind = type(f.default)
        if kind not in (bool, int, float, str):
            continue
        name = prefix + f.name
        value = coerce(getattr(obj, f.name), kind, name)
        rule = ranges.get(f.name)
        if rule is not None and not rule.holds(value):
            raise StructPriorError(f"{name} must be {rule.text()}, got {value!r}")
        object.__setattr__(obj, f.name, value)  # frozen: the coerced value replaces the given one


WIDTH = Range(1, 8192)  # wider networks do not fit memory in any sensible run
DEPTH = Range(1, 64)


@dataclass(frozen=True)
class NetConfig:
    """Table 1 sizes."""

    mlp_hidden: int = 256  # width of the MLP actor's hidden layers
    gnn_hidden: int = 64  # d_g, the GNN actor's node feature width
    gnn_layers: int = 2  # message-passing layers of the GNN actor
    d_model: int = 128  # token width of the Transformer and GT actors
    heads: int = 4  # attention heads H (d_model must be a multiple)
    ff_dim: int = 256  # feed-forward width inside each attention layer
    layers: int = 2  # attention layers of the Transformer and GT actors
    head_hidden: int = 256  # width of the action head after the attention layers
    critic_hidden: int = 256  # width of TD3's twin Q critics

    def __post_init__(self):
        depth = {"gnn_layers", "layers"}
        check_fields(self, {f.name: DEPTH if f.name in depth else WIDTH for f in fields(self)}, "net.")
        if self.d_model % self.heads:
            raise StructPriorError(
                f"net.d_model ({self.d_model}) must be a multiple of net.heads ({self.heads}): "
                "each attention head takes d_model / heads features"
            )


@dataclass(frozen=True)
class TD3Config:
    """Table 2 (method §5)."""

    warmup_steps: int = 25_000  # uniform-random actions before the first update
    batch_size: int = 512  # transitions per update
    buffer_size: int = 500_000  # replay buffer capacity, transitions
    actor_lr: float = 1e-5  # Adam learning rate of the actor
    critic_lr: float = 1e-5  # Adam learning rate of the critics
    gamma: float = 0.99  # discount γ
    tau: float = 0.003  # τ of the target networks' soft update
    policy_delay: int = 2  # critic updates per actor update d
    exploration_noise: float = 0.1  # σ of the Gaussian exploration noise, × a_max
    policy_noise: float = 0.2  # σ of the target-policy smoothing noise, × a_max
    noise_clip: float = 0.5  # c, the smoothing noise's clip, × a_max
    action_reg: float = 0.001  # λ of the actor loss's action penalty λ mean((π/a_max)²)
    preact_reg: float = 0.0  # λ_u, on the pre-tanh output u² (ours; 0 = the paper's loss)
    grad_clip: float = 1.0  # max gradient norm of each update
    train_every: int = 1  # env steps per update round (PyBullet)
    updates_per_round: int = 1  # updates per round; with the kinematic twin: per vector step
    # transitions after the warm-up in which only the critics learn (ours; 0 = the paper's): an actor
    # started from another run (train --init-from) is otherwise first moved by an unfitted critic
    critic_warmup_steps: int = 0

    def __post_init__(self):
        check_fields(self, TD3_RANGES, "td3.")


TD3_RANGES = {
    "warmup_steps": Range(0, 10**12),
    "batch_size": Range(1, 2**20),
    "buffer_size": Range(1, 10**9),
    "actor_lr": Range(0, 1, lo_open=True),
    "critic_lr": Range(0, 1, lo_open=True),
    "gamma": Range(0, 1),
    "tau": Range(0, 1, lo_open=True),
    "policy_delay": COUNT,
    "exploration_noise": NON_NEGATIVE,
    "policy_noise": NON_NEGATIVE,
    "noise_clip": NON_NEGATIVE,
    "action_reg": NON_NEGATIVE,
    "preact_reg": NON_NEGATIVE,
    "grad_clip": POSITIVE,
    "train_every": COUNT,
    "updates_per_round": Range(1, 10**4),
    "critic_warmup_steps": Range(0, 10**12),
}


@dataclass(frozen=True)
class SHACConfig:
    """Every SHAC setting; the defaults are what worked on the tracking task here (method §9),
    the paper's value (DiffRL's Ant config) in brackets where it differs or is ours."""

    # the window and its return
    horizon: int = 16  # h, steps per window [32]
    gamma: float = 0.99  # discount γ [0.99]
    reward_scale: float = 1.0  # r ← this · r in both losses [1]
    # optimisation (Adam for both networks)
    actor_lr: float = 5e-4  # start of the linear decay [2e-3]
    critic_lr: float = 2e-3  # start of the linear decay [2e-3]
    lr_final: float = 1e-5  # both rates decay linearly to this (learn's progress or lr_decay_windows) [1e-5]
    lr_decay_windows: int = 0  # learn calls of the decay when learn gets no progress; 0 = constant [max_epochs]
    betas: tuple = (0.7, 0.95)  # Adam β₁, β₂ [(0.7, 0.95)]
    grad_clip: float = 1.0  # max gradient norm of L_π and of L_V [1.0]
    # the critic V(s)
    lam: float = 0.95  # λ of the TD(λ) targets [0.95]
    critic_iterations: int = 8  # passes over the window's data per fit [16]
    critic_batches: int = 4  # minibatches per pass, of h·E / this samples each [4]
    critic_hidden: int = 128  # width of its 2 hidden layers (Linear → LayerNorm → ELU) [64, 64]
    target_alpha: float = 0.2  # α of θ' ← α θ' + (1 − α) θ, the share of the old target kept [0.2]
    obs_norm: bool = True  # the critic reads (s − mean) / std, running statistics [obs_rms: True]
    # exploration and regularisation of the deterministic, tanh-bounded actors (ours)
    noise_std: float = 0.2  # σ of a = a_max tanh(u + σε) in the window [the paper's actor is Gaussian]
    preact_reg: float = 0.01  # λ_u of λ_u mean(u²) added to L_π, as TD3's (method §5) [none]
    # gradient paths and env handling (ours; SHAC's choice in brackets)
    bootstrap_grad: float = 1.0  # scale of the gradient through V'(s_end) into the actions [1]
    policy_feedback_grad: bool = False  # also backpropagate through the actor's input s_t [true]
    stagger: bool = True  # desynchronise the envs' episodes at the first window (SHAC.stagger) [no]
    # implementation (the same gradient either way, up to float rounding)
    batched_actor_grad: bool = True  # the actor's backward once over the window's h·E states (_backward_batched)

    def __post_init__(self):
        check_fields(self, SHAC_RANGES, "shac.")
        b = self.betas
        if not (isinstance(b, tuple | list) and len(b) == 2 and all(isinstance(x, int | float) for x in b)):
            raise StructPriorError(f"shac.betas must be two numbers in [0, 1), got {b!r}")
        if not all(0 <= x < 1 for x in b):
            raise StructPriorError(f"shac.betas must be two numbers in [0, 1), got {b!r}")
        object.__setattr__(self, "betas", (float(b[0]), float(b[1])))

    def to_dict(self) -> dict:
        return asdict(self) | {"betas": list(self.betas)}

    @classmethod
    def from_dict(cls, d: dict) -> SHACConfig:
        d = dict(d)
        if "betas" in d and isinstance(d["betas"], list):
            d["betas"] = tuple(d["betas"])
        return build_dataclass(cls, d)


SHAC_RANGES = {
    "horizon": Range(1, 10**5),
    "gamma": Range(0, 1),
    "lam": Range(0, 1),
    "actor_lr": Range(0, 1, lo_open=True),
    "critic_lr": Range(0, 1, lo_open=True),
    "lr_final": Range(0, 1, lo_open=True),
    "lr_decay_windows": Range(0, 10**12),
    "grad_clip": POSITIVE,
    "critic_iterations": Range(0, 10**4),
    "critic_batches": COUNT,
    "critic_hidden": Range(1, 8192),
    "target_alpha": Range(0, 1),
    "reward_scale": POSITIVE,
    "noise_std": NON_NEGATIVE,
    "preact_reg": NON_NEGATIVE,
    "bootstrap_grad": Range(0, 1),
}
_FLAGS = {"betas", "obs_norm", "stagger", "policy_feedback_grad", "batched_actor_grad"}
assert set(SHAC_RANGES) | _FLAGS == {f.name for f in fields(SHACConfig)}, "every number needs a range"
