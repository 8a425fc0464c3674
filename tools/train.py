"""`train`: TD3 or SHAC on the tracking task with any actor and robot — the command line of ``agents.loop`` (wired by ``tools.trainer``).

``--algo shac`` learns through the kinematic twin's gradients (method §9; implies ``--sim kinematic``,
16 envs, 200k steps, evaluation and checkpoint every 20k unless given). ``--init-from RUN`` starts
the actor from another run's checkpoint (same actor, robot, prior, networks and observation
layout) — e.g. a SHAC run fine-tuned by TD3 in PyBullet. ``--minutes M`` ends this session after M
minutes of training (evaluations not counted) with a checkpoint; ``--resume`` continues it.

Run directory: config.json (the full resolved config: robot spec, task, networks, TD3, schedule),
prior.json, reference.json (the DLS controller on the same held-out targets), metrics.jsonl (one
line per evaluation), episodes.jsonl (one line per vector step in which episodes ended),
checkpoint.pt (with a sha256 digest) and .train.lock. Checkpoints are atomic; SIGINT/SIGTERM saves
one at the next checkpointable step (PyBullet: when the running episodes end; a second signal stops
at once and keeps the last one). ``--resume DIR`` continues exactly (see ``agents.loop``).

Every config, from flags, ``--set`` or a resumed config.json, is checked whole before the run
directory is created or changed, and so is a checkpoint (digest, finite values, every shape).
One `train` at a time writes a directory (``agents.checkpoint.run_lock``). A directory whose run
stopped before its first checkpoint is the same run not yet started: ``--out`` with it starts it
afresh, ``--resume`` trains it from step 0 with its config.json. On resume, torn log lines a kill
left are dropped and temp files of interrupted writes removed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

from agents.checkpoint import (
    CHECKPOINT_NAME,
    LOCK_NAME,
    load_checkpoint,
    remove_leftovers,
    run_lock,
)
from agents.loop import TrainingLoop, read_reference
from agents.runlog import truncate_jsonl
from envs.task import TASKS
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text
from tools.common import keep_freed_memory, log_test_use, run_cli, set_threads, test_arms_in
from tools.config import (
    CHOICES,
    DEFAULT_PRESET,
    PRESETS,
    RunConfig,
    parse_sets,
)
from tools.run_dir import (
    check_init_source,
    claim_new_run,
    default_out,
    init_source,
    make_out_dir,
    read_run_config,
)
from tools.settings import SettingsHelp, setting_help
from tools.trainer import build_trainer, check_device, load_actor, load_value_critic, make_config, pick_device

LOGS = ("metrics.jsonl", "episodes.jsonl")
# options that make a run's config; --resume takes its config from config.json instead
CONFIG_FLAGS = ("preset", "task", "trajectory", "seed", "out", "sim", "num_envs", "updates_per_step", "warmup", "batch_size",
                "eval_every", "eval_episodes", "checkpoint_every", "set", "compile", "algo", "init_from")  # fmt: skip


# the flags that set one config key each (the rest of a new run's config: tools.trainer.make_config)
FLAG_KEYS = {"steps": "total_steps", "seed": "seed", "eval_every": "eval_every", "eval_episodes": "eval_episodes",
             "checkpoint_every": "checkpoint_every", "updates_per_step": "td3.updates_per_round",
             "warmup": "td3.warmup_steps", "batch_size": "td3.batch_size"}  # fmt: skip


def install_signal_handlers(trainer: TrainingLoop) -> dict:
    """SIGINT/SIGTERM: checkpoint at the next checkpointable step. Returns the handlers replaced."""

    def handler(signum, frame):
        if trainer.stop_requested:
            raise KeyboardInterrupt  # second signal: stop now, the last checkpoint stays
        trainer.stop_requested = True
        print(
            f"\n{signal.Signals(signum).name}: saving a checkpoint when this episode ends "
            "(signal again to stop at once)",
            file=sys.stderr,
        )

    return {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}


# --- a new run: config first, then the directory ------------------------------------------------------
def new_config(args) -> RunConfig:
    """The run's whole config from the flags and --set (``tools.trainer.make_config``), checked,
    before any file is touched."""
    source = init_source(args) if args.init_from is not None else None
    args.robot, args.actor = args.robot or "iiwa", args.actor or "gt"
    name = args.preset or DEFAULT_PRESET
    sets = parse_sets(args.set)
    over = {key: getattr(args, flag) for flag, key in FLAG_KEYS.items() if getattr(args, flag) is not None}
    if args.trajectory is not None:
        over["task.trajectory"] = args.trajectory
    flags = {key: f"--{flag.replace('_', '-')}" for flag, key in FLAG_KEYS.items() if key in over}
    flags |= {"task.trajectory": "--trajectory"} if args.trajectory is not None else {}
    said = {key: f"--set {key}" for key in sets} | flags  # how the user named each override, for errors
    cfg = make_config(args.robot, args.actor, preset_name=name, algo=args.algo, task=args.task, sim=args.sim,
                      num_envs=args.num_envs, device=args.device or "auto", compile=args.compile,
                      overrides=over | sets, said=said)  # fmt: skip
    if source is not None:
        if not any(key.startswith("net.") for key in sets):  # the source's networks, as its actor is
            cfg = replace(cfg, net=source[0].net)
        if args.task is None and args.trajectory is None and not any(key.startswith("task.") for key in sets):
            cfg = replace(cfg, task=source[0].task)  # and its task: a fine-tune goes on with what it learned
        cfg = replace(cfg, init_from=check_init_source(args.init_from, *source, cfg))
    return cfg


# --- resuming: config.json and the checkpoint, checked before anything is written ----------------------
def check_resume_flags(args) -> None:
    given = [f"--{f.replace('_', '-')}" for f in CONFIG_FLAGS if getattr(args, f) not in (None, False)]
    if given:
        raise StructPriorError(
            f"--resume continues {args.resume} with its config.json, which {given[0]} cannot change "
            "(only --steps can); start a new run with --out for other settings"
        )


def resumed_run(args, run_dir: Path) -> tuple[RunConfig, dict | None]:
    """(config, checkpoint) of the run in ``run_dir``; checkpoint None: it has none yet (it stopped
    before the first one), so it trains from step 0 with its config.json — the same run again."""
    cfg = read_run_config(run_dir)
    for name in ("robot", "actor"):
        given = getattr(args, name)
        if given is not None and given != getattr(cfg, name):
            raise StructPriorError(f"{run_dir} is a run of {name} '{getattr(cfg, name)}', not '{given}'")
    if args.device is not None and pick_device(args.device) != cfg.device:
        raise StructPriorError(f"{run_dir} trains on {cfg.device}; a run continues on its own device (drop --device)")
    check_device(cfg.device)
    ck_path = run_dir / CHECKPOINT_NAME
    ck = load_checkpoint(run_dir, robot=cfg.robot, actor=cfg.actor) if os.path.lexists(ck_path) else None
    at = ck["step"] if ck is not None and type(ck.get("step")) is int else 0
    if args.steps is not None:
        if args.steps < at:
            raise StructPriorError(f"{run_dir} is at step {at} already; --steps is the run's total, give at least {at}")
        cfg = replace(cfg, total_steps=args.steps)
    if ck is None:
        print(f"train: note: {run_dir} has no checkpoint yet; training it from step 0 with its config.json",
              file=sys.stderr)  # fmt: skip
    return cfg, ck


# --- the run ------------------------------------------------------------------------------------------
def open_run(args) -> tuple[RunConfig | None, Path]:
    """The config and directory of a new run, or (None, DIR) for ``--resume DIR``, whose config is
    read under the lock; nothing is written yet (a new run's directory is only created)."""
    if not args.resume:
        if args.out == "":
            raise StructPriorError("--out is empty; give a directory path")
        cfg = new_config(args)
        run_dir = Path(args.out) if args.out else default_out(cfg)
        args.created_out = not os.path.lexists(run_dir)
        make_out_dir(run_dir)
        if arms := test_arms_in(cfg.robot):  # training on a test arm spends it: say so, and log it
            print(f"train: warning: {', '.join(arms)}: test arm(s) (robots.ARM_SETS), kept for a result's final "
                  "report; this use is logged in results/test_log.jsonl", file=sys.stderr)  # fmt: skip
            log_test_use(["train", *args.argv], test_arms=arms, run=str(run_dir))
        return cfg, run_dir
    check_resume_flags(args)
    run_dir = Path(args.resume)
    config = run_dir / "config.json"
    if not os.path.lexists(config):
        raise StructPriorError(f"{run_dir} is not a run directory (no config.json); start a run with --out")
    if not config.is_file():
        raise StructPriorError(f"{config} is not a regular file; a run directory holds its config as a file")
    return None, run_dir


def start(args, cfg: RunConfig, run_dir: Path, ck: dict | None, init: dict | None = None) -> TrainingLoop:
    """Build the trainer and restore ``ck`` — every check passed — then write the run's files."""
    trainer = build_trainer(cfg, run_dir)
    try:
        if ck is None and init is not None:
            load_actor(trainer.agent, init["agent"]["actor"], cfg.init_from["run"])
            if cfg.init_from.get("critic"):
                load_value_critic(trainer.agent, init["agent"], cfg.init_from["run"])
        if ck is not None:
            try:
                trainer.restore(ck)
            except StructPriorError as exc:
                raise StructPriorError(
                    f"{run_dir / CHECKPOINT_NAME} does not fit {run_dir / 'config.json'}: {exc}; "
                    "restore a copy of either, or start a new run"
                ) from None
        # from here on the run directory is written; nothing above changed it
        if ck is None or ck["config"] != cfg.to_dict():
            atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict(), indent=1))
        for log in LOGS:
            if dropped := truncate_jsonl(run_dir / log, trainer.step):
                print(f"train: note: dropped {dropped} torn or invalid line(s) of {run_dir / log}", file=sys.stderr)
        if ck is None:
            trainer.prior.save(run_dir / "prior.json")
        else:
            print(f"resuming {run_dir} at step {trainer.step}")
        if args.rerun:
            from tools.viz_train import TrainingRecorder

            trainer.callbacks.append(TrainingRecorder(run_dir, cfg))
    except BaseException:
        trainer.close()
        raise
    return trainer


