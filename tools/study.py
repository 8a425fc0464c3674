"""`study STUDY_DIR`: a multi-seed grid of training runs on Ray, then aggregate statistics and figures.

    study runs/study --actors mlp gnn transformer gt --seeds 0 1 42 123 2025 --robots iiwa \\
        --tasks tracking --steps 8000 [--config study.toml] [--set KEY=VALUE ...] [--workers 2]

The grid is actors × seeds × robots × task variants × algorithms (``td3``, ``shac``: SHAC trials
always train in the twin and are not passed the grid's TD3-only --warmup/--batch-size), with one preset, schedule and ``--set`` overrides for all,
from flags or a small JSON/TOML file (flags win). Every trial is an ordinary ``train`` run
directory, ``STUDY_DIR/trials/ROBOT_TASK_ALGO_ACTOR_seedS`` (inspect, evaluate or ``train
--resume`` it alone), its output in ``STUDY_DIR/logs/NAME.log``; after training, ``tools.study_eval``
adds ``study_eval.json`` (per-episode metrics, stability study, paths). ``STUDY_DIR/study.json``
records the grid: running the same command again (or ``study STUDY_DIR`` alone) skips finished
trials and resumes interrupted ones exactly (``train --resume``); a different grid in the same
directory is refused. A failed trial is reported and the others go on (exit code 1 at the end);
Ctrl-C (or SIGTERM) asks every running trial to checkpoint and stop, keeps every finished trial,
and exits 130. Then ``tools.aggregate`` writes ``STUDY_DIR/aggregate/`` (rliable statistics, tables,
figures and the data behind them).

Trials run as Ray tasks, one per ``--cpus-per-trial`` CPUs (default 1; ``--gpus-per-trial`` for a
GPU share): a local Ray started in this process (``--workers`` CPUs, default all; dashboard off,
its logs in Ray's own temp folder, not forwarded here), or an existing cluster (``--address``,
whose nodes must see STUDY_DIR and this package at the same paths). Each task runs ``train`` in a
child process (one torch thread per CPU of the trial) that dies with its worker.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import logging
import math
import os
import re
import resource
import signal
import sys
import time
import tomllib
import uuid
from dataclasses import asdict, dataclass, field, fields, replace
from itertools import product
from pathlib import Path

import robots
from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write_text
from tools import reaper
from tools.common import check_reps, read_json, run_cli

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
    preset: str = "quick"
    sim: str = "kinematic"
    num_envs: int = 16
    device: str = "cpu"
    steps: int | None = None
    warmup: int | None = None
    batch_size: int | None = None
    eval_every: int | None = None
    eval_episodes: int | None = None
    checkpoint_every: int | None = None
    set: dict = field(default_factory=dict)
    stability_episodes: int | None = None
    paths: int = 3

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
            if not isinstance(getattr(self, k), str):
                raise StructPriorError(f"{k} must be a name, got {printable(repr(getattr(self, k)), 80)}")
        if self.preset not in PRESETS:
            raise StructPriorError(f"unknown preset '{printable(str(self.preset), 80)}'; known: {', '.join(PRESETS)}")
        if self.sim not in SIMS:
            raise StructPriorError(f"unknown sim '{printable(str(self.sim), 80)}'; known: {', '.join(SIMS)}")
        if self.device not in ("cpu", "cuda") and not str(self.device).startswith("cuda:"):
            raise StructPriorError(f"device must be cpu, cuda or cuda:N, got '{printable(str(self.device), 80)}'")
        for k in ("num_envs", "steps", "warmup", "batch_size", "eval_every", "eval_episodes", "checkpoint_every",
                  "stability_episodes", "paths"):  # fmt: skip
            v = getattr(self, k)
            if v is None and k not in ("num_envs", "paths"):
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
        if self.stability_episodes is not None and self.stability_episodes > 10_000:
            raise StructPriorError(f"stability_episodes must be at most 10000 (as evaluate's episodes), "
                                   f"got {self.stability_episodes}")  # fmt: skip
        return self


# --set keys that name what the grid itself sets (bare, or after a dot: td3.total_steps, task.variant)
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
        out = {}
        for item in v:
            key, sep, value = str(item).partition("=")
            if not sep or not key.strip():
                raise StructPriorError(f"{where}: set takes KEY=VALUE items, got '{printable(str(item), 80)}'")
            try:
                out[key.strip()] = json.loads(value)
            except (json.JSONDecodeError, RecursionError):
                out[key.strip()] = value
        return out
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
    argv: tuple[str, ...]  # train's arguments for a new run (without --threads)
    total_steps: int
    eval_episodes: int
    stability_episodes: int
    paths: int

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


def plan(study_dir: Path, grid: StudyGrid) -> list[Trial]:
    """Every trial of the grid, each config checked as ``train`` checks it (one line on bad input)."""
    from tools.config import split_overrides
    from tools.train import new_config, parser

    has_algo = any("--algo" in a.option_strings for a in parser()._actions)
    study_dir = Path(study_dir).absolute()
    trials, names = [], set()
    checked: dict[tuple, object] = {}
    for robot, task, algo, actor, seed in product(grid.robots, grid.tasks, grid.algos, grid.actors, grid.seeds):
        robot_arg, robot_name = _robot_arg(robot)
        name = f"{robot_name}_{task}_{algo}_{actor}_seed{seed}"
        if name in names:
            raise StructPriorError(f"two trials would both be named {name} (two robots of one file name?)")
        names.add(name)
        run_dir = study_dir / "trials" / name
        sim = "kinematic" if algo == "shac" else grid.sim  # SHAC learns through the twin only
        argv = ["--robot", robot_arg, "--actor", actor, "--task", task, "--preset", grid.preset,
                "--seed", str(seed), "--sim", sim, "--num-envs", str(grid.num_envs),
                "--device", grid.device, "--out", str(run_dir)]  # fmt: skip
        for flag in ("steps", "warmup", "batch_size", "eval_every", "eval_episodes", "checkpoint_every"):
            if algo == "shac" and flag in ("warmup", "batch_size"):  # TD3's settings; SHAC's are shac.*
                continue
            if getattr(grid, flag) is not None:
                argv += [f"--{flag.replace('_', '-')}", str(getattr(grid, flag))]
        for k, v in grid.set.items():
            if algo == "shac" and set(split_overrides({k: v})[1]["td3"]) - {"total_steps"}:
                continue  # TD3's settings, as its flags above, are not SHAC's
            argv += ["--set", f"{k}={json.dumps(v)}"]
        if has_algo:
            argv += ["--algo", algo]
        key = (robot, task, algo, actor)
        if key not in checked:  # seeds change nothing else: one full check per combination
            try:
                args = parser().parse_args(argv)
            except SystemExit:
                raise StructPriorError(f"trial {name}: train does not accept {' '.join(argv)}") from None
            try:
                checked[key] = new_config(args)
            except StructPriorError as exc:
                raise StructPriorError(f"trial {name}: {exc}") from None
        cfg = replace(checked[key], seed=seed)
        trials.append(
            Trial(name, robot_arg, robot_name, task, algo, actor, seed, str(run_dir), tuple(argv),
                  cfg.td3.total_steps, cfg.eval_episodes, grid.stability_episodes or cfg.eval_episodes, grid.paths)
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
PARENT_PID_ENV = "STRUCTPRIOR_STUDY_PARENT"


def _child_cmd(module: str, args: list[str]) -> list[str]:
    return [sys.executable, "-m", "tools.study", "--child", module, *args]


def _child_main(argv: list[str]) -> int:
    """``python -m tools.study --child MODULE ARGS``: run MODULE as __main__, dying with the parent
    (PR_SET_PDEATHSIG → SIGTERM, which ``train`` answers with a checkpoint and a clean stop)."""
    # the parent's PID as the parent saw it: read here, after the interpreter started, it would
    # already be init's when the parent died during start-up, and that child would then run on alone
    parent = int(os.environ.get(PARENT_PID_ENV) or os.getppid())
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG (Linux)
    if os.getppid() != parent:  # the parent died before the line above
        return 143
    import runpy

    module, rest = argv[0], argv[1:]
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)
    return 0


def _wait_for_lock(run_dir: Path, timeout: float = 600.0) -> None:
    """A retried trial may start while the killed one's train still saves: wait for its lock."""
    import fcntl

    from tools.checkpoint import LOCK_NAME

    path, t0 = run_dir / LOCK_NAME, time.monotonic()
    while os.path.isfile(path) and time.monotonic() - t0 < timeout:
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        except OSError:
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            time.sleep(0.5)
        finally:
            os.close(fd)


