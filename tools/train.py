"""`train`: TD3 on the tracking task with any actor and robot — the command line of ``tools.trainer``.

Run directory: config.json (the full resolved config: robot spec, task, networks, TD3, schedule),
prior.json, reference.json (the DLS controller on the same held-out targets), metrics.jsonl (one
line per evaluation), episodes.jsonl (one line per vector step in which episodes ended) and
checkpoint.pt. Checkpoints are atomic; SIGINT/SIGTERM saves one at the next checkpointable step
(PyBullet: when the running episodes end; a second signal stops at once and keeps the last one).
``--resume DIR`` continues exactly (see ``tools.trainer``).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

from agents.actors import ACTORS
from envs.task import TASKS
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text
from tools.checkpoint import CHECKPOINT_NAME, load_checkpoint
from tools.common import run_cli
from tools.config import PRESETS, SIMS, RunConfig, preset, split_overrides
from tools.trainer import Trainer, build_trainer, resolve_config, truncate_jsonl


def pick_device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise StructPriorError("--device cuda asked for, but this torch sees no CUDA device; use --device cpu")
    return name


def install_signal_handlers(trainer: Trainer) -> None:
    def handler(signum, frame):
        if trainer.stop_requested:
            raise KeyboardInterrupt  # second signal: stop now, the last checkpoint stays
        trainer.stop_requested = True
        print(
            f"\n{signal.Signals(signum).name}: saving a checkpoint when this episode ends "
            "(signal again to stop at once)",
            file=sys.stderr,
        )

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def set_threads(threads: int | None) -> None:
    """On a 2-core machine one torch thread trains faster than two: PyBullet, Rerun's writer and a
    second OpenMP thread otherwise fight for the cores (GT quick steps: 1.57× faster measured)."""
    if threads is None and (os.cpu_count() or 1) <= 2:
        threads = 1
    if threads is not None:
        if threads <= 0:
            raise StructPriorError(f"--threads must be positive, got {threads}")
        torch.set_num_threads(threads)


def parse_sets(items: list[str]) -> dict:
    """``--set actor_lr=1e-3 --set task.w_goal=0.5 --set robot.home=[...]``: any config field, JSON-typed."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise StructPriorError(f"--set takes KEY=VALUE, got '{item}'")
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def new_run(args) -> tuple[RunConfig, Path]:
    over = {"robot": args.robot, "actor": args.actor, "seed": args.seed, "device": pick_device(args.device)}
    over |= {"sim": args.sim, "num_envs": args.num_envs, "compile": args.compile}
    flags = {
        "updates_per_step": "updates_per_round",
        "eval_every": "eval_every",
        "eval_episodes": "eval_episodes",
        "checkpoint_every": "checkpoint_every",
        "steps": "total_steps",
        "warmup": "warmup_steps",
        "batch_size": "batch_size",
    }
    over |= {key: getattr(args, flag) for flag, key in flags.items() if getattr(args, flag) is not None}
    over |= parse_sets(args.set)
    robot_over = split_overrides(over)[2]
    cfg = preset(args.preset, args.task, **{k: v for k, v in over.items() if not k.startswith("robot.")})
    try:
        cfg = resolve_config(cfg, robot_over)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, StructPriorError):
            raise
        raise StructPriorError(f"robot '{cfg.robot}' cannot become a task: {exc}") from None
    task = "" if cfg.task.variant == "paper" else f"_{cfg.task.variant}"
    run_dir = Path(args.out or f"runs/{cfg.robot_spec['name']}_{cfg.actor}_{cfg.preset}{task}_seed{cfg.seed}")
    if run_dir.exists() and any(run_dir.iterdir()):
        raise StructPriorError(f"run directory {run_dir} exists; continue it with --resume {run_dir} or pick --out")
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict(), indent=1))
    return cfg, run_dir


