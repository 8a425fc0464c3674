"""A study's grid and its trials, as files: the grid (flags or a JSON/TOML file, checked whole),
the trial plan (one ``train`` run directory per grid point), ``study.json`` and each trial's
``study_eval.json`` read back (untrusted: every name checked to stay inside the study). No Ray, no
torch: ``tools.study`` runs the plan, ``tools.aggregate`` reads it.
"""

from __future__ import annotations

import json
import os
import re
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from itertools import product
from pathlib import Path

import robots
from agents.runlog import read_json
from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write_text

# torch, the actors and the task (agents, envs, tools.config) are imported where needed, so a Ray
# worker that only waits on its trial's child process stays small

STUDY_FILE = "study.json"
SCHEMA = "structprior.study"
VERSION = 1
STOP_FILE = ".stop"
EVAL_NAME = "study_eval.json"  # written into a finished trial's run directory by tools.study_eval
EVAL_SCHEMA = "structprior.study_eval"
EVAL_VERSION = 1
ACTOR_NAMES = ("mlp", "gnn", "transformer", "gt")  # agents.actors.ACTORS (checked in StudyGrid.checked)
# rough relative cost of one step, for submitting the longest trials first (RESULTS.md, bench_actors)
COST = {"mlp": 1.0, "gnn": 2.0, "transformer": 4.0, "gt": 6.0}
ROOT = Path(__file__).resolve().parents[1]


