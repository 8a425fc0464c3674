"""The tracking task, defined once: constants, observation, reference, reward, targets, episode end.

Both simulators — the PyBullet env (numpy, one arm) and the kinematic twin (torch, E arms) — call
these functions; each function works on numpy arrays and torch tensors alike (it picks the array
namespace from its inputs), so the task cannot drift between them. A simulator's job is only to
produce the next (q, q̇, p_ee); everything the learner sees or is paid for is decided here.

Task variants are values of one type, :class:`TaskConfig`, recorded in every run's ``config.json``:
``variant`` picks the observation fields, the weights pick the reward. ``"paper"`` is the paper's
task verbatim; ``"tracking"`` makes tracking the objective (method §6): its observation adds the
phase, the next reference point relative to the end-effector and the previous action (so following
a timed line is Markov), and its reward pays time-aligned tracking and action continuity only.

To add an observation field: one :data:`FIELDS` entry (size, unit, meaning, how to compute it from
a :class:`Snapshot`) and its name in :data:`VARIANT_FIELDS`. To add a reward term: one line in
:data:`envs.reward.REWARD_TERMS` and its weight in :class:`TaskConfig`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, NamedTuple

import numpy as np
import torch

from structprior.errors import StructPriorError, printable
from structprior.layout import ObsField, ObsLayout

# reward, episode end and targets live in their own modules; re-exported here, the task's one namespace
from envs.reward import REWARD_TERMS, StepView, _norm, _xp, episode_end, reward  # noqa: F401
from envs.targets import TARGET_BATCH, _fmt, sample_targets, target_ok  # noqa: F401



def rule(default, kind: str, low: float = -math.inf, high: float = math.inf):
    """A task field: ``default`` and its rule — ``kind`` "int" (an integer in [low, high]), "real" (a
    finite number in [low, high]), "positive" (a finite number in (low, high]), "bool", "trajectory"
    (families or a file, envs.trajectory) or "timing". Its help is the comment on its line."""
    return field(default=default, metadata={"rule": (kind, low, high)})


@dataclass(frozen=True)
class TaskConfig:
    """Every constant of the task; the defaults are the paper's (method §6)."""

    variant: str = "paper"  # the task's observation and reward: paper (the paper's, verbatim) or tracking (method §6)
    time_step: float = rule(1.0 / 240.0, "positive", 0.0, 1.0)  # s, PyBullet physics step
    physics_steps: int = rule(10, "int", 1, 10_000)  # per control step → 24 Hz control
    episode_steps: int = rule(200, "int", 1, 10**7)  # control steps per episode (then truncated)
    reference_horizon: int = rule(200, "int", 1, 10**7)  # T of p_ref(t) = p_0 + min(t/T, 1)(g − p_0)
    success_threshold: float = rule(0.05, "positive", 0.0)  # m: success is coming this close to g
    w_goal: float = rule(0.3, "real")  # weight of r_goal (reaching g)
    w_track: float = rule(0.4, "real")  # weight of r_track (following p_ref)
    w_success: float = rule(0.3, "real")  # weight of r_success (within success_threshold of g)
    # tracking variant: linear tracking penalty r_track_lin = −e / track_lin_scale
    w_track_lin: float = rule(0.0, "real")
    w_smooth: float = rule(0.0, "real")  # tracking variant: action continuity r_smooth = −||a − a_prev||² / (N a_max²)
    goal_exp_scale: float = rule(10.0, "real", 0.0)  # k of r_goal = −tanh(d) + exp(−k d), d = ||p_ee − g||
    track_exp_scale: float = rule(5.0, "real", 0.0)  # k of r_track = exp(−k e), e = ||p_ee − p_ref||
    track_lin_scale: float = rule(0.1, "positive", 0.0)  # m, the scale of r_track_lin
    default_force: float = rule(150.0, "positive", 0.0)  # N·m when the URDF gives no effort
    gravity: float = rule(-9.81, "real")  # m/s², PyBullet's z gravity
    init_noise_std: float = rule(0.0, "real", 0.0)  # σ_q of the initial joint perturbation (stability study), rad
    terminate_on_success: bool = rule(False, "bool")  # end the episode (terminated) on success
    # m from the home end-effector position (ours: no trivial episodes)
    min_target_distance: float = rule(0.10, "real", 0.0)
    max_target_tries: int = rule(20000, "int", 1, 10**8)  # FK samples before the target box is declared unreachable
    # the reference (envs.trajectory): families sampled per episode, comma-separated (line, arc, figure8,
    # spline), or a user's CSV/NPY file of t, x, y, z rows; the paper's task is the line only
    trajectory: str = rule("line", "trajectory")
    timing: str = rule("constant", "timing")  # the timing law along the path: constant speed or min_jerk
    # draw only references the arm can follow: each episode's path, the line included, must pass the
    # kinematic DLS run of envs.trajectory.check_followable (else it is redrawn); off: the paper's draw
    followable: bool = rule(False, "bool")
    preview: int = rule(0, "int", 0, 50)  # tracking: K reference points ahead in the observation (field preview)
    preview_stride: int = rule(4, "int", 1, 1000)  # control steps between preview points

    def __post_init__(self):
        self.validate()

    def validate(self) -> TaskConfig:
        """Check every field's type and range (:data:`FIELD_RULES`); numbers are stored as plain
        ``int``/``float``. Runs on construction, so ``replace``, :meth:`from_dict` (a run's
        ``config.json``) and CLI ``--set task.x=…`` overrides are all checked here."""
        if not isinstance(self.variant, str) or self.variant not in VARIANT_FIELDS:
            raise StructPriorError(f"unknown task variant {_show(self.variant)}; known: {', '.join(VARIANT_FIELDS)}")
        for name, (kind, low, high) in FIELD_RULES.items():
            object.__setattr__(self, name, _check_field(name, getattr(self, name), kind, low, high))
        if self.variant == "paper" and (self.trajectory, self.timing, self.preview, self.followable) != (
            "line", "constant", 0, False):  # fmt: skip
            raise StructPriorError("the paper task follows the paper's line at constant speed, with no preview nor "
                                   "followability check; use task tracking for other trajectories")  # fmt: skip
        return self

    @property
    def control_dt(self) -> float:
        return self.time_step * self.physics_steps

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping) -> TaskConfig:
        if not isinstance(d, Mapping):
            raise StructPriorError(f"a task config must be a mapping of fields, got {type(d).__name__}")
        _check_names(d)
        return cls(**d)