def _last_error(log: Path) -> str:
    try:
        lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "no log"
    errs = [ln for ln in lines if ": error:" in ln or "Error" in ln]
    return printable((errs or lines or ["no output"])[-1], 300)


def _run_child(cmd: list[str], log_fh, env: dict, stop: Path, session: str) -> int:
    import subprocess

    env = env | {PARENT_PID_ENV: str(os.getpid())}
    proc = subprocess.Popen(cmd, cwd=str(ROOT), env=env, stdout=log_fh, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, start_new_session=True)  # fmt: skip
    asked = None
    try:
        while proc.poll() is None:
            time.sleep(0.3)
            if asked is None and _stop_asked(stop, session):
                proc.send_signal(signal.SIGINT)  # train: checkpoint at the next checkpointable step
                asked = time.monotonic()
            elif asked is not None and time.monotonic() - asked > 300:
                proc.send_signal(signal.SIGINT)  # a second signal: stop at once, the last checkpoint stays
                asked = math.inf
    except BaseException:
        proc.send_signal(signal.SIGTERM)
        proc.wait()
        raise
    return -1 if asked is not None and proc.returncode != 0 else proc.returncode


def _stop_asked(stop: Path, session: str) -> bool:
    try:
        return stop.read_text().strip() == session
    except OSError:
        return False


