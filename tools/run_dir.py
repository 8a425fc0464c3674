"""A run directory as `train` makes and reads it: its default name, creating and claiming it, its
config.json read back (untrusted), and another run named by ``--init-from`` as the start.

Every function refuses in one line (StructPriorError) before anything is written.
"""

from __future__ import annotations

import json
import os
import stat
import sys
from pathlib import Path

import robots
from agents.actors import AGNOSTIC_ACTORS
from agents.checkpoint import CHECKPOINT_NAME, LOCK_NAME, first_line, is_leftover, load_checkpoint
from envs.task import observation_layout
from structprior.errors import StructPriorError
from structprior.files import make_folder
from tools.config import PRESETS, RunConfig
from tools.pretrained import resolve_run

# what `train` writes into a run directory (one holding only these may be reused: claim_new_run)
RUN_FILES = ("config.json", "prior.json", "reference.json", "metrics.jsonl", "episodes.jsonl", "evaluation.json")


def default_out(cfg: RunConfig) -> Path:
    """runs/ROBOT_ACTOR_PRESET[_TASK]_seedS, TASK where the task is not the preset's own."""
    task = "" if cfg.task.variant == PRESETS[cfg.preset].task.variant else f"_{cfg.task.variant}"
    specs = cfg.robot_spec if isinstance(cfg.robot_spec, list) else [cfg.robot_spec]
    names = "+".join(s["name"] for s in specs)
    return Path(f"runs/{names}_{cfg.actor}_{cfg.preset}{task}_seed{cfg.seed}")


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISREG, "a regular file"), (stat.S_ISCHR, "a device"), (stat.S_ISBLK, "a device"),
                       (stat.S_ISFIFO, "a named pipe"), (stat.S_ISSOCK, "a socket")):  # fmt: skip
        if test(mode):
            return name
    return "not a directory"


def make_out_dir(run_dir: Path) -> None:
    """Create ``--out`` (a directory), or say in one line why it cannot be one."""
    make_folder(run_dir, f"--out {run_dir}", "pick another --out")


def claim_new_run(run_dir: Path) -> None:
    """Under the lock: an empty directory, or one a run left before its first checkpoint (nothing
    in it is worth keeping: the same command writes it all again), becomes the new run's."""
    entries = sorted(os.listdir(run_dir))
    if CHECKPOINT_NAME in entries:
        raise StructPriorError(
            f"run directory {run_dir} holds a checkpoint; continue it with --resume {run_dir}, or pick another --out"
        )

    def ours(name: str) -> bool:
        p = run_dir / name
        return (
            name == LOCK_NAME
            or is_leftover(name)
            or ((name in RUN_FILES or name.endswith(".rrd")) and p.is_file() and not p.is_symlink())
        )

    foreign = [e for e in entries if not ours(e)]
    if foreign and foreign[0] in RUN_FILES:
        raise StructPriorError(f"{run_dir / foreign[0]} is not a regular file; remove it or pick another --out")
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise StructPriorError(f"{run_dir} holds '{foreign[0]}'{more}, which `train` did not write; pick another --out")
    stale = [e for e in entries if e in RUN_FILES or e.endswith(".rrd")]
    if stale:
        print(f"train: note: {run_dir} has no checkpoint (its run stopped before one); starting it afresh",
              file=sys.stderr)  # fmt: skip
        for name in stale:
            (run_dir / name).unlink()


def read_run_config(run_dir: Path) -> RunConfig:
    """A run's config.json, checked like any config (a hand-edited file is untrusted input)."""
    path = run_dir / "config.json"
    try:
        if path.stat().st_size > 10 * 2**20:
            raise StructPriorError(f"{path} is over 10 MiB: not a run config")
        cfg = RunConfig.from_dict(json.loads(path.read_text()))
        if cfg.robot_spec is None or cfg.prior == "auto":
            raise StructPriorError("robot_spec or prior is not resolved")
        for spec in cfg.robot_spec if isinstance(cfg.robot_spec, list) else [cfg.robot_spec]:
            robots.RobotSpec.from_dict(spec)
    except OSError as exc:
        raise StructPriorError(f"cannot read {path}: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError, RecursionError) as exc:
        raise StructPriorError(
            f"{path} is not a valid run config ({first_line(exc)}); fix it, or start a new run with --out"
        ) from None
    return cfg


# --- --init-from: another run's actor as the start ----------------------------------------------------
def init_source(args) -> tuple[RunConfig, dict]:
    """(config, checkpoint) of the run ``--init-from`` names, both checked; its actor and robot
    become this run's unless --actor/--robot are given (its networks and task, in ``train``, unless
    --set net.* / --task, --trajectory or --set task.* are)."""
    args.init_from = resolve_run(args.init_from)
    src = Path(args.init_from)
    if src.name == CHECKPOINT_NAME and src.is_file() and not src.is_symlink():  # RUN/checkpoint.pt: the run
        src = src.parent
        args.init_from = str(src)
    if not os.path.lexists(src / "config.json") or not os.path.lexists(src / CHECKPOINT_NAME):
        raise StructPriorError(f"--init-from {src} is not a trained run (it needs config.json and {CHECKPOINT_NAME})")
    if not (src / "config.json").is_file():  # a pipe would block the read forever
        raise StructPriorError(f"--init-from {src}: its config.json is not a regular file")
    src_cfg = read_run_config(src)
    ck = load_checkpoint(src, robot=src_cfg.robot, actor=src_cfg.actor)
    if not isinstance(ck.get("agent"), dict) or not isinstance(ck["agent"].get("actor"), dict):
        raise StructPriorError(f"{src / CHECKPOINT_NAME} holds no actor")
    args.robot = args.robot or src_cfg.robot
    args.actor = args.actor or src_cfg.actor
    return src_cfg, ck


def check_init_source(src: str, src_cfg: RunConfig, ck: dict, cfg: RunConfig) -> dict:
    """Refuse a source whose actor could not be this run's (one line naming the difference);
    return the ``init_from`` record of config.json."""
    same = {"actor": (src_cfg.actor, cfg.actor), "networks (net.*)": (src_cfg.net, cfg.net)}
    if cfg.actor not in AGNOSTIC_ACTORS:  # a robot-agnostic actor may start a run on other arms
        n = len(cfg.robot_spec["home"])
        same |= {
            "robot": (src_cfg.robot_spec, cfg.robot_spec),
            "prior": (src_cfg.prior, cfg.prior),
            "observation layout (task variant)": (
                observation_layout(src_cfg.task, n).to_dict(),
                observation_layout(cfg.task, n).to_dict(),
            ),
        }
    for what, (a, b) in same.items():
        if a != b:
            shown = f" ('{a}', not '{b}')" if isinstance(a, str) else ""
            raise StructPriorError(f"--init-from {src}: its {what} differs from this run's{shown}; "
                                   "an actor starts only a run of the same actor, robot, prior, networks and task layout")  # fmt: skip
    record = {"run": str(src), "step": ck["step"], "sha256": ck["digest"]["sha256"]}
    # SHAC from SHAC also starts the value critic there: a fresh V(s) bootstraps every window's
    # actor gradient with noise until it is fitted, and the fine-tune's first windows undo what the
    # actor knew (UR3 from the 15-arm policy fell from 0.8 to 0.0 success before it recovered)
    # (a source that ships its actor alone, like the pretrained policy, starts the actor only)
    has_critic = "critic" in ck["agent"]
    if has_critic and cfg.algo == src_cfg.algo == "shac" and cfg.shac.critic_hidden == src_cfg.shac.critic_hidden:
        record["critic"] = True
    return record
