"""Typed, immutable configs of the networks (Table 1), of TD3 (Table 2; defaults = the paper's) and of SHAC
(method §9; defaults = what worked here, the paper's values in brackets).

Every config checks itself when it is made (``__post_init__``), whatever made it: a preset, a
``--set`` override, or a ``config.json`` read back on resume (hand-edited files are untrusted too).
A setting is declared once, as a field made by :func:`setting`: its type, default, allowed values
(a :class:`Range` or a tuple of choices) and, as the comment on its line, its one line of help
(read by ``tools.settings``). :func:`check_fields` is the one checker: each field must have the type
of its default (an integral float such as ``1e5`` becomes an int) and be one of its allowed values.
The run presets that combine these with a task and a robot live in ``tools.config``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

from structprior.errors import StructPriorError, printable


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


def setting(default, allowed: Range | tuple | str | None = None):
    """A config field: ``default`` and its ``allowed`` values — a :class:`Range`, a tuple of choices, or
    a sentence where ``__post_init__`` checks the value itself. Its help is the comment on its line."""
    return field(default=default, metadata={"allowed": allowed})


def allowed_values(cls) -> dict:
    """Field name → what :func:`setting` declared it allows (fields declared without one are left out)."""
    return {f.name: f.metadata["allowed"] for f in fields(cls) if f.metadata.get("allowed") is not None}


def ranges(cls) -> dict[str, Range]:
    return {k: v for k, v in allowed_values(cls).items() if isinstance(v, Range)}


def check_fields(obj, prefix: str = "") -> None:
    """Type-check (and coerce, in place) every field of the frozen dataclass ``obj`` that has a
    bool/int/float/str default, then check what its :func:`setting` allows; raise one line naming
    ``prefix + field``."""
    for f in fields(obj):
        kind = type(f.default)
        if kind not in (bool, int, float, str):
            continue
        name = prefix + f.name
        value = coerce(getattr(obj, f.name), kind, name)
        rule = f.metadata.get("allowed")
        if isinstance(rule, Range) and not rule.holds(value):
            raise StructPriorError(f"{name} must be {rule.text()}, got {value!r}")
        if isinstance(rule, tuple) and value not in rule:
            raise StructPriorError(f"unknown {name} '{printable(str(value), 80)}'; known: {', '.join(rule)}")
        object.__setattr__(obj, f.name, value)  # frozen: the coerced value replaces the given one


WIDTH = Range(1, 8192)  # wider networks do not fit memory in any sensible run
DEPTH = Range(1, 64)


@dataclass(frozen=True)
class NetConfig:
    """Table 1 sizes."""

    mlp_hidden: int = setting(256, WIDTH)  # width of the MLP actor's hidden layers
    gnn_hidden: int = setting(64, WIDTH)  # d_g, the GNN actor's node feature width
    gnn_layers: int = setting(2, DEPTH)  # message-passing layers of the GNN actor
    d_model: int = setting(128, WIDTH)  # token width of the Transformer and GT actors
    heads: int = setting(4, WIDTH)  # attention heads H (d_model must be a multiple)
    ff_dim: int = setting(256, WIDTH)  # feed-forward width inside each attention layer
    layers: int = setting(2, DEPTH)  # attention layers of the Transformer and GT actors
    head_hidden: int = setting(256, WIDTH)  # width of the action head after the attention layers
    critic_hidden: int = setting(256, WIDTH)  # width of TD3's twin Q critics
    # ugt-task: add the per-joint head's null-space motion (I − J⁺J)q̇₀; false: q̇ = J⁺_λ v, the hand alone
    null_space: bool = setting(True)
    # ugt-task: the hand command's feedback gain k (1/s) at initialisation, learned from there; 0 as trained
    # until stop 44 (SHAC then reached ~1.8/s in 100k steps, still rising); DLS's is 8
    hand_gain: float = setting(0.0, Range(0, 1000))

    def __post_init__(self):
        check_fields(self, "net.")
        if self.d_model % self.heads:
            raise StructPriorError(
                f"net.d_model ({self.d_model}) must be a multiple of net.heads ({self.heads}): "
                "each attention head takes d_model / heads features"
            )


@dataclass(frozen=True)
class TD3Config:
    """Table 2 (method §5)."""

    warmup_steps: int = setting(25_000, Range(0, 10**12))  # uniform-random actions before the first update
    batch_size: int = setting(512, Range(1, 2**20))  # transitions per update
    buffer_size: int = setting(500_000, Range(1, 10**9))  # replay buffer capacity, transitions
    actor_lr: float = setting(1e-5, Range(0, 1, lo_open=True))  # Adam learning rate of the actor
    critic_lr: float = setting(1e-5, Range(0, 1, lo_open=True))  # Adam learning rate of the critics
    gamma: float = setting(0.99, Range(0, 1))  # discount γ
    tau: float = setting(0.003, Range(0, 1, lo_open=True))  # τ of the target networks' soft update
    policy_delay: int = setting(2, COUNT)  # critic updates per actor update d
    exploration_noise: float = setting(0.1, NON_NEGATIVE)  # σ of the Gaussian exploration noise, × a_max
    policy_noise: float = setting(0.2, NON_NEGATIVE)  # σ of the target-policy smoothing noise, × a_max
    noise_clip: float = setting(0.5, NON_NEGATIVE)  # c, the smoothing noise's clip, × a_max
    action_reg: float = setting(0.001, NON_NEGATIVE)  # λ of the actor loss's action penalty λ mean((π/a_max)²)
    preact_reg: float = setting(0.0, NON_NEGATIVE)  # λ_u, on the pre-tanh output u² (ours; 0 = the paper's loss)
    grad_clip: float = setting(1.0, POSITIVE)  # max gradient norm of each update
    train_every: int = setting(1, COUNT)  # env steps per update round (PyBullet)
    updates_per_round: int = setting(1, Range(1, 10**4))  # updates per round; with the kinematic twin: per vector step
    # transitions after the warm-up in which only the critics learn (ours; 0 = the paper's): an actor
    # started from another run (train --init-from) is otherwise first moved by an unfitted critic
    critic_warmup_steps: int = setting(0, Range(0, 10**12))

    def __post_init__(self):
        check_fields(self, "td3.")




@dataclass(frozen=True)
class SHACConfig:
    """Every SHAC setting; the defaults are what worked on the tracking task here (method §9),
    the paper's value (DiffRL's Ant config) in brackets where it differs or is ours."""

    # the window and its return
    horizon: int = setting(16, Range(1, 10**5))  # h, steps per window [32]
    gamma: float = setting(0.99, Range(0, 1))  # discount γ [0.99]
    reward_scale: float = setting(1.0, POSITIVE)  # r ← this · r in both losses [1]
    # optimisation (Adam for both networks)
    actor_lr: float = setting(5e-4, Range(0, 1, lo_open=True))  # start of the linear decay [2e-3]
    critic_lr: float = setting(2e-3, Range(0, 1, lo_open=True))  # start of the linear decay [2e-3]
    # both rates decay linearly to this (learn's progress or lr_decay_windows) [1e-5]
    lr_final: float = setting(1e-5, Range(0, 1, lo_open=True))
    # learn calls of the decay when learn gets no progress; 0 = constant [max_epochs]
    lr_decay_windows: int = setting(0, Range(0, 10**12))
    betas: tuple = setting((0.7, 0.95), "two numbers in [0, 1)")  # Adam β₁, β₂ [(0.7, 0.95)]
    grad_clip: float = setting(1.0, POSITIVE)  # max gradient norm of L_π and of L_V [1.0]
    # the critic V(s)
    lam: float = setting(0.95, Range(0, 1))  # λ of the TD(λ) targets [0.95]
    critic_iterations: int = setting(8, Range(0, 10**4))  # passes over the window's data per fit [16]
    critic_batches: int = setting(4, COUNT)  # minibatches per pass, of h·E / this samples each [4]
    # width of its 2 hidden layers (Linear → LayerNorm → ELU) [64, 64]
    critic_hidden: int = setting(128, Range(1, 8192))
    # α of θ' ← α θ' + (1 − α) θ, the share of the old target kept [0.2]
    target_alpha: float = setting(0.2, Range(0, 1))
    obs_norm: bool = True  # the critic reads (s − mean) / std, running statistics [obs_rms: True]
    # exploration and regularisation of the deterministic, tanh-bounded actors (ours)
    noise_std: float = setting(0.2, NON_NEGATIVE)  # σ of a = a_max tanh(u + σε) in the window [paper: a Gaussian actor]
    preact_reg: float = setting(0.01, NON_NEGATIVE)  # λ_u of λ_u mean(u²) added to L_π, as TD3's (§5) [none]
    # gradient paths and env handling (ours; SHAC's choice in brackets)
    bootstrap_grad: float = setting(1.0, Range(0, 1))  # scale of the gradient through V'(s_end) into the actions [1]
    policy_feedback_grad: bool = False  # also backpropagate through the actor's input s_t [true]
    stagger: bool = True  # desynchronise the envs' episodes at the first window (SHAC.stagger) [no]
    # implementation (the same gradient either way, up to float rounding)
    batched_actor_grad: bool = True  # the actor's backward once over the window's h·E states (_backward_batched)

    def __post_init__(self):
        check_fields(self, "shac.")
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


TD3_RANGES, SHAC_RANGES = ranges(TD3Config), ranges(SHACConfig)