def run_trial(trial: dict, ctx: dict) -> dict:
    """Train (or resume) one trial, then its final evaluation; returns its status. Ray task body."""
    t = Trial(**{k: tuple(v) if k == "argv" else v for k, v in trial.items()})
    run_dir, study_dir = Path(t.run_dir), Path(ctx["study_dir"])
    log_path = study_dir / "logs" / f"{t.name}.log"
    stop, session = study_dir / STOP_FILE, ctx["session"]
    out = {"name": t.name, "status": "done", "wall_s": 0.0, "cpu_s": 0.0, "pid": os.getpid()}
    if trial_done(t):
        return out | {"status": "skipped"}
    if _stop_asked(stop, session):
        return out | {"status": "stopped"}
    running = study_dir / "logs" / f"{t.name}.running"
    atomic_write_text(running, session)
    t0, ru0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    threads = str(ctx["threads"])
    env = dict(os.environ, OMP_NUM_THREADS=threads, MKL_NUM_THREADS=threads, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    try:
        with log_path.open("a") as log:
            log.write(f"== study session {session}: trial {t.name} on pid {os.getpid()}\n")
            log.flush()
            _wait_for_lock(run_dir)
            if (run_dir / "checkpoint.pt").exists():
                cmd = _child_cmd("tools.train", ["--resume", t.run_dir, "--threads", threads])
            else:
                cmd = _child_cmd("tools.train", [*t.argv, "--threads", threads])
            log.write("$ " + " ".join(cmd[3:]) + "\n")
            log.flush()
            rc = _run_child(cmd, log, env, stop, session)
            if rc == 0:
                cmd = _child_cmd("tools.study_eval", [t.run_dir, "--trial", t.name, "--episodes",
                                                      str(t.stability_episodes), "--paths", str(t.paths),
                                                      "--threads", threads])  # fmt: skip
                log.write("$ " + " ".join(cmd[3:]) + "\n")
                log.flush()
                rc = _run_child(cmd, log, env, stop, session)
            log.write(f"== exit {rc}\n")
        if rc == -1 or rc == 130 or (rc != 0 and _stop_asked(stop, session)):
            out["status"] = "stopped"
        elif rc != 0:
            out |= {"status": "failed", "error": f"exit {rc}: {_last_error(log_path)}"}
        else:
            ev = read_eval(run_dir)
            s = ev["final"]["summary"] if ev else {}
            out["final"] = {k: s[k]["mean"] for k in ("success", "rmse") if k in s}
    finally:
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        out["wall_s"] = time.perf_counter() - t0
        out["cpu_s"] = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
        with contextlib.suppress(OSError):
            running.unlink()
    return out


# --- Ray --------------------------------------------------------------------------------------------
def _quiet_ray_env() -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage reports (no network here anyway)
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")


STUDY_LOCK = ".study.lock"
MAX_CPUS_PER_TRIAL, MAX_GPUS_PER_TRIAL = 1024, 16  # bounds that refuse typos (1e12, inf) before Ray starts


@contextlib.contextmanager
def ray_session(address: str | None, workers: int, cpus_per_trial: float, gpus_per_trial: float):
    """Ray for the study: connected (``address``), reused (already initialised in this process) or
    started locally with ``workers × cpus_per_trial`` CPUs. Yields (ray, its start-up seconds)."""
    _quiet_ray_env()
    import ray

    t0 = time.perf_counter()
    owned = not ray.is_initialized()
    # a local Ray's agents outlive a SIGKILL of this process by a minute: a watcher ends them at once
    watcher = reaper.watch() if owned and not address else None
    if owned:
        kw = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR}
        try:
            if address:
                ray.init(address=address, **kw)
            else:
                # "local": a Ray of our own even where a cluster already runs on this machine, which a
                # plain init would join (and then refuse num_cpus)
                ray.init(address="local", num_cpus=max(1, math.ceil(workers * cpus_per_trial)),
                         num_gpus=None if gpus_per_trial else 0, object_store_memory=80 * 2**20, **kw)  # fmt: skip
        except Exception as exc:  # ConnectionError, RuntimeError, ValueError …: one line
            if watcher is not None:
                reaper.release(watcher)
            first = printable(str(exc).splitlines()[0] if str(exc) else type(exc).__name__, 300)
            if address:  # Ray's own words (e.g. "Token authentication") rarely say the address is wrong
                raise StructPriorError(f"cannot connect to a Ray cluster at {printable(address, 80)} ({first}); "
                                       "check the address (`ray status` on the head node), or leave --address out"
                                       ) from None  # fmt: skip
            raise StructPriorError(f"cannot start Ray locally: {first}") from None
    try:
        yield ray, time.perf_counter() - t0
    finally:
        if owned:
            ray.shutdown()
        if watcher is not None:
            reaper.release(watcher)


