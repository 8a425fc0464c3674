"""`train`: TD3 on the PyBullet tracking task with any actor, with evaluation, checkpoints and resume.

Run directory: config.json (the full resolved config), prior.json, reference.json (the DLS
controller on the same held-out targets), metrics.jsonl (one line per evaluation), episodes.jsonl
(one line per training episode) and checkpoint.pt (networks, optimisers, replay buffer, RNG states,
counters). Checkpoints are written atomically at episode boundaries every ``checkpoint_every``
steps and on SIGINT/SIGTERM (after the running episode ends; a second signal stops at once and
keeps the last checkpoint). Because every episode's reset seed derives from the run seed and the
episode index, a resumed run continues exactly as an uninterrupted one would (same device).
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

import numpy as np
import torch
from tqdm import tqdm

from agents import TD3, ReplayBuffer, RunConfig, TwinCritic, make_actor, preset
from agents.actors import ACTORS
from agents.config import PRESETS
from envs import TrackingEnv
from envs.dls import DLSController
from envs.evaluation import evaluate_policy, run_episodes, summarize
from envs.kinematic_env import KinematicTrackingVectorEnv
from structprior.errors import StructPriorError
from structprior.files import atomic_write_text
from structprior.prior import StructuralPrior
from tools.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_checkpoint
from tools.common import chain_and_prior, run_cli

TRAIN_SEED_OFFSET = 2**32  # training resets never use the held-out seeds (10⁶ + i)


class ActorPolicy:
    """A trained actor as an ``act(obs) → action`` policy for evaluation."""

    def __init__(self, actor: torch.nn.Module, device="cpu"):
        self.actor, self.device = actor.eval(), device
        self.name = getattr(actor, "kind", "actor")

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.actor(torch.as_tensor(obs, dtype=torch.float32, device=self.device)[None])[0].cpu().numpy()


def episode_seed(run_seed: int, episode: int) -> int:
    return TRAIN_SEED_OFFSET + int(np.random.SeedSequence([run_seed, episode]).generate_state(1)[0])


def pick_device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise StructPriorError("--device cuda asked for, but this torch sees no CUDA device; use --device cpu")
    return name


def build_agent(cfg: RunConfig, prior: StructuralPrior, a_max: float, device: str) -> TD3:
    torch.manual_seed(cfg.seed)
    actor = make_actor(cfg.actor, prior, cfg.net, a_max)
    critic = TwinCritic(2 * prior.n + 6, prior.n, cfg.net.critic_hidden)
    return TD3(actor, critic, a_max, cfg.td3, device)


def summary_row(step: int, summary: dict) -> dict:
    row = {"step": step}
    for k, v in summary.items():
        row[k] = v["mean"]
        row[f"{k}_std"] = v["std"]
    return row


def _truncate_jsonl(path: Path, step: int, key: str = "step") -> None:
    """Drop log lines written after the checkpoint we resume from (they will be written again)."""
    if not path.exists():
        return
    keep = [ln for ln in path.read_text().splitlines() if ln.strip() and json.loads(ln)[key] <= step]
    atomic_write_text(path, "".join(ln + "\n" for ln in keep))


def _append_jsonl(path: Path, row: dict) -> None:
    with path.open("a") as fh:
        fh.write(json.dumps(row) + "\n")


class Trainer:
    """Holds the mutable state of one run; ``cfg`` and the prior stay immutable."""

    def __init__(self, cfg: RunConfig, run_dir: Path, logger=None):
        self.cfg, self.run_dir = cfg, run_dir
        _, self.prior, self.spec = chain_and_prior(cfg.robot)
        self.device = cfg.device
        if cfg.sim == "kinematic":
            self.env = KinematicTrackingVectorEnv(self.spec, cfg.num_envs, self.device, compile=cfg.compile)
        else:
            self.env = TrackingEnv(self.spec)
        self.eval_env = TrackingEnv(self.spec)  # evaluation always runs in PyBullet
        self.a_max = self.env.a_max
        self.agent = build_agent(cfg, self.prior, self.a_max, self.device)
        if cfg.compile:
            self.agent.compile()
        state_dim = 2 * self.prior.n + 6
        self.buffer = ReplayBuffer(state_dim, self.prior.n, cfg.td3.buffer_size, self.device)
        self.rng = np.random.default_rng(cfg.seed)
        self.gen = torch.Generator(device=self.device).manual_seed(cfg.seed)
        self.step = 0
        self.episode = 0
        self.last_eval: dict = {}
        self.logger = logger  # optional hook with .scalars(step, dict) and .evaluation(step, trainer)
        self.stop_requested = False
        self.t_start = time.perf_counter()
        self.wall_before = 0.0  # wall seconds of earlier sessions of this run (resume)

    # --- persistence --------------------------------------------------------------------------
    def payload(self) -> dict:
        return {
            "config": self.cfg.to_dict(),
            "prior": self.prior.to_dict(),
            "a_max": self.a_max,
            "step": self.step,
            "episode": self.episode,
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "np_rng": self.rng.bit_generator.state,
            "torch_gen": self.gen.get_state(),
            "torch_rng": torch.get_rng_state(),
            "vector_env": self.env.state_dict() if self.cfg.sim == "kinematic" else None,
            "vector_returns": getattr(self, "vec_returns", None),
            "last_eval": self.last_eval,
            "wall_s": self.wall_before + time.perf_counter() - self.t_start,
        }

    def save(self) -> None:
        save_checkpoint(self.run_dir / CHECKPOINT_NAME, self.payload())

    def restore(self, ck: dict) -> None:
        self.agent.load_state_dict(ck["agent"])
        self.buffer.load_state_dict(ck["buffer"])
        self.rng.bit_generator.state = ck["np_rng"]
        self.gen.set_state(ck["torch_gen"])
        torch.set_rng_state(ck["torch_rng"])
        self.step, self.episode = int(ck["step"]), int(ck["episode"])
        self.last_eval = dict(ck.get("last_eval", {}))
        self.wall_before = float(ck.get("wall_s", 0.0))
        self.t_start = time.perf_counter()
        if self.cfg.sim == "kinematic" and ck.get("vector_env") is not None:
            self.env.load_state_dict(ck["vector_env"])
            self.vec_returns = ck["vector_returns"].to(self.device)

    # --- evaluation ---------------------------------------------------------------------------
    def evaluate(self) -> dict:
        policy = ActorPolicy(self.agent.actor, self.device)
        episodes = run_episodes(self.eval_env, policy, self.cfg.eval_episodes)
        self.agent.actor.train()
        row = summary_row(self.step, summarize(r.metrics() for r in episodes))
        row["wall_s"] = self.wall_before + time.perf_counter() - self.t_start  # training wall time so far
        _append_jsonl(self.run_dir / "metrics.jsonl", row)
        self.last_eval = {"success": row["success"], "rmse": row["rmse"]}
        if self.logger:  # the first held-out episode doubles as the recorded rollout
            self.logger.evaluation(self.step, self, row, episodes[0])
        return row

    def metrics_at(self, step: int) -> bool:
        path = self.run_dir / "metrics.jsonl"
        return path.exists() and any(json.loads(ln)["step"] == step for ln in path.read_text().splitlines() if ln)

    def write_reference(self) -> None:
        path = self.run_dir / "reference.json"
        if path.exists():
            return
        summary, _ = evaluate_policy(self.eval_env, DLSController.for_env(self.eval_env), self.cfg.eval_episodes)
        atomic_write_text(path, json.dumps({"policy": "dls", "episodes": self.cfg.eval_episodes, **summary}, indent=1))

    # --- the loop -----------------------------------------------------------------------------
    def update_round(self, losses: dict) -> dict:
        """``updates_per_round`` TD3 updates; the last actor loss is kept between delayed updates."""
        td = self.cfg.td3
        for _ in range(td.updates_per_round):
            last_actor = {k: v for k, v in losses.items() if k == "actor_loss"}
            losses = last_actor | self.agent.update(self.buffer.sample(td.batch_size, self.gen), self.gen)
        return losses

    def run_episode(self) -> dict:
        cfg, td = self.cfg, self.cfg.td3
        obs, _ = self.env.reset(seed=episode_seed(cfg.seed, self.episode))
        ep_return, losses, done = 0.0, {}, False
        while not done:
            if self.step < td.warmup_steps:
                a = self.rng.uniform(-self.a_max, self.a_max, self.prior.n)
            else:
                a = self.agent.act(obs, td.exploration_noise, self.rng)
            obs2, r, terminated, truncated, _ = self.env.step(a)
            self.buffer.add(obs, a, r, obs2, terminated)
            obs, ep_return, done = obs2, ep_return + r, terminated or truncated
            self.step += 1
            if self.step > td.warmup_steps and self.step % td.train_every == 0:
                losses = self.update_round(losses)
            if self.step % cfg.eval_every == 0:
                self.evaluate()
            self.bar.update(1)
        self.episode += 1
        row = {"step": self.step, "episode": self.episode, "return": ep_return, **losses}
        _append_jsonl(self.run_dir / "episodes.jsonl", row)
        if self.logger:
            self.logger.scalars(self.step, row)
        return row

    def run_vector_round(self) -> dict:
        """Kinematic twin: ``episode_steps`` vector steps of E envs (E·200 transitions)."""
        cfg, td, env = self.cfg, self.cfg.td3, self.env
        E, n = env.num_envs, self.prior.n
        if not hasattr(self, "vec_obs"):
            if getattr(self, "vec_returns", None) is None:  # fresh run (a resumed one has its env state)
                env.reset(seed=episode_seed(cfg.seed, 0))
                self.vec_returns = torch.zeros(E, device=self.device)
            self.vec_obs = env.obs()
        finished, losses = [], {}
        for _ in range(env.cfg.episode_steps):
            if self.step >= td.total_steps or self.stop_requested:
                break
            obs = self.vec_obs
            if self.step < td.warmup_steps:
                a = (torch.rand(E, n, generator=self.gen, device=self.device) * 2 - 1) * self.a_max
            else:
                with torch.no_grad():
                    a = self.agent.actor(obs)
                a = a + torch.randn(a.shape, generator=self.gen, device=self.device) * (
                    td.exploration_noise * self.a_max
                )
                a = a.clamp(-self.a_max, self.a_max)
            live = ~env.needs_reset  # next-step autoreset: this step only resets the others
            obs2, r, term, trunc, _ = env.step(a)
            self.buffer.add_batch(obs[live], a[live], r[live], obs2[live], term[live])
            self.vec_returns = torch.where(live, self.vec_returns + r, torch.zeros_like(r))
            done = (term | trunc) & live
            finished += self.vec_returns[done].tolist()
            self.vec_obs = obs2
            before = self.step
            self.step += int(live.sum())
            if self.step > td.warmup_steps:
                losses = self.update_round(losses)
            if self.step // cfg.eval_every > before // cfg.eval_every:
                self.evaluate()
            self.bar.update(self.step - before)
        self.episode += len(finished)
        row = {"step": self.step, "episode": self.episode, **losses}
        if finished:  # rounds and episodes drift apart by the autoreset step; log returns when they end
            row["return"] = float(np.mean(finished))
        _append_jsonl(self.run_dir / "episodes.jsonl", row)
        if self.logger:
            self.logger.scalars(self.step, row)
        return row

    def train(self) -> None:
        cfg = self.cfg
        total = cfg.td3.total_steps
        self.write_reference()
        if self.logger:
            self.logger.start(self)
        next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        self.bar = tqdm(total=total, initial=self.step, desc=f"{cfg.actor}/{cfg.robot}", unit="step", smoothing=0.05)
        with self.bar:
            collect = self.run_vector_round if cfg.sim == "kinematic" else self.run_episode
            while self.step < total and not self.stop_requested:
                collect()
                self.bar.set_postfix(success=self.last_eval.get("success"), rmse=self.last_eval.get("rmse"))
                if self.step >= next_ckpt or self.step >= total or self.stop_requested:
                    if self.step >= total and not self.metrics_at(self.step):
                        self.evaluate()
                    self.save()
                    next_ckpt = (self.step // cfg.checkpoint_every + 1) * cfg.checkpoint_every

    def close(self) -> None:
        self.env.close()
        self.eval_env.close()
        if self.logger:
            self.logger.close()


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
    """``--set actor_lr=1e-3 --set train_every=1``: any RunConfig/TD3Config field, JSON-typed value."""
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
    if args.updates_per_step is not None:
        over["updates_per_round"] = args.updates_per_step
    for flag, key in (("eval_every", "eval_every"), ("eval_episodes", "eval_episodes")):
        if getattr(args, flag) is not None:
            over[key] = getattr(args, flag)
    if args.checkpoint_every is not None:
        over["checkpoint_every"] = args.checkpoint_every
    for flag, key in (("steps", "total_steps"), ("warmup", "warmup_steps"), ("batch_size", "batch_size")):
        if getattr(args, flag) is not None:
            over[key] = getattr(args, flag)
    over.update(parse_sets(args.set))
    try:
        cfg = preset(args.preset, **over)
    except (TypeError, ValueError) as exc:
        raise StructPriorError(f"bad config override: {exc}") from None
    run_dir = Path(args.out or f"runs/{cfg.robot}_{cfg.actor}_{cfg.preset}_seed{cfg.seed}")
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
    p.add_argument("--robot", default=None, help="registered robot (default iiwa)")
    p.add_argument("--actor", choices=list(ACTORS), default=None, help="default gt")
    p.add_argument("--preset", choices=list(PRESETS), default="quick")
    p.add_argument("--steps", type=int, help="total environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", help="run directory (default runs/ROBOT_ACTOR_PRESET_seedS)")
    p.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its last checkpoint")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto")
    p.add_argument("--sim", choices=["pybullet", "kinematic"], default="pybullet", help="training simulator")
    p.add_argument("--num-envs", type=int, default=1, help="kinematic twin copies (--sim kinematic)")
    p.add_argument(
        "--threads", type=int, help="torch CPU threads (default: 1 on machines with ≤ 2 cores, else torch's default)"
    )
    p.add_argument("--compile", action="store_true", help="torch.compile the networks (slow start; see README)")
    p.add_argument("--updates-per-step", type=int, help="TD3 updates per (vector) step")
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
    if args.sim == "pybullet" and args.num_envs != 1:
        raise StructPriorError("--num-envs needs --sim kinematic (the PyBullet path runs one env)")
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
    trainer = Trainer(cfg, run_dir, logger)
    if ck is not None:
        trainer.restore(ck)
        _truncate_jsonl(run_dir / "metrics.jsonl", trainer.step)
        _truncate_jsonl(run_dir / "episodes.jsonl", trainer.step)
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
