"""One run's whole configuration, and the presets.

A :class:`RunConfig` is what ``config.json`` records: robot (and the exact :class:`RobotSpec` it
resolved to), actor, task variant with every task constant, network sizes, TD3 and schedule
settings. Presets (``train --preset``; each a whole RunConfig, below):

- ``track`` (the default): the fastest recipe measured for tracking — GT by SHAC in the kinematic
  twin with no value function (h = 8, actor lr 2·10⁻⁴, 100k steps) on the ``tracking`` task; about
  two minutes on one CPU core (RESULTS.md, default_train).
- ``paper``: Tables 1–2 verbatim (500k steps, 25k warm-up, batch 512, lr 1e-5, τ = 0.003) on the
  paper's task and, on the iiwa, the paper's printed prior constants (prior preset ``paper``).
- ``quick``: TD3 for a 2-core CPU — 60k steps, 2k warm-up, batch 128, lr 1e-3 (at 1e-5, 30k updates
  barely move the networks; 1e-3 beat 3e-4 in our MLP trials), τ = 0.005, one update per two
  transitions, and a penalty 10⁻² mean(u²) on the actor's pre-tanh output u (at lr 1e-3 the paper's
  loss can trap GT in one saturated action for every state; method §5); network sizes stay the
  paper's; prior from the URDF (prior preset ``urdf``).

Two training algorithms (``algo``): ``td3`` (method §5; PyBullet or the twin) and ``shac``
(method §9; through the twin's gradients, so ``sim`` must be ``kinematic``). The run's length is
``total_steps`` environment transitions for either (a SHAC run ends at the first window boundary
at or past it, h·E transitions per window); TD3 reads ``td3.*``, SHAC ``shac.*``. ``init_from`` records the run whose actor a run started
from (``train --init-from``): ``{"run", "step", "sha256"}`` of that checkpoint, and ``"critic": true``
when a SHAC run also took the source's value critic and observation statistics (SHAC from SHAC).

``prior = "auto"`` resolves, when a run is created, to ``paper`` for the paper preset on the iiwa
(the only arm the paper's constants describe) and to ``urdf`` otherwise; config.json records the
resolved value.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from agents.actors import ACTORS, AGNOSTIC_ACTORS
from agents.config import (
    COUNT,
    NetConfig,
    Range,
    SHACConfig,
    TD3Config,
    allowed_values,
    build_dataclass,
    check_fields,
    ranges,
    setting,
)
from envs.task import TaskConfig, configure, make_task
from structprior.errors import StructPriorError, printable
from structprior.prior import PRESETS as PRIOR_PRESETS

SIMS = ("pybullet", "kinematic")
ALGOS = ("td3", "shac")
PRESET_NAMES = ("track", "quick", "twin", "paper")
DEFAULT_PRESET = "track"  # what `train` trains when no --preset is given
# a SHAC window's graph holds every step of every env: GT's whole run peaks at 3.9 GiB resident with
# h·E = 16,384 (h 256 × E 64) and 7.7 GiB with 32,768 (AMD EPYC, 2026-12-20). 16,384 is 8.5× the
# largest window any recipe here uses (h 32 × E 60) and bounds memory before the run starts (issue 30)
MAX_SHAC_WINDOW = 16_384
DEVICE = re.compile(r"cpu|cuda(:\d+)?")


def robot_names(robot: str) -> list[str]:
    """The entries of a ``--robot`` value: comma-separated names or URDF paths; a value that is an
    existing file is one URDF, commas in its name and all."""
    if Path(robot).is_file():
        return [robot]
    return [r.strip() for r in robot.split(",")]


@dataclass(frozen=True)
class RunConfig:
    robot: str = setting("iiwa", "a registered name or URDF path, comma-separated for ugt")  # the arm(s) to train on
    # the policy network: the paper's four (method §3–4), or ugt, the robot-agnostic GT (§11; ugt-task commands the hand)
    actor: str = setting("gt", (*ACTORS, *AGNOSTIC_ACTORS))
    algo: str = setting("td3", ALGOS)  # learner: TD3 (method §5) or SHAC through the twin's gradients (§9)
    # the named recipe a run starts from (PRESETS): track (SHAC), quick (TD3), twin (TD3 in the twin), paper
    preset: str = setting("paper", PRESET_NAMES)
    seed: int = setting(0, Range(0, 2**63 - 1))  # seeds networks, exploration, targets drawn in training and the twin
    device: str = setting("cpu", "cpu, cuda or cuda:N")  # torch device of the networks (and of the twin)
    # training simulator: "pybullet" (E PyBullet envs) or "kinematic" (the twin; what train picks for shac and ugt)
    sim: str = setting("pybullet", SIMS)
    num_envs: int = setting(1, Range(1, 4096))  # E: environments stepped together
    compile: bool = False  # torch.compile actor, critics and (twin) the env step
    prior: str = setting("auto", ("auto", *PRIOR_PRESETS))  # prior preset: "urdf", "paper" or "auto" (module docstring)
    eval_every: int = setting(10_000, COUNT)  # transitions between held-out evaluations (always in PyBullet)
    # training seconds between held-out evaluations (evaluations not counted); when > 0 it replaces eval_every,
    # so learners of different step rates are evaluated at the same interval of training time (issue 26)
    eval_every_s: float = setting(0.0, Range(0, 10**6))
    eval_episodes: int = setting(20, Range(1, 10_000))  # held-out targets per evaluation (reset(seed=1_000_000 + i))
    checkpoint_every: int = setting(10_000, COUNT)  # transitions between checkpoints (at the next checkpointable step)
    # the run's length in environment transitions, any learner (SHAC: to its window's end)
    total_steps: int = setting(500_000, Range(1, 10**12))
    net: NetConfig = field(default_factory=NetConfig)  # network sizes (net.*)
    td3: TD3Config = field(default_factory=TD3Config)
    task: TaskConfig = field(default_factory=TaskConfig)
    shac: SHACConfig = field(default_factory=SHACConfig)
    init_from: dict | None = None  # {"run", "step", "sha256"} of the checkpoint whose actor this run started from
    robot_spec: dict | list | None = None  # the resolved RobotSpec(s) (RobotSpec.to_dict), filled when a run is made

    def __post_init__(self):
        """Every field checked here, however the config was made (preset, --set, config.json)."""
        check_fields(self)
        if not self.robot:
            raise StructPriorError("robot is empty; give a registered robot name or a URDF path")
        if not DEVICE.fullmatch(self.device):
            raise StructPriorError(f"unknown device '{self.device}'; use cpu, cuda or cuda:N")
        for name, cls in (("net", NetConfig), ("td3", TD3Config), ("task", TaskConfig), ("shac", SHACConfig)):
            if not isinstance(getattr(self, name), cls):
                raise StructPriorError(f"{name} must be a {cls.__name__}, got {type(getattr(self, name)).__name__}")
        if self.algo == "shac" and self.sim != "kinematic":
            raise StructPriorError("algo shac learns through the twin's gradients: use sim kinematic (--sim kinematic)")
        if self.algo == "shac" and self.shac.horizon * self.num_envs > MAX_SHAC_WINDOW:
            raise StructPriorError(
                f"a SHAC window of shac.horizon × num_envs = {self.shac.horizon} × {self.num_envs} transitions keeps "
                f"all of them in one autograd graph; at most {MAX_SHAC_WINDOW:,} (lower shac.horizon or --num-envs)"
            )
        if self.init_from is not None and not (
            isinstance(self.init_from, dict)
            and set(self.init_from) in ({"run", "step", "sha256"}, {"run", "step", "sha256", "critic"})
            and self.init_from.get("critic", False) in (True, False)
        ):
            raise StructPriorError('init_from must be null or {"run", "step", "sha256"[, "critic"]} (written by --init-from)')
        several = len(robot_names(self.robot)) > 1
        if several and self.actor not in AGNOSTIC_ACTORS:
            raise StructPriorError(f"several robots ({self.robot}) need a robot-agnostic actor: --actor ugt or ugt-task")
        spec = self.robot_spec
        if isinstance(spec, list):
            if not several or not spec or not all(isinstance(x, dict) for x in spec):
                raise StructPriorError("robot_spec is a list only for several robots, one JSON object each")
        elif spec is not None and not isinstance(spec, dict):
            raise StructPriorError(f"robot_spec must be a JSON object, got {type(spec).__name__}")

    def to_dict(self) -> dict:
        return asdict(self) | {"shac": self.shac.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> RunConfig:
        if not isinstance(d, dict):
            raise StructPriorError(f"a run config is a JSON object, got {type(d).__name__}")
        d = dict(d)
        missing = [k for k in ("net", "td3", "task") if not isinstance(d.get(k), dict)]
        if missing:
            raise StructPriorError(f"the {', '.join(missing)} section is missing or not a JSON object")
        if "total_steps" in d["td3"] and "total_steps" not in d:  # runs made before the length was its own field
            d["td3"] = dict(d["td3"])
            d["total_steps"] = d["td3"].pop("total_steps")
        sub = {
            "net": build_dataclass(NetConfig, d.pop("net")),
            "td3": build_dataclass(TD3Config, d.pop("td3")),
            "task": TaskConfig.from_dict(d.pop("task")),  # TaskConfig checks its own fields
        }
        if "shac" in d:  # runs made before SHAC have no section: the defaults, unused by TD3
            if not isinstance(d["shac"], dict):
                raise StructPriorError("the shac section is not a JSON object")
            try:
                sub["shac"] = SHACConfig.from_dict(d.pop("shac"))
            except (TypeError, ValueError) as exc:
                raise StructPriorError(str(exc)) from None
        return build_dataclass(cls, d | sub)


RUN_RANGES = ranges(RunConfig)
CHOICES = {k: v for k, v in allowed_values(RunConfig).items() if isinstance(v, tuple)}


_QUICK_TD3 = TD3Config(
    warmup_steps=2_000,
    batch_size=128,
    buffer_size=200_000,
    actor_lr=1e-3,
    critic_lr=1e-3,
    tau=0.005,
    train_every=2,
    preact_reg=1e-2,  # keeps a saturated actor able to turn (method §5): all four actors alike
)

_QUICK = {"prior": "urdf", "eval_every": 5_000, "eval_episodes": 10, "checkpoint_every": 5_000,
          "total_steps": 60_000, "td3": _QUICK_TD3}  # fmt: skip

PRESETS = {
    "paper": RunConfig(),
    "quick": RunConfig(preset="quick", **_QUICK),
    # the study's recipe (README, RESULTS.md study_*): quick's TD3 in the twin, 16 envs, tracking task
    "twin": RunConfig(preset="twin", **_QUICK, sim="kinematic", num_envs=16, task=make_task("tracking")),
    # the fastest recipe measured for tracking (RESULTS.md shac_no_value, default_train): SHAC in the
    # twin with no value function — the exact gradient of each 8-step window's rewards (method §9,
    # "the tracking recipe") — on the tracking task; `--algo td3` on it is TD3 in the twin, quick's TD3
    "track": RunConfig(
        preset="track",
        algo="shac",
        sim="kinematic",
        num_envs=16,
        prior="urdf",
        eval_every=20_000,
        eval_episodes=20,
        checkpoint_every=20_000,
        total_steps=100_000,
        td3=_QUICK_TD3,
        task=make_task("tracking"),
        shac=SHACConfig(horizon=8, bootstrap_grad=0.0, critic_iterations=0, actor_lr=2e-4),
    ),
}
# what choosing SHAC (`--algo shac`) on a TD3 preset changes where not given: SHAC needs the twin,
# and a window is h·E transitions (16 · 16 = 256), so its schedule counts in larger steps
SHAC_ON_TD3 = {"sim": "kinematic", "num_envs": 16, "total_steps": 200_000, "eval_every": 20_000,
               "checkpoint_every": 20_000}  # fmt: skip

_SECTIONS = {"td3": TD3Config, "net": NetConfig, "task": TaskConfig, "shac": SHACConfig}


def split_overrides(overrides: dict) -> tuple[dict, dict[str, dict], dict]:
    """Route ``{key: value}`` to (run fields, {section: fields}, robot fields).

    Keys may be dotted (``td3.actor_lr``, ``task.w_goal``, ``robot.home``) or bare; a bare key goes
    to the one config that has a field of that name.
    """
    run_keys = {f.name for f in fields(RunConfig)} - set(_SECTIONS)
    run, sections, robot = {}, {s: {} for s in _SECTIONS}, {}
    for key, value in overrides.items():
        head, dot, tail = key.partition(".")
        if dot and head == "robot":
            robot[tail] = value
        elif dot and head in _SECTIONS:
            if tail not in {f.name for f in fields(_SECTIONS[head])}:
                moved = f"; the run's length is total_steps (--steps), not {key}" if tail == "total_steps" else ""
                raise StructPriorError(f"unknown config field '{key}'{moved}; `train --settings` lists every key")
            sections[head][tail] = value
        elif key in run_keys:
            run[key] = value
        else:
            owners = [s for s, cls in _SECTIONS.items() if key in {f.name for f in fields(cls)}]
            if not owners:
                raise StructPriorError(
                    f"unknown config field '{key}'; run fields: {', '.join(sorted(run_keys))}; "
                    "or td3.*, net.*, task.*, robot.* (see config.json of any run)"
                )
            sections[owners[0]][key] = value
    return run, sections, robot


def parse_sets(items, where: str = "--set") -> dict:
    """``--set actor_lr=1e-3 --set task.w_goal=0.5 --set robot.home=[...]``: any config field, JSON-typed
    (a value that is not JSON stays a string; the config's own checks then name what it must be).
    ``where`` names the source in errors (a study file's ``set`` list takes the same items)."""
    out = {}
    for item in items or []:
        key, sep, value = str(item).partition("=")
        if not sep or not key.strip():
            raise StructPriorError(f"{where} takes KEY=VALUE items, got '{printable(str(item), 80)}'")
        try:
            out[key.strip()] = json.loads(value)
        except (json.JSONDecodeError, RecursionError):
            out[key.strip()] = value
    return out


def preset(name: str, task_variant: str | None = None, **overrides) -> RunConfig:
    """The named preset with overrides (bare or dotted keys; ``robot.*`` keys are not accepted here)."""
    if name not in PRESETS:
        raise StructPriorError(f"unknown preset '{name}'; known: {', '.join(PRESETS)}")
    run, sections, robot = split_overrides(overrides)
    if robot:
        raise StructPriorError("robot.* overrides are resolved with the robot (tools.trainer.resolve_specs)")
    cfg = PRESETS[name]
    base_task = make_task(task_variant) if task_variant else cfg.task
    try:
        return replace(
            cfg,
            td3=replace(cfg.td3, **sections["td3"]),
            net=replace(cfg.net, **sections["net"]),
            task=configure(base_task, sections["task"]),  # the one check of task overrides
            shac=replace(cfg.shac, **sections["shac"]),
            **run,
        )
    except TypeError as exc:
        raise StructPriorError(f"bad config override: {exc}") from None