def _proc_cpu_rss(pids: list[int]) -> tuple[float, int, int]:
    """CPU seconds (user + system, each process's own, over its life), resident bytes and threads."""
    tick, page = os.sysconf("SC_CLK_TCK"), os.sysconf("SC_PAGE_SIZE")
    cpu, rss, threads = 0.0, 0, 0
    for pid in pids:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            cpu += (int(stat[11]) + int(stat[12])) / tick
            threads += int(stat[17])
            rss += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * page
        except (OSError, IndexError, ValueError):
            continue
    return cpu, rss, threads


def _descendants(pid: int) -> list[int]:
    """Live descendants of ``pid`` (a local Ray's daemons and workers), from /proc."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out, todo = [], list(children.get(pid, []))
    while todo:
        p = todo.pop()
        out.append(p)
        todo += children.get(p, [])
    return out


# --- the driver -------------------------------------------------------------------------------------
@dataclass
class StudyResult:
    study_dir: Path
    trials: list[Trial]
    status: dict[str, str]  # name → done | skipped | failed | stopped | queued
    errors: dict[str, str]
    interrupted: bool
    timing: dict
    aggregate: dict | None = None

    @property
    def failed(self) -> list[str]:
        return [n for n, s in self.status.items() if s == "failed"]

    @property
    def finished(self) -> list[str]:
        return [n for n, s in self.status.items() if s in ("done", "skipped")]


def _say(msg: str, bar=None) -> None:
    from tqdm import tqdm

    tqdm.write(msg, file=sys.stderr) if bar is not None else print(msg, file=sys.stderr)


def run_study(
    study_dir: str | Path,
    grid: StudyGrid | None = None,
    *,
    workers: int | None = None,
    address: str | None = None,
    cpus_per_trial: float = 1.0,
    gpus_per_trial: float = 0.0,
    aggregate: bool = True,
    reps: int = 2000,
    progress: bool | None = None,
) -> StudyResult:
    """Run (or continue) the study in ``study_dir``; ``grid`` None: the one its study.json records."""
    study_dir = Path(study_dir)
    check_study_dir(study_dir, create=False)
    grid = settle_grid(study_dir, grid.checked() if grid is not None else None)
    if not 0 < cpus_per_trial <= MAX_CPUS_PER_TRIAL or not 0 <= gpus_per_trial <= MAX_GPUS_PER_TRIAL:
        raise StructPriorError(f"--cpus-per-trial must be in (0, {MAX_CPUS_PER_TRIAL}] and --gpus-per-trial in "
                               f"[0, {MAX_GPUS_PER_TRIAL}], got {cpus_per_trial:g} and {gpus_per_trial:g}")  # fmt: skip
    if gpus_per_trial and not grid.device.startswith("cuda"):
        raise StructPriorError("--gpus-per-trial gives trials a GPU share; train them there with --device cuda")
    if workers is not None and workers < 1:
        raise StructPriorError(f"--workers must be ≥ 1, got {workers}")
    trials = plan(study_dir, grid)
    for t in trials:
        trial_dir(study_dir, t.name)  # no trial folder that leads out of the study
    check_study_dir(study_dir)
    from tools.checkpoint import run_lock

    with run_lock(study_dir, STUDY_LOCK, "study"):  # one study per folder: a second would undo .stop
        return _session(study_dir, grid, trials, workers, address, cpus_per_trial, gpus_per_trial, aggregate, reps,
                        progress)  # fmt: skip


def _session(study_dir, grid, trials, workers, address, cpus_per_trial, gpus_per_trial, aggregate, reps,
             progress) -> StudyResult:  # fmt: skip
    """One session of the study, under its lock: the study file, the trials on Ray, the aggregate."""
    write_study_file(study_dir, grid, trials)
    with contextlib.suppress(OSError):
        (study_dir / STOP_FILE).unlink()
    status = {t.name: "done" if trial_done(t) else "queued" for t in trials}
    errors: dict[str, str] = {}
    todo = sorted(
        (t for t in trials if status[t.name] == "queued"), key=lambda t: -COST.get(t.actor, 1) * t.total_steps
    )
    timing = {"trials": {}}
    interrupted = False
    t_start = time.perf_counter()
    if todo:
        interrupted = _run_on_ray(study_dir, todo, status, errors, timing, workers, address, cpus_per_trial,
                                  gpus_per_trial, progress)  # fmt: skip
    timing["study_wall_s"] = time.perf_counter() - t_start
    with contextlib.suppress(OSError):
        (study_dir / STOP_FILE).unlink()
    result = StudyResult(study_dir, trials, status, errors, interrupted, timing)
    if aggregate and not interrupted and result.finished:
        from tools.aggregate import aggregate_study

        result.aggregate = aggregate_study(study_dir, reps=reps)
    _write_timing(study_dir, timing)
    return result


def _write_timing(study_dir: Path, timing: dict) -> None:
    """timing.json: wall-clock and CPU of this session (kept apart from the aggregates, which are
    deterministic); sessions accumulate under ``sessions``."""
    path = study_dir / "timing.json"
    old = read_json(path)
    sessions = old.get("sessions", []) if isinstance(old, dict) else []
    atomic_write_text(path, json.dumps({"sessions": [*sessions, timing]}, indent=1))


def _run_on_ray(study_dir, todo, status, errors, timing, workers, address, cpus_per_trial, gpus_per_trial,
                progress) -> bool:  # fmt: skip
    from tqdm import tqdm

    from tools.study import run_trial  # by reference (this file may be __main__), so workers import it

    session = uuid.uuid4().hex[:12]
    workers = workers or max(1, int((os.cpu_count() or 1) // cpus_per_trial))
    threads = max(1, int(cpus_per_trial))
    ctx = {"study_dir": str(study_dir.absolute()), "session": session, "threads": threads}
    interrupted = False
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    # Ctrl-C must reach the loop below even when this process inherited SIGINT ignored (a command
    # started in the background by a non-interactive shell: Python then keeps it ignored)
    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with ray_session(address, workers, cpus_per_trial, gpus_per_trial) as (ray, init_s):
            timing |= {"ray_init_s": init_s, "session": session, "workers": workers, "address": address}
            ray_pids = [] if address else _descendants(os.getpid())
            cpu0, rss0, threads0 = _proc_cpu_rss(ray_pids)
            timing |= {"ray_idle": {"processes": len(ray_pids), "cpu_s_at_start": cpu0, "rss_mib": rss0 / 2**20,
                                    "threads": threads0}}  # fmt: skip
            t0 = time.perf_counter()
            task = ray.remote(run_trial).options(num_cpus=cpus_per_trial, num_gpus=gpus_per_trial, max_retries=2,
                                                 retry_exceptions=False)  # fmt: skip
            refs = {task.remote(t.to_dict(), ctx): t for t in todo}
            total, done0 = len(status), sum(s == "done" for s in status.values())
            _say(f"study {study_dir}: {total} trials, {done0} finished before, {len(todo)} to run on "
                 f"{'Ray at ' + address if address else f'a local Ray ({workers} CPUs)'}; "
                 f"logs in {study_dir / 'logs'}")  # fmt: skip
            bar = tqdm(total=total, initial=done0, unit="trial", desc="study", disable=None if progress is None
                       else not progress, file=sys.stderr)  # fmt: skip
            started: set[str] = set()
            with bar:
                pending = dict(refs)
                while pending:
                    try:
                        ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                        for ref in ready:
                            t = pending.pop(ref)
                            try:
                                res = ray.get(ref)
                            except Exception as exc:  # the task died (worker killed past its retries, …)
                                res = {"name": t.name, "status": "failed", "error": printable(str(exc).splitlines()[0])}
                            _record(t, res, status, errors, timing, bar, t0)
                        running = _running(study_dir, pending.values(), session)
                        for name in sorted(running - started):
                            _say(f"[{(time.perf_counter() - t0) / 60:6.1f} min] start {name}", bar)
                        started |= running
                        counts = _counts(status, running)
                        bar.set_postfix(counts, refresh=False)
                        bar.refresh()
                    except KeyboardInterrupt:
                        if interrupted:  # a second Ctrl-C: stop waiting; trials die with their workers
                            _say("study: stopping now; running trials save a checkpoint as their workers end", bar)
                            break
                        interrupted = True
                        atomic_write_text(study_dir / STOP_FILE, session)
                        _say("study: interrupted; running trials save a checkpoint and stop, finished trials are "
                             "kept (Ctrl-C again to stop at once); re-run the same command to go on", bar)  # fmt: skip
            ray_pids = [] if address else _descendants(os.getpid())
            cpu1, rss, threads1 = _proc_cpu_rss(ray_pids)
            wall = time.perf_counter() - t0
            self_ru = resource.getrusage(resource.RUSAGE_SELF)
            timing |= {"ray_processes": len(ray_pids), "ray_cpu_s": cpu1, "ray_cpu_s_during_trials": cpu1 - cpu0,
                       "ray_rss_mib": rss / 2**20, "ray_threads": threads1, "trials_wall_s": wall,
                       "driver_cpu_s": self_ru.ru_utime + self_ru.ru_stime,
                       "trial_cpu_s": sum(v.get("cpu_s") or 0 for v in timing["trials"].values())}  # fmt: skip
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
    return interrupted


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _running(study_dir: Path, trials, session: str) -> set[str]:
    out = set()
    for t in trials:
        try:
            if (study_dir / "logs" / f"{t.name}.running").read_text().strip() == session:
                out.add(t.name)
        except OSError:
            pass
    return out


def _counts(status: dict, running: set) -> dict:
    c = {s: sum(v == s for v in status.values()) for s in ("done", "failed", "stopped")}
    return {"done": c["done"], "running": len(running), "failed": c["failed"], **({"stopped": c["stopped"]}
            if c["stopped"] else {})}  # fmt: skip


def _record(t: Trial, res: dict, status, errors, timing, bar, t0) -> None:
    st = res.get("status", "failed")
    status[t.name] = "done" if st == "skipped" else st
    at = f"[{(time.perf_counter() - t0) / 60:6.1f} min]"
    if st in ("done", "skipped"):
        bar.update(1)
        f = res.get("final", {})
        what = f"success {f['success']:.2f}, RMSE {1000 * f['rmse']:.1f} mm, " if "rmse" in f else ""
        _say(f"{at} done  {t.name} ({what}{res.get('wall_s', 0) / 60:.1f} min)", bar)
    elif st == "failed":
        errors[t.name] = res.get("error", "unknown error")
        _say(f"{at} FAILED {t.name}: {errors[t.name]} (log: logs/{t.name}.log)", bar)
    else:
        _say(f"{at} stopped {t.name} (resumes on the next run)", bar)
    timing["trials"][t.name] = {k: res.get(k) for k in ("status", "wall_s", "cpu_s")}


# --- command line -----------------------------------------------------------------------------------
GRID_FLAGS = ("actors", "seeds", "robots", "tasks", "algos", "preset", "sim", "num_envs", "device", "steps",
              "warmup", "batch_size", "eval_every", "eval_episodes", "checkpoint_every", "stability_episodes",
              "paths")  # fmt: skip


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="study", description=__doc__.split("\n")[0])
    p.add_argument("study_dir", type=Path, metavar="STUDY_DIR")
    p.add_argument("--config", type=Path, help="JSON or TOML file with any of the grid settings below")
    g = p.add_argument_group("grid (default: all four actors, seed 0, iiwa, tracking, td3)")
    g.add_argument("--actors", nargs="+")
    g.add_argument("--seeds", nargs="+", type=int)
    g.add_argument("--robots", nargs="+", help="registered names or URDF paths")
    g.add_argument("--tasks", nargs="+")
    g.add_argument("--algos", nargs="+", help="training algorithms: td3, shac")
    s = p.add_argument_group("settings every trial shares (default: the README recipe, preset quick)")
    s.add_argument("--preset")
    s.add_argument("--sim", help="default kinematic")
    s.add_argument("--num-envs", type=int, help="default 16")
    s.add_argument("--device", help="default cpu")
    s.add_argument("--steps", type=int)
    s.add_argument("--warmup", type=int)
    s.add_argument("--batch-size", type=int)
    s.add_argument("--eval-every", type=int)
    s.add_argument("--eval-episodes", type=int)
    s.add_argument("--checkpoint-every", type=int)
    s.add_argument("--set", action="append", metavar="KEY=VALUE", help="train --set override (repeatable)")
    s.add_argument("--stability-episodes", type=int, help="episodes per σ of the final stability study")
    s.add_argument("--paths", type=int, help="held-out episodes whose paths are kept (default 3)")
    r = p.add_argument_group("running")
    r.add_argument("--workers", type=int, help="local Ray CPUs (default: all)")
    r.add_argument("--address", help="an existing Ray cluster (e.g. auto or HOST:PORT)")
    r.add_argument("--cpus-per-trial", type=float, default=1.0)
    r.add_argument("--gpus-per-trial", type=float, default=0.0)
    r.add_argument("--reps", type=int, default=2000, help="bootstrap resamples of the aggregate (default 2000)")
    r.add_argument("--no-aggregate", action="store_true")
    r.add_argument("--aggregate-only", action="store_true", help="aggregate the finished trials, train nothing")
    r.add_argument("--results", type=Path, help="also copy the aggregate's small files to this folder")
    r.add_argument("--no-progress", action="store_true")
    return p


def grid_from_args(args) -> StudyGrid | None:
    """The grid the flags and --config give, or None when they give none (use study.json's)."""
    given = {k: getattr(args, k) for k in GRID_FLAGS if getattr(args, k) is not None}
    if args.config is None and not given and not args.set:
        return None
    d = load_grid_file(args.config) if args.config is not None else {}
    base = StudyGrid.from_dict(d, where=f"study config {args.config}") if d else StudyGrid()
    if args.set:  # on top of the file's overrides
        given["set"] = base.set | _sets(args.set, "--set")
    merged = base.to_dict() | given
    return StudyGrid.from_dict(merged, where="the study grid")


def _main(argv: list[str] | None = None) -> int:
    if argv is None and sys.argv[1:2] == ["--child"]:
        return _child_main(sys.argv[2:])
    args = parser().parse_args(argv)
    check_reps(args.reps)
    grid = grid_from_args(args)
    if args.aggregate_only:
        check_study_dir(args.study_dir, create=False)
        settle_grid(args.study_dir, grid)
        from tools.aggregate import aggregate_study

        agg = aggregate_study(args.study_dir, reps=args.reps, results=args.results)
        print(agg["table"])
        return 0
    res = run_study(args.study_dir, grid, workers=args.workers, address=args.address,
                    cpus_per_trial=args.cpus_per_trial, gpus_per_trial=args.gpus_per_trial,
                    aggregate=False, progress=False if args.no_progress else None)  # fmt: skip
    tm = res.timing
    n_fin, n = len(res.finished), len(res.trials)
    if "ray_init_s" in tm:
        print(f"study: {n_fin}/{n} trials finished, {len(res.failed)} failed; wall {tm['study_wall_s'] / 60:.1f} min; "
              f"Ray: start {tm['ray_init_s']:.1f} s, {tm.get('ray_processes', 0)} processes, "
              f"{tm.get('ray_cpu_s', 0):.0f} CPU-s, {tm.get('ray_rss_mib', 0):.0f} MiB", file=sys.stderr)  # fmt: skip
    if res.interrupted:
        print(
            f"study: interrupted; {n_fin}/{n} trials finished and kept. Continue with: study {args.study_dir}",
            file=sys.stderr,
        )
        return 130
    if res.failed:
        for name in res.failed:
            print(f"study: trial {name} failed: {res.errors.get(name, '')}", file=sys.stderr)
    if not args.no_aggregate and res.finished:
        from tools.aggregate import aggregate_study

        agg = aggregate_study(args.study_dir, reps=args.reps, results=args.results)
        print(agg["table"])
        print(f"aggregate: {agg['out']}")
    return 1 if res.failed else 0


main = run_cli(_main, "study")

if __name__ == "__main__":
    sys.exit(main())