# field → (kind, low, high), as declared with rule(); every field but variant has one
FIELD_RULES: dict[str, tuple[str, float, float]] = {
    f.name: f.metadata["rule"] for f in fields(TaskConfig) if "rule" in f.metadata
}
assert set(FIELD_RULES) | {"variant"} == {f.name for f in fields(TaskConfig)}, "every task field needs a rule()"


def _show(v) -> str:
    return printable(repr(v), 80)


def _check_field(name: str, v, kind: str, low: float, high: float):
    """``v`` as the field's plain type, or a one-line error naming the field and its range."""
    if kind in ("trajectory", "timing"):
        from envs.trajectory import TIMINGS, families, is_file

        if not isinstance(v, str) or not v:
            raise StructPriorError(f"task field {name} must be a string, got {_show(v)}")
        if kind == "timing" and v not in TIMINGS:
            raise StructPriorError(f"task field timing must be one of {', '.join(TIMINGS)}, got {_show(v)}")
        if kind == "trajectory" and not is_file(v):
            families(v)
        return v
    is_bool = isinstance(v, bool | np.bool_)
    if kind == "bool":
        if not is_bool:
            raise StructPriorError(f"task field {name} must be true or false, got {_show(v)}")
        return bool(v)
    if kind == "int":
        if isinstance(v, float | np.floating) and math.isfinite(v) and float(v).is_integer():
            v = int(v)  # 100.0 from a JSON/--set number is 100, as for the run config's fields
        if is_bool or not isinstance(v, int | np.integer) or not low <= v <= high:
            raise StructPriorError(f"task field {name} must be an integer in [{low}, {high}], got {_show(v)}")
        return int(v)
    open_low = kind == "positive"
    if high == math.inf:
        rng = f"> {low:g}" if open_low else ("" if low == -math.inf else f"≥ {low:g}")
    else:
        rng = f"in {'(' if open_low else '['}{low:g}, {high:g}]"
    if (
        is_bool
        or not isinstance(v, numbers.Real)
        or not math.isfinite(v)
        or (v <= low if open_low else v < low)
        or v > high
    ):
        raise StructPriorError(f"task field {name} must be a finite number {rng}".rstrip() + f", got {_show(v)}")
    return float(v)


def _check_names(overrides: Mapping) -> None:
    known = {f.name for f in fields(TaskConfig)}
    unknown = [str(k) for k in overrides if k not in known]
    if unknown:
        raise StructPriorError(
            f"unknown task field{'s' if len(unknown) > 1 else ''} {printable(', '.join(sorted(unknown)), 200)}; "
            f"known: {', '.join(sorted(known))}"
        )