def _main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)
    if args.settings:
        from tools.settings import text

        print(text(args.preset or DEFAULT_PRESET))
        return 0
    for name in (
        "steps",
        "warmup",
        "batch_size",
        "eval_every",
        "eval_episodes",
        "checkpoint_every",
        "num_envs",
        "updates_per_step",
    ):
        v = getattr(args, name)
        if v is not None and v <= 0 and not (name == "warmup" and v == 0):
            raise StructPriorError(f"--{name.replace('_', '-')} must be positive, got {v}")
    if args.minutes is not None and not 0 < args.minutes < 1e6:
        raise StructPriorError(f"--minutes must be a positive number of minutes, got {args.minutes}")
    set_threads(args.threads)
    keep_freed_memory()
    cfg, run_dir = open_run(args)
    try:
        return _run(args, cfg, run_dir)
    except BaseException:
        if getattr(args, "created_out", False):  # refused before it wrote anything: leave no folder behind
            with contextlib.suppress(OSError):
                if set(os.listdir(run_dir)) <= {LOCK_NAME}:
                    (run_dir / LOCK_NAME).unlink(missing_ok=True)
                    run_dir.rmdir()
        raise


def _run(args, cfg: RunConfig | None, run_dir: Path) -> int:
    with run_lock(run_dir):  # one writer per run directory; the kernel releases it if we die
        init = None
        if args.resume:
            cfg, ck = resumed_run(args, run_dir)
        else:
            claim_new_run(run_dir)
            ck = None
            if cfg.init_from is not None:  # read again under the lock: the source may be a run being written
                init = load_checkpoint(args.init_from, actor=cfg.actor)
                if init["digest"]["sha256"] != cfg.init_from["sha256"]:
                    raise StructPriorError(f"--init-from {args.init_from} changed while this run started; run again")
        remove_leftovers(run_dir)
        trainer = start(args, cfg, run_dir, ck, init)
        trainer.time_limit_s = None if args.minutes is None else 60.0 * args.minutes
        return train(trainer, cfg, run_dir)


