"""``pretrained``: the robot-agnostic GT that ships with structprior (issue 29, item 1).

``robots/pretrained/ugt_task.pt`` is a checkpoint that holds the actor alone (no critic, replay buffer
or optimiser state; ~1.7 MB): a ``ugt-task`` policy (the hand commanded through each arm's Jacobian)
trained by recipe C for 100k steps on lines the arm can follow (iiwa, Panda, UR5 and 12 generated arms,
seeds 14/14), its hand feedback gain started at DLS's 8/s (``net.hand_gain``), and shipped without its
null-space motion (``ship --no-null-space``), the best of five seeds on the validation arms (its config
and results: results/agnostic_gain/, RESULTS.md ``agnostic_gain``).
A run's robot specs pin URDF paths of the machine that trained it, so the shipped file names its
registered training arms instead, and the first use writes a run directory with this machine's specs into the user cache
(``$XDG_CACHE_HOME/structprior/pretrained/<digest>/``, else ``~/.cache/…``), which ``evaluate``,
``train --init-from`` and ``structprior export`` then read like any run:

    evaluate pretrained --robot my_arm.urdf
    train --init-from pretrained --robot my_arm.urdf --minutes 1

    python -m tools.pretrained ship RUN_DIR      # the pretrained file from a trained ugt or ugt-task run
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import robots
from agents.actors import AGNOSTIC_ACTORS
from agents.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_checkpoint
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text
from tools.common import run_cli

NAME = "pretrained"  # the word evaluate, train --init-from and export take in place of a run directory
FILE = Path(robots.__file__).resolve().parent / "pretrained" / "ugt_task.pt"
KEEP = ("prior", "layout", "a_max", "step")  # of a run's checkpoint: what an actor needs besides its config


def load_agnostic(path: Path) -> dict:
    """A checkpoint of a robot-agnostic actor (ugt, ugt-task), checked; any other actor refused."""
    ck = load_checkpoint(path)
    if ck["config"]["actor"] not in AGNOSTIC_ACTORS:
        raise StructPriorError(f"{path} is a checkpoint of actor '{ck['config']['actor']}', which serves one arm; "
                               f"ship a run of a robot-agnostic actor ({', '.join(AGNOSTIC_ACTORS)})")  # fmt: skip
    return ck


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "structprior" / NAME


def ship(run: Path, out: Path = FILE, null_space: bool | None = None) -> dict:
    """The actor of a trained robot-agnostic run as the package's pretrained file: its registered
    training arms by name (any other arm it trained on, by name only, in ``pretrained.trained_on``);
    ``null_space``: set ``net.null_space`` (False: a ugt-task actor shipped without its null-space motion)."""
    ck = load_agnostic(run)
    specs = ck["config"]["robot_spec"]
    names = [s["name"] for s in (specs if isinstance(specs, list) else [specs])]
    registered = [n for n in names if n in robots.names()]
    if not registered:
        raise StructPriorError(f"{run} trained on no registered arm ({', '.join(names)}); ship a run that did")
    cfg = dict(ck["config"], robot=",".join(registered), robot_spec=None, init_from=None)
    if null_space is not None:
        cfg["net"] = dict(cfg["net"], null_space=null_space)
    payload = {k: ck[k] for k in KEEP} | {"config": cfg, "agent": {"actor": ck["agent"]["actor"]}}
    payload["pretrained"] = {"trained_on": names, "registered": registered, "source_sha256": ck["digest"]["sha256"]}
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, payload)
    return payload["pretrained"]


def pretrained_run(path: Path | None = None) -> Path:
    """A run directory of the shipped policy (``path``, default :data:`FILE`) with this machine's robot
    specs (written once, in the cache)."""
    path = FILE if path is None else path
    if not path.is_file():
        raise StructPriorError(f"the pretrained policy is not installed ({path} is missing); reinstall structprior")
    ck = load_agnostic(path)
    info = ck.get("pretrained")
    if not isinstance(info, dict) or not isinstance(info.get("registered"), list) or not info["registered"]:
        raise StructPriorError(f"{path} is not a pretrained policy (no list of registered training arms)")
    run = cache_root() / ck["digest"]["sha256"][:16]
    if (run / "config.json").is_file() and (run / CHECKPOINT_NAME).is_file():
        return run  # evaluate and train check the digest and specs of what they read
    if os.path.lexists(run) and not run.is_dir():
        raise StructPriorError(f"{run} is not a directory, and the pretrained policy is unpacked there; move it away")
    specs = [robots.resolve(str(n)).pinned().to_dict() for n in info["registered"]]
    cfg = dict(ck["config"], robot_spec=specs)
    run.mkdir(parents=True, exist_ok=True)
    save_checkpoint(run / CHECKPOINT_NAME, {k: v for k, v in ck.items() if k != "digest"} | {"config": cfg})
    atomic_write_text(run / "config.json", json.dumps(cfg, indent=1))
    return run


def resolve_run(arg: str) -> str:
    """``arg`` itself, or the pretrained policy's run directory when ``arg`` is ``pretrained``
    (a directory of that name is ``./pretrained``)."""
    return str(pretrained_run()) if arg == NAME else arg


def _main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="pretrained", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("ship", help="make the package's pretrained file from a trained ugt or ugt-task run")
    s.add_argument("run", type=Path)
    s.add_argument("--out", type=Path, default=FILE)
    s.add_argument("--no-null-space", action="store_true", help="ship a ugt-task actor without its null-space "
                   "motion (net.null_space false; RESULTS.md agnostic_followable)")
    sub.add_parser("where", help="unpack the shipped policy and print its run directory")
    args = p.parse_args(argv)
    if args.cmd == "ship":
        info = ship(args.run, args.out, False if args.no_null_space else None)
        print(f"wrote {args.out} ({args.out.stat().st_size / 2**20:.1f} MiB; trained on {len(info['trained_on'])} "
              f"arms, registered: {', '.join(info['registered'])})")
    else:
        print(pretrained_run())
    return 0


main = run_cli(_main, "pretrained")

if __name__ == "__main__":
    sys.exit(main())