# --- the grid ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StudyGrid:
    """What a study trains: the axes of the grid and the settings every trial shares.

    ``None`` for a schedule field keeps the preset's value; ``set`` holds ``train --set`` overrides
    (bare or dotted config keys, JSON values); ``stability_episodes`` defaults to eval_episodes.
    """

    actors: tuple[str, ...] = ACTOR_NAMES
    seeds: tuple[int, ...] = (0,)
    robots: tuple[str, ...] = ("iiwa",)
    tasks: tuple[str, ...] = ("tracking",)
    algos: tuple[str, ...] = ("td3",)
    preset: str = "twin"  # the study's recipe (tools.config.PRESETS): TD3 in the twin, 16 envs
    sim: str | None = None  # None: the preset's (a SHAC trial always trains in the twin)
    num_envs: int | None = None  # None: the preset's
    device: str = "cpu"  # trials run where Ray gives them resources: CPUs unless --gpus-per-trial
    steps: int | None = None
    warmup: int | None = None
    batch_size: int | None = None
    eval_every: int | None = None
    eval_episodes: int | None = None
    checkpoint_every: int | None = None
    set: dict = field(default_factory=dict)
    stability_episodes: int | None = None
    paths: int = 3
    # the targets of each trial's final evaluation, which the aggregate reports: validation (what
    # choices are made on) or test (a result's final report; the study logs each use, issue 26)
    targets: str = "validation"

    AXES = ("actors", "seeds", "robots", "tasks", "algos")

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if k in self.AXES else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict, where: str = "the study grid") -> StudyGrid:
        if not isinstance(d, dict):
            raise StructPriorError(f"{where} must be a table of settings, got {type(d).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = [str(k) for k in d if k not in known]
        if unknown:
            raise StructPriorError(f"{where}: unknown setting '{printable(unknown[0], 80)}'; known: {', '.join(known)}")
        vals = {}
        for k, v in d.items():
            if k in cls.AXES:
                if isinstance(v, str | int) and not isinstance(v, bool):
                    v = [v]
                if not isinstance(v, list | tuple):
                    raise StructPriorError(f"{where}: {k} must be a list, got {printable(repr(v), 80)}")
                v = tuple(v)
            if k == "set":
                v = _sets(v, where)
            vals[k] = v
        return cls(**vals).checked()

    def checked(self) -> StudyGrid:
        """Every field's type and range; the axes non-empty, known and without repeats."""
        from agents.actors import ACTORS
        from envs.task import TASKS
        from tools.config import PRESETS, SIMS

        for k in self.AXES:
            v = getattr(self, k)
            if not v:
                raise StructPriorError(f"empty grid: no {k} given; a study needs at least one of each of "
                                       f"{', '.join(self.AXES)}")  # fmt: skip
            want = int if k == "seeds" else str
            bad = [x for x in v if not isinstance(x, want) or isinstance(x, bool)]
            if bad:
                raise StructPriorError(f"{k} must be {'integers' if want is int else 'names'}, "
                                       f"got {printable(repr(bad[0]), 80)}")  # fmt: skip
            if len(set(v)) != len(v):
                raise StructPriorError(f"{k} lists {next(x for x in v if v.count(x) > 1)!r} twice")
        choices = {"actors": tuple(ACTORS), "tasks": tuple(TASKS), "algos": available_algos()}
        for k, known in choices.items():
            for x in getattr(self, k):
                if x not in known:
                    raise StructPriorError(f"unknown {k[:-1]} '{printable(x, 80)}'; known: {', '.join(known)}")
        for s in self.seeds:
            if not 0 <= s < 2**63:
                raise StructPriorError(f"seeds must be integers in [0, 2^63), got {s}")
        for k in ("preset", "sim", "device"):
            if not isinstance(getattr(self, k), str) and not (k == "sim" and self.sim is None):
                raise StructPriorError(f"{k} must be a name, got {printable(repr(getattr(self, k)), 80)}")
        if self.preset not in PRESETS:
            raise StructPriorError(f"unknown preset '{printable(str(self.preset), 80)}'; known: {', '.join(PRESETS)}")
        if self.sim is not None and self.sim not in SIMS:
            raise StructPriorError(f"unknown sim '{printable(str(self.sim), 80)}'; known: {', '.join(SIMS)}")
        if self.device not in ("cpu", "cuda") and not str(self.device).startswith("cuda:"):
            raise StructPriorError(f"device must be cpu, cuda or cuda:N, got '{printable(str(self.device), 80)}'")
        for k in ("num_envs", "steps", "warmup", "batch_size", "eval_every", "eval_episodes", "checkpoint_every",
                  "stability_episodes", "paths"):  # fmt: skip
            v = getattr(self, k)
            if v is None and k != "paths":
                continue
            low = 0 if k in ("warmup", "paths") else 1
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise StructPriorError(f"{k} must be an integer ≥ {low}, got {printable(repr(v), 80)}")
        if not isinstance(self.set, dict):
            raise StructPriorError("set must be a table of config overrides")
        for key in self.set:
            owner = GRID_KEYS.get(str(key).rpartition(".")[2])
            if owner:
                raise StructPriorError(f"set {printable(str(key), 80)}=… would override the grid's {owner} for every "
                                       f"trial (trial names would lie); give --{owner.replace('_', '-')} instead")  # fmt: skip
        if self.targets not in ("validation", "test"):
            raise StructPriorError(f"targets must be validation or test, got {printable(repr(self.targets), 80)}")
        if self.stability_episodes is not None and self.stability_episodes > 10_000:
            raise StructPriorError(f"stability_episodes must be at most 10000 (as evaluate's episodes), "
                                   f"got {self.stability_episodes}")  # fmt: skip
        return self


# --set keys that name what the grid itself sets (bare, or after a dot: task.variant)
GRID_KEYS = {"seed": "seeds", "robot": "robots", "actor": "actors", "algo": "algos", "variant": "tasks",
             "preset": "preset", "sim": "sim", "num_envs": "num_envs", "device": "device", "total_steps": "steps",
             "warmup_steps": "warmup", "batch_size": "batch_size", "eval_every": "eval_every",
             "eval_episodes": "eval_episodes", "checkpoint_every": "checkpoint_every"}  # fmt: skip


def _sets(v, where: str) -> dict:
    """``set``: a table {key: value} or a list of "KEY=VALUE" strings (as ``train --set``)."""
    if isinstance(v, dict):
        for k, x in v.items():
            try:  # a TOML date or time is no config value: every --set value is JSON
                json.dumps(x, allow_nan=False)
            except (TypeError, ValueError, RecursionError):
                raise StructPriorError(f"{where}: set {printable(str(k), 80)} = {printable(repr(x), 80)} is not a "
                                       "config value (a number, string, boolean or list of them)") from None  # fmt: skip
        return {str(k): x for k, x in v.items()}
    if isinstance(v, list | tuple):
        from tools.config import parse_sets  # the driver's side (imports torch)

        return parse_sets(v, f"{where}: set")
    raise StructPriorError(f"{where}: set must be a table or a list of KEY=VALUE, got {type(v).__name__}")


def load_grid_file(path: str | Path) -> dict:
    """The settings of a study config file: JSON (``.json``) or TOML (anything else)."""
    p = Path(path)
    try:
        if not p.is_file():
            raise StructPriorError(f"study config {p} is not a file")
        if p.stat().st_size > 2**20:
            raise StructPriorError(f"study config {p} is over 1 MiB; it is a small table of settings")
        text = p.read_text()
    except OSError as exc:
        raise StructPriorError(f"cannot read study config {p}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise StructPriorError(f"study config {p} is not UTF-8 text") from None
    try:
        d = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, RecursionError) as exc:
        kind = "JSON" if p.suffix.lower() == ".json" else "TOML"
        raise StructPriorError(f"study config {p} is not valid {kind}: {str(exc).splitlines()[0]}") from None
    if not isinstance(d, dict):
        raise StructPriorError(f"study config {p} must hold a table of settings, got {type(d).__name__}")
    return d


def available_algos() -> tuple[str, ...]:
    """The algorithms ``train`` offers: its ``--algo`` choices once it has that flag, else TD3 alone."""
    from tools.train import parser

    for action in parser()._actions:
        if "--algo" in action.option_strings:
            return tuple(action.choices or ("td3",))
    return ("td3",)


# --- trials -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trial:
    name: str
    robot: str  # as given to train --robot
    robot_name: str
    task: str
    algo: str
    actor: str
    seed: int
    run_dir: str  # absolute
    config: dict  # the run's whole config (RunConfig.to_dict), written as its config.json when it starts
    total_steps: int
    eval_episodes: int
    stability_episodes: int
    paths: int
    targets: str = "validation"

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def _robot_arg(name: str) -> tuple[str, str]:
    """(what train gets, the name in trial names): a registered name, or a URDF made absolute."""
    if name in robots.names():
        return name, name
    p = Path(name)
    if p.is_file():
        stem = "".join(c if c.isalnum() or c in "-_" else "_" for c in p.stem) or "robot"
        return str(p.resolve()), stem
    raise StructPriorError(f"robot '{printable(name, 80)}' is neither a registered robot "
                           f"({', '.join(robots.names())}) nor a URDF file")  # fmt: skip


# the grid's schedule fields and the config keys they set (warm-up and batch size are TD3's only)
GRID_SCHEDULE = {"steps": "total_steps", "warmup": "td3.warmup_steps", "batch_size": "td3.batch_size",
                 "eval_every": "eval_every", "eval_episodes": "eval_episodes", "checkpoint_every": "checkpoint_every"}  # fmt: skip


def trial_overrides(grid: StudyGrid, algo: str, seed: int) -> dict:
    """The config keys one trial sets beyond its robot, actor, task and algorithm: its seed, the
    grid's schedule and ``set`` (TD3's keys left out of a SHAC trial, which does not read them)."""
    from tools.config import split_overrides

    over = {"seed": seed}
    for flag, key in GRID_SCHEDULE.items():
        if getattr(grid, flag) is not None and not (algo == "shac" and flag in ("warmup", "batch_size")):
            over[key] = getattr(grid, flag)
    return over | {k: v for k, v in grid.set.items() if not (algo == "shac" and split_overrides({k: v})[1]["td3"])}


def plan(study_dir: Path, grid: StudyGrid) -> list[Trial]:
    """Every trial of the grid with its whole config, made as ``train`` makes a new run's
    (``tools.trainer.make_config``) and checked before anything runs (one line on bad input)."""
    from tools.trainer import make_config

    study_dir = Path(study_dir).absolute()
    trials, names = [], set()
    checked: dict[tuple, object] = {}
    for robot, task, algo, actor, seed in product(grid.robots, grid.tasks, grid.algos, grid.actors, grid.seeds):
        robot_arg, robot_name = _robot_arg(robot)
        name = f"{robot_name}_{task}_{algo}_{actor}_seed{seed}"
        if name in names:
            raise StructPriorError(f"two trials would both be named {name} (two robots of one file name?)")
        names.add(name)
        key = (robot, task, algo, actor)
        if key not in checked:  # seeds change nothing else: one full check per combination
            try:
                checked[key] = make_config(robot_arg, actor, preset_name=grid.preset, algo=algo, task=task,
                                           sim="kinematic" if algo == "shac" else grid.sim,  # SHAC: the twin only
                                           num_envs=grid.num_envs, device=grid.device,
                                           overrides=trial_overrides(grid, algo, seed))  # fmt: skip
            except StructPriorError as exc:
                raise StructPriorError(f"trial {name}: {exc}") from None
        cfg = replace(checked[key], seed=seed)
        trials.append(
            Trial(name, robot_arg, robot_name, task, algo, actor, seed, str(study_dir / "trials" / name), cfg.to_dict(),
                  cfg.total_steps, cfg.eval_episodes, grid.stability_episodes or cfg.eval_episodes, grid.paths,
                  grid.targets)
        )  # fmt: skip
    return trials


def read_eval(run_dir: Path) -> dict | None:
    """``study_eval.json`` of a run, or None when missing or unreadable (it is made again then)."""
    d = read_json(Path(run_dir) / EVAL_NAME)
    ok = isinstance(d, dict) and d.get("schema") == EVAL_SCHEMA and d.get("version") == EVAL_VERSION
    return d if ok and isinstance(d.get("final"), dict) else None


TRIAL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")  # what plan() names: ROBOT_TASK_ALGO_ACTOR_seedS


def trial_dir(study_dir: Path, name) -> Path:
    """STUDY/trials/NAME for a trial name read from a file, checked: a name plan() could give, and a
    real folder inside the study (a symlink there would lead reads and writes out of it)."""
    if not isinstance(name, str) or not TRIAL_NAME.fullmatch(name) or ".." in name:
        raise StructPriorError(f"{Path(study_dir) / STUDY_FILE} names a trial {printable(repr(name), 80)}, which is "
                               "no trial name; the file was edited: restore it, or run the study again")  # fmt: skip
    for p in (Path(study_dir) / "trials", Path(study_dir) / "trials" / name):
        if p.is_symlink():
            raise StructPriorError(f"{p} is a symlink; a study's trials live inside it: remove the link")
    return Path(study_dir) / "trials" / name


def trial_done(trial: Trial) -> bool:
    ev = read_eval(Path(trial.run_dir))
    return ev is not None and ev.get("trial") == trial.name and ev.get("step") == trial.total_steps


# --- the study directory ----------------------------------------------------------------------------
def check_study_dir(study_dir: Path, create: bool = True) -> None:
    for parent in reversed(study_dir.absolute().parents):
        if parent.exists() and not parent.is_dir():
            raise StructPriorError(f"study directory {study_dir} lies under {parent}, which is a file")
    if os.path.lexists(study_dir) and not study_dir.is_dir():
        raise StructPriorError(f"study directory {study_dir} is a file, not a folder; pick another path")
    if not create:
        return
    try:
        for sub in ("trials", "logs"):
            (study_dir / sub).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StructPriorError(f"cannot create study directory {study_dir}: {exc.strerror}") from None


def read_study_file(study_dir: Path) -> StudyGrid | None:
    path = study_dir / STUDY_FILE
    if not os.path.lexists(path):
        return None
    try:
        d = json.loads(path.read_text())
        if not isinstance(d, dict) or d.get("schema") != SCHEMA:
            raise ValueError("not a study file")
        return StudyGrid.from_dict(d["grid"], where=str(path))
    except (OSError, ValueError, KeyError, TypeError, RecursionError) as exc:
        raise StructPriorError(f"{path} is not a readable study file ({printable(str(exc), 200)}); "
                               "fix or remove it, or pick another study directory") from None  # fmt: skip


def settle_grid(study_dir: Path, given: StudyGrid | None) -> StudyGrid:
    """The grid of this study: the one given (checked against study.json), or study.json's."""
    stored = read_study_file(study_dir)
    if given is None and stored is None:
        raise StructPriorError(f"{study_dir} holds no study yet ({STUDY_FILE}); give the grid (--actors, --seeds, "
                               "..., or --config FILE)")  # fmt: skip
    if given is not None and stored is not None and given != stored:
        a, b = given.to_dict(), stored.to_dict()
        k = next(k for k in a if a[k] != b[k])
        raise StructPriorError(
            f"{study_dir} holds a study with other settings ({k}: {printable(json.dumps(b[k]), 120)} there, "
            f"{printable(json.dumps(a[k]), 120)} here); re-run it with its own settings (or `study {study_dir}` "
            "alone), or pick another study directory"
        )
    return given or stored


def write_study_file(study_dir: Path, grid: StudyGrid, trials: list[Trial]) -> None:
    doc = {"schema": SCHEMA, "version": VERSION, "grid": grid.to_dict(), "trials": [t.name for t in trials]}
    atomic_write_text(study_dir / STUDY_FILE, json.dumps(doc, indent=1))


# --- one trial, inside a Ray worker -----------------------------------------------------------------