def configure(config: TaskConfig | Mapping | None, overrides: Mapping, task: str | None = None) -> TaskConfig:
    """An env's task: the named ``task`` (a key of :data:`TASKS`) or ``config`` (a TaskConfig, a dict of
    its fields, or None for the paper's), with field ``overrides``, every field checked. ``variant``
    is not an override: it picks only the observation, and the tracking observation with the paper's
    reward (or the reverse) is no task anyone measured; a task is named whole."""
    if task is not None:
        if config is not None:
            raise StructPriorError("give the task by name (task=...) or as config=..., not both")
        config = make_task(task)
    if "variant" in overrides:
        raise StructPriorError(
            f"variant={_show(overrides['variant'])} alone changes the observation but not the reward; "
            f"name the whole task instead: task='{overrides['variant']}' (train, evaluate, --set: use --task NAME)"
        )
    if config is None:
        config = TaskConfig()
    elif isinstance(config, Mapping):
        config = TaskConfig.from_dict(config)
    elif not isinstance(config, TaskConfig):
        raise StructPriorError(
            f"config must be a TaskConfig, a dict of its fields or None, got {type(config).__name__}"
        )
    _check_names(overrides)
    return replace(config, **overrides) if overrides else config


# --- observation -------------------------------------------------------------------------------
class Snapshot(NamedTuple):
    """What a simulator knows after a reset or a step (arrays: numpy (…) or torch (E, …))."""

    q: Any  # joint angles, rad
    qd: Any  # joint velocities, rad/s
    p_ee: Any  # end-effector position, m
    goal: Any  # target position, m
    p0: Any  # end-effector position at the episode start, m
    t: Any  # control steps taken in this episode (int or (E,) tensor)
    a_prev: Any = None  # the last applied (clipped) action, rad/s; zeros after a reset
    path: Any = None  # the episode's reference p_ref(0…T) (T+1, 3) or (E, T+1, 3); None: the line p_0 → goal


def column(x, like):
    """A per-arm scalar (a number, or (E,) for E arms) as a (…, 1) array matching ``like``'s batch shape."""
    if isinstance(like, torch.Tensor):
        return torch.as_tensor(x, dtype=like.dtype, device=like.device).reshape(*like.shape[:-1], 1)
    return np.reshape(np.asarray(x, dtype=like.dtype), (*like.shape[:-1], 1))


@dataclass(frozen=True)
class FieldDef:
    size: Callable[[int, TaskConfig], int]  # of the joint count N and the task (0: not in the observation)
    unit: str
    meaning: str
    value: Callable[[Snapshot, TaskConfig], Any]


FIELDS: dict[str, FieldDef] = {
    "q": FieldDef(lambda n, c: n, "rad", "joint angles, chain order", lambda s, c: s.q),
    "qd": FieldDef(
        lambda n, c: n, "rad/s", "joint velocities (PyBullet: measured; twin: (q_t − q_{t−1})/Δt)", lambda s, c: s.qd
    ),
    "p_ee": FieldDef(lambda n, c: 3, "m", "end-effector position in the base frame", lambda s, c: s.p_ee),
    "goal": FieldDef(lambda n, c: 3, "m", "target position g in the base frame", lambda s, c: s.goal),
    "phase": FieldDef(lambda n, c: 1, "1", "episode phase t / T (T = reference horizon)", lambda s, c: _phase(s, c)),
    "ref_err": FieldDef(
        lambda n, c: 3,
        "cm",
        "p_ref(t+1) − p_ee: the point the next reward measures, from the end-effector",
        lambda s, c: 100.0 * (_next_reference(s, c) - s.p_ee),
    ),
    "a_prev": FieldDef(lambda n, c: n, "rad/s", "the previous (applied) action", lambda s, c: s.a_prev),
    "preview": FieldDef(
        lambda n, c: 3 * c.preview,
        "cm",
        "p_ref(t+1+k·stride) − p_ee, k = 1…K (task preview = K, preview_stride): the path ahead",
        lambda s, c: _preview(s, c),
    ),
}

VARIANT_FIELDS: dict[str, tuple[str, ...]] = {
    "paper": ("q", "qd", "p_ee", "goal"),
    "tracking": ("q", "qd", "p_ee", "goal", "phase", "ref_err", "a_prev", "preview"),
}