def resumed_run(args) -> tuple[RunConfig, Path, dict]:
    run_dir = Path(args.resume)
    if not (run_dir / "config.json").is_file():
        raise StructPriorError(f"{run_dir} is not a run directory (no config.json); start a run with --out")
    if not (run_dir / CHECKPOINT_NAME).is_file():
        raise StructPriorError(
            f"{run_dir} has no {CHECKPOINT_NAME} yet (stopped before its first checkpoint); "
            "start a new run with --out NEWDIR"
        )
    try:
        cfg = RunConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    except (ValueError, KeyError, TypeError) as exc:
        raise StructPriorError(f"{run_dir}/config.json is not a valid run config ({exc})") from None
    for name in ("robot", "actor"):
        given = getattr(args, name)
        if given is not None and given != getattr(cfg, name):
            raise StructPriorError(f"{run_dir} is a run of {name} '{getattr(cfg, name)}', not '{given}'")
    ck = load_checkpoint(run_dir, robot=cfg.robot, actor=cfg.actor)
    if args.steps is not None:
        cfg = replace(cfg, td3=replace(cfg.td3, total_steps=args.steps))
        atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict(), indent=1))
    return cfg, run_dir, ck


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="train", description="Train an actor with TD3 on the tracking task.")
    p.add_argument("--robot", default=None, help="registered robot name or path to a serial-arm URDF (default iiwa)")
    p.add_argument("--actor", choices=list(ACTORS), default=None, help="default gt")
    p.add_argument("--preset", choices=list(PRESETS), default="quick")
    p.add_argument("--task", choices=list(TASKS), default=None, help="task variant (default: the preset's, paper)")
    p.add_argument("--steps", type=int, help="total environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="run directory (default runs/ROBOT_ACTOR_PRESET[_TASK]_seedS)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last checkpoint")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--sim", choices=list(SIMS), default="pybullet", help="training simulator")
    p.add_argument("--num-envs", type=int, default=1, help="envs stepped together (twin copies or PyBullet envs)")
    p.add_argument(
        "--threads", type=int, help="torch CPU threads (default: 1 on machines with ≤ 2 cores, else torch's default)"
    )
    p.add_argument("--compile", action="store_true", help="torch.compile the networks (slow start; see README)")
    p.add_argument(
        "--updates-per-step", type=int, help="TD3 updates per update round (one round per train_every transitions)"
    )
    p.add_argument("--warmup", type=int, help="uniform-random warm-up steps")
    p.add_argument("--batch-size", type=int)
    p.add_argument("--eval-every", type=int)
    p.add_argument("--eval-episodes", type=int)
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field (repeatable)")
    p.add_argument("--rerun", action="store_true", help="also write a Rerun recording into the run directory")
    return p


def _main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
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
    set_threads(args.threads)
    if args.resume:
        cfg, run_dir, ck = resumed_run(args)
    else:
        args.robot, args.actor = args.robot or "iiwa", args.actor or "gt"
        cfg, run_dir = new_run(args)
        ck = None
    logger = None
    if args.rerun:
        from tools.viz import TrainingRecorder

        logger = TrainingRecorder(run_dir, cfg)
    trainer = build_trainer(cfg, run_dir, logger)
    if ck is not None:
        trainer.restore(ck)
        truncate_jsonl(run_dir / "metrics.jsonl", trainer.step)
        truncate_jsonl(run_dir / "episodes.jsonl", trainer.step)
        print(f"resuming {run_dir} at step {trainer.step}", file=sys.stderr)
    else:
        trainer.prior.save(run_dir / "prior.json")
    install_signal_handlers(trainer)
    t0 = time.perf_counter()
    try:
        trainer.train()
    finally:
        trainer.close()
    wall = time.perf_counter() - t0
    if trainer.stop_requested and trainer.step < cfg.td3.total_steps:
        print(f"stopped at step {trainer.step}; continue with: train --resume {run_dir}", file=sys.stderr)
        return 130
    ref = json.loads((run_dir / "reference.json").read_text())
    ev = trainer.last_eval
    print(
        f"done: {run_dir}  steps {trainer.step}  wall {wall:.0f} s  success {ev.get('success', float('nan')):.2f}  "
        f"RMSE {ev.get('rmse', float('nan')):.4f} m  (DLS: success {ref['success']['mean']:.2f}, "
        f"RMSE {ref['rmse']['mean']:.4f} m)"
    )
    return 0


main = run_cli(_main, "train")

if __name__ == "__main__":
    sys.exit(main())