def train(trainer: TrainingLoop, cfg: RunConfig, run_dir: Path) -> int:
    old_handlers = install_signal_handlers(trainer)
    t0 = time.perf_counter()
    try:
        trainer.train()
    finally:
        trainer.close()
        for sig, h in old_handlers.items():
            signal.signal(sig, h)
    wall = time.perf_counter() - t0
    timed_out = trainer.out_of_time()
    if trainer.stop_requested and trainer.step < cfg.total_steps and not timed_out:
        print(f"stopped at step {trainer.step}; continue with: train --resume {run_dir}", file=sys.stderr)
        return 130
    if timed_out and trainer.step < cfg.total_steps:
        print(f"--minutes reached at step {trainer.step} (checkpoint saved); continue with: train --resume {run_dir}")
    ref = read_reference(run_dir) or {}
    ev, nan = trainer.last_eval, {"mean": float("nan")}
    print(
        f"{'so far' if timed_out and trainer.step < cfg.total_steps else 'done'}: {run_dir}  steps {trainer.step}  wall {wall:.0f} s  success {ev.get('success', float('nan')):.2f}  "
        f"RMSE {ev.get('rmse', float('nan')):.4f} m  (DLS: success {ref.get('success', nan)['mean']:.2f}, "
        f"RMSE {ref.get('rmse', nan)['mean']:.4f} m)"
    )
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="train", formatter_class=SettingsHelp,
                                description="Train an actor (SHAC or TD3) to track end-effector paths; "
                                            "every setting: train --settings.")  # fmt: skip
    # the flags that set a run field take their help and choices from its declaration (tools.config)
    p.add_argument("--robot", default=None, help=setting_help("robot"))
    p.add_argument("--actor", choices=CHOICES["actor"], default=None, help=setting_help("actor"))
    p.add_argument("--preset", choices=list(PRESETS), default=None, help=setting_help("preset", DEFAULT_PRESET))
    p.add_argument("--task", choices=list(TASKS), default=None, help=setting_help("task.variant"))
    p.add_argument("--trajectory", metavar="FAMILY[,FAMILY…]|FILE", default=None, help=setting_help("task.trajectory"))
    p.add_argument("--algo", choices=CHOICES["algo"], default=None, help=setting_help("algo"))
    p.add_argument("--sim", choices=CHOICES["sim"], default=None, help=setting_help("sim"))
    p.add_argument("--num-envs", type=int, help=setting_help("num_envs"))
    p.add_argument("--device", default=None, help=setting_help("device", "auto: cuda when torch sees one, else cpu"))
    p.add_argument("--compile", action="store_true", help=setting_help("compile", "off"))
    p.add_argument("--out", help="run directory (default runs/ROBOT_ACTOR_PRESET[_TASK]_seedS)")
    p.add_argument(
        "--resume", metavar="DIR", help="continue the run in DIR from its last checkpoint (with --steps: a new total)"
    )
    p.add_argument("--init-from", metavar="RUN", help="start the actor from RUN's checkpoint (same actor and robot); "
                   "'pretrained': the robot-agnostic GT that ships with structprior, on any --robot")
    p.add_argument("--minutes", type=float, help="end this session after M training minutes, with a checkpoint")
    p.add_argument(
        "--threads", type=int, help="torch CPU threads (default: 1 on machines with ≤ 2 cores, else torch's default)"
    )
    for flag, key in FLAG_KEYS.items():  # each sets one config key: its help is the key's (tools.settings)
        p.add_argument(f"--{flag.replace('_', '-')}", type=int, help=setting_help(key))
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field (repeatable)")
    p.add_argument("--rerun", action="store_true", help="also write a Rerun recording into the run directory")
    p.add_argument("--settings", action="store_true",
                   help="print every --set key with the preset's value, allowed values and help, and exit")  # fmt: skip
    return p


main = run_cli(_main, "train")

if __name__ == "__main__":
    sys.exit(main())