TASKS = {
    "paper": TaskConfig(),
    # a DLS tracker scores ≈ +190 per episode here, a greedy goal-seeker < 0 (tests/test_tracking_task.py)
    "tracking": TaskConfig(
        variant="tracking",
        w_goal=0.0,
        w_success=0.0,
        w_track=1.0,
        track_exp_scale=50.0,
        w_track_lin=1.0,
        w_smooth=0.1,
    ),
}


def _phase(s: Snapshot, c: TaskConfig):
    return column(s.t / c.reference_horizon, s.p_ee)


def _next_reference(s: Snapshot, c: TaskConfig):
    return reference_at(s, c, s.t + 1)


def reference_at(s: Snapshot, c: TaskConfig, t):
    """p_ref(t) of each arm (t: int or (E,) steps): the episode's path, or the line p_0 → goal."""
    if s.path is None:
        return reference_point(s.p0, s.goal, column(t, s.p_ee), c.reference_horizon)
    return path_point(s.path, t)


def path_point(path, t):
    """Row min(t, T) of a path (T+1, 3), or of each arm's (E, T+1, 3) at its own t (E,)."""
    last = path.shape[-2] - 1
    if isinstance(path, torch.Tensor):
        idx = torch.as_tensor(t, device=path.device).clamp(0, last).long()
        return path[torch.arange(path.shape[0], device=path.device), idx] if path.dim() == 3 else path[idx]
    if path.ndim == 3:
        return path[np.arange(path.shape[0]), np.clip(np.asarray(t), 0, last)]
    return path[min(max(int(t), 0), last)]


def _preview(s: Snapshot, c: TaskConfig):
    ahead = [100.0 * (reference_at(s, c, s.t + 1 + k * c.preview_stride) - s.p_ee) for k in range(1, c.preview + 1)]
    return torch.cat(ahead, dim=-1) if isinstance(s.p_ee, torch.Tensor) else np.concatenate(ahead, axis=-1)


def make_task(name: str = "paper", **overrides) -> TaskConfig:
    """A named task variant, with field overrides (``make_task("paper", episode_steps=100)``)."""
    if not isinstance(name, str) or name not in TASKS:
        raise StructPriorError(f"unknown task {_show(name)}; known: {', '.join(TASKS)}")
    return configure(TASKS[name], overrides)


def observation_layout(cfg: TaskConfig, n: int) -> ObsLayout:
    """The named observation layout of a task variant for an N-joint arm."""
    return ObsLayout(
        tuple(ObsField(f, FIELDS[f].size(n, cfg), FIELDS[f].unit, FIELDS[f].meaning) for f in present(cfg))
    )


def observation_table() -> str:
    """Every observation field of every task as one Markdown table (field, size with N the chain's
    joints, unit, meaning, tasks): README's, generated here so that it cannot drift (tests/test_readme.py)."""
    rows = ["| field | size | unit | meaning | tasks |", "|---|---|---|---|---|"]
    for f in dict.fromkeys(f for fs in VARIANT_FIELDS.values() for f in fs):
        spec, big = FIELDS[f], 10**6  # a size that grows with n is N's
        size = spec.size(big, TaskConfig())
        size = "N" if size == big else "3K" if f == "preview" else str(size)
        tasks = ", ".join(v for v, fs in VARIANT_FIELDS.items() if f in fs)
        rows.append(f"| `{f}` | {size} | {spec.unit} | {spec.meaning} | {tasks} |")
    return "\n".join(rows)


def present(cfg: TaskConfig) -> tuple[str, ...]:
    """The variant's fields that this task's settings give a size (preview only with preview > 0)."""
    return tuple(f for f in VARIANT_FIELDS[cfg.variant] if FIELDS[f].size(1, cfg) > 0)


def observe(cfg: TaskConfig, snap: Snapshot):
    """The float32 observation: the variant's fields, concatenated in layout order."""
    parts = [FIELDS[f].value(snap, cfg) for f in present(cfg)]
    if isinstance(snap.q, torch.Tensor):
        return torch.cat(parts, dim=-1).float()
    return np.concatenate(parts).astype(np.float32)


# --- reference -----------------------------------------------------------------------------------
def reference_point(p0, goal, t, horizon: int):
    """p_ref(t) = p_0 + min(t/T, 1)(g − p_0). ``t``: int, or a float tensor (E, 1) for E arms."""
    if isinstance(t, torch.Tensor) or np.ndim(t) > 0:
        frac = _xp(p0).clip(t / horizon, 0.0, 1.0)
    else:  # one arm, an int step: plain floats (numpy's scalar clip costs microseconds per step)
        frac = min(max(t / horizon, 0.0), 1.0)
    return p0 + frac * (goal - p0)
