"""The one trainer factory: a resolved :class:`RunConfig` wired into a :class:`agents.loop.TrainingLoop`
— its vector env (PyBullet or the kinematic twin; one arm or several), its learner
(:class:`agents.learner.TD3Learner` with a replay buffer, or :class:`agents.learner.SHACLearner`),
held-out evaluation in PyBullet and the DLS reference on the same targets. ``tools.train`` is its
command line; the loop itself, the learners and the checkpoint format live in ``agents``.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

import robots
from agents import ACTORS, AGNOSTIC_ACTORS, TD3, ReplayBuffer, TwinCritic, UniversalPolicy, make_actor
from agents.checkpoint import first_line
from agents.learner import SHACLearner, TD3Learner
from agents.loop import TrainingLoop
from agents.shac import SHAC
from envs.dls import DLSController
from envs.evaluation import HELD_OUT_SEED, run_episodes, summarize
from envs.multi import MultiRobotPyBulletEnv, MultiRobotTwinEnv
from envs.task import observation_layout
from envs.tracking_env import TrackingEnv
from envs.vector import make_vector_env
from structprior.errors import StructPriorError
from structprior.layout import ObsLayout
from structprior.prior import StructuralPrior
from structprior.torch_kinematics import TorchArm
from structprior.universal import RobotTable
from tools.common import resolve_robots, spec_chain_and_prior
from tools.config import DEFAULT_PRESET, PRESETS, SHAC_ON_TD3, RunConfig, preset, robot_names, split_overrides

TRAIN_SEED_OFFSET = 2**32  # training resets never use the held-out seeds (10⁶ + i)


def train_seed(run_seed: int) -> int:
    """The seed of a run's first reset, far from the held-out seeds."""
    return TRAIN_SEED_OFFSET + int(np.random.SeedSequence([run_seed, 0]).generate_state(1)[0])


def summary_row(step: int, summary: dict) -> dict:
    row = {"step": step}
    for k, v in summary.items():
        row[k] = v["mean"]
        row[f"{k}_std"] = v["std"]
    return row


def evaluation_row(episodes: list) -> dict:
    """The metrics.jsonl row of held-out ``episodes``: mean and std of each metric over all, and each
    robot's own means in a several-robot run; the target set it used (envs.evaluation)."""
    row = summary_row(0, summarize(r.metrics() for r in episodes))
    del row["step"]
    by_robot: dict[str, list] = {}
    for r in episodes:
        by_robot.setdefault(getattr(r, "robot", None), []).append(r)
    if len(by_robot) > 1:
        for name, eps in by_robot.items():
            row |= {f"{name}/{k}": v["mean"] for k, v in summarize(e.metrics() for e in eps).items()}
    row["target_seed0"] = HELD_OUT_SEED  # training evaluates on the validation set
    return row


# --- a new run's config ----------------------------------------------------------------------------
def pick_device(name: str) -> str:
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    check_device(name)
    return name


def check_device(device: str) -> None:
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise StructPriorError(f"device {device} asked for, but this torch sees no CUDA device; use cpu")
    index = device.partition(":")[2]
    if device.startswith("cuda") and index.isdigit() and int(index) >= torch.cuda.device_count():
        raise StructPriorError(f"device {device} asked for, but this torch sees {torch.cuda.device_count()} CUDA "
                               f"device(s), cuda:0 to cuda:{torch.cuda.device_count() - 1}")  # fmt: skip


def refuse_td3_settings(overrides: dict, said: dict, shac_preset: str | None) -> None:
    """SHAC reads none of td3.*: one given would be accepted and ignored, so it is refused, named as
    its source said it (``said``); ``shac_preset`` names the preset that chose SHAC, if one did."""
    td3 = [k for k in overrides if split_overrides({k: None})[1]["td3"]]
    if td3:
        name = said.get(td3[0], td3[0])
        why = f"; preset {shac_preset} trains SHAC (for TD3 add --algo td3)" if shac_preset else ""
        raise StructPriorError(f"{name} is a TD3 setting, which SHAC does not read{why}; SHAC's settings are "
                               "shac.* (train --settings lists them)")  # fmt: skip


def make_config(robot: str = "iiwa", actor: str = "gt", *, preset_name: str | None = None, algo: str | None = None,
                task: str | None = None, sim: str | None = None, num_envs: int | None = None, device: str = "auto",
                compile: bool = False, overrides: dict | None = None, said: dict | None = None) -> RunConfig:  # fmt: skip
    """A new run's whole config, checked and resolved (robot spec pinned by sha256, prior preset
    fixed), before any file is touched: the preset (default ``DEFAULT_PRESET``), what choosing SHAC,
    the simulator and several arms imply where not given, then ``overrides`` — any config key, bare
    or dotted, as ``--set`` takes them (``total_steps``, ``td3.batch_size``, ``robot.home``, …).
    ``said`` maps an override's key to the words its source used (``{"td3.batch_size": "--batch-size"}``),
    for errors. ``train`` and ``study`` both make their runs' configs here."""
    name = preset_name or DEFAULT_PRESET
    if name not in PRESETS:
        raise StructPriorError(f"unknown preset '{name}'; known: {', '.join(PRESETS)}")
    base, overrides = PRESETS[name], dict(overrides or {})
    algo_given, algo = algo is not None, algo or base.algo
    if algo == "shac":
        refuse_td3_settings(overrides, said or {}, None if algo_given else name)
    over = {"robot": robot, "actor": actor, "device": pick_device(device), "algo": algo}
    if algo == "shac" and base.algo != "shac":  # SHAC on a TD3 preset: its schedule (tools.config)
        over |= SHAC_ON_TD3
    # the robot-agnostic actor trains in the twin by default (several arms at once), as SHAC must
    sim = sim or ("kinematic" if algo == "shac" or actor in AGNOSTIC_ACTORS else base.sim)
    arms = len(robot_names(robot))
    if num_envs:
        envs = num_envs
    elif sim == "pybullet" and arms > 1:  # one env per arm (each vector step steps them in turn)
        envs = arms
    else:  # the preset's (or SHAC's) count, at least one env per arm
        envs = max(over.get("num_envs", base.num_envs if sim == base.sim else 1), arms)
    over |= {"sim": sim, "num_envs": envs, "compile": compile} | overrides
    robot_over = split_overrides(over)[2]
    cfg = preset(name, task, **{k: v for k, v in over.items() if not k.startswith("robot.")})
    check_device(cfg.device)
    try:
        return resolve_config(cfg, robot_over)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, StructPriorError):
            raise
        raise StructPriorError(f"robot '{cfg.robot}' cannot become a task: {exc}") from None


# --- wiring: the real env, agent and evaluation of a RunConfig ----------------------------------------
def resolve_specs(cfg: RunConfig, robot_overrides: dict | None = None) -> list[robots.RobotSpec]:
    """The run's robots (one, or several for a robot-agnostic actor): the specs recorded in its
    config, else resolved from ``cfg.robot`` (comma-separated names or URDFs, + overrides)."""
    if cfg.robot_spec is not None:
        recorded = cfg.robot_spec if isinstance(cfg.robot_spec, list) else [cfg.robot_spec]
        return [robots.RobotSpec.from_dict(d) for d in recorded]
    return resolve_robots(cfg.robot, **(robot_overrides or {}))


def resolve_config(cfg: RunConfig, robot_overrides: dict | None = None) -> RunConfig:
    """``cfg`` with its robot spec(s) and prior preset fixed (what config.json records)."""
    specs = [s.pinned() for s in resolve_specs(cfg, robot_overrides)]  # each URDF by sha256 (issue 30)
    recorded = [s.to_dict() for s in specs] if len(robot_names(cfg.robot)) > 1 else specs[0].to_dict()
    preset = resolve_prior_preset(cfg, specs[0]) if len(specs) == 1 else ("urdf" if cfg.prior == "auto" else cfg.prior)
    return replace(cfg, robot_spec=recorded, prior=preset)


def resolve_prior_preset(cfg: RunConfig, spec: robots.RobotSpec) -> str:
    if cfg.prior == "auto":
        return "paper" if cfg.preset == "paper" and spec.name == "iiwa" and cfg.actor in ACTORS else "urdf"
    return cfg.prior


def memory_bytes(device: str) -> int | None:
    """Physical memory of ``device`` (the GPU's own, or this machine's RAM), if known."""
    if device.startswith("cuda"):
        return torch.cuda.get_device_properties(torch.device(device)).total_memory
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return None


def load_actor(agent: TD3 | SHAC, state: dict, source: str) -> None:
    """Start ``agent``'s actor (and TD3's target actor) from ``state`` (``--init-from``)."""
    nets = [agent.actor] + ([agent.actor_target] if hasattr(agent, "actor_target") else [])
    try:
        for net in nets:
            net.load_state_dict(state)
    except (RuntimeError, TypeError, KeyError) as exc:
        raise StructPriorError(f"--init-from {source}: its actor does not fit this run's ({first_line(exc)})") from None


def load_value_critic(agent: SHAC, state: dict, source: str) -> None:
    """Start a SHAC ``agent``'s value critic, its target and the observation statistics the critic
    reads from another SHAC run's agent ``state`` (``--init-from`` between SHAC runs)."""
    try:
        agent.load_critic(state)
    except ValueError as exc:
        raise StructPriorError(f"--init-from {source}: its value critic does not fit this run's ({first_line(exc)})") from None


def check_buffer_fits(cfg: RunConfig, state_dim: int, action_dim: int) -> None:
    """Refuse a replay buffer larger than the device's memory (it is allocated whole, up front)."""
    need = cfg.td3.buffer_size * (2 * state_dim + action_dim + 2) * 4
    have = memory_bytes(cfg.device)
    if have is not None and need > 0.8 * have:
        raise StructPriorError(
            f"td3.buffer_size {cfg.td3.buffer_size} needs {need / 2**30:.1f} GiB for the replay buffer, "
            f"more than {cfg.device} has ({have / 2**30:.1f} GiB); lower td3.buffer_size"
        )


def build_agent(cfg: RunConfig, prior: StructuralPrior, layout: ObsLayout, a_max: float,
                action_dim: int | None = None) -> TD3 | SHAC:  # fmt: skip
    """The run's learner: TD3 (actor + twin critics) or SHAC (actor + its value critic); actions
    have ``action_dim`` entries (default the prior's N; the robot-agnostic actor's: MAX_JOINTS)."""
    torch.manual_seed(cfg.seed)
    actor = make_actor(cfg.actor, prior, cfg.net, a_max, layout)
    if cfg.algo == "shac":
        return SHAC(actor, layout.dim, cfg.shac, cfg.device, seed=cfg.seed)
    critic = TwinCritic(layout.dim, action_dim or prior.n, cfg.net.critic_hidden)
    return TD3(actor, critic, a_max, cfg.td3, cfg.device)


def make_learner(cfg: RunConfig, env, agent: TD3 | SHAC, buffer: ReplayBuffer | None) -> TD3Learner | SHACLearner:
    if cfg.algo == "shac":
        return SHACLearner(agent, env, cfg.seed)
    return TD3Learner(agent, env, buffer, cfg.td3, cfg.seed)


def build_trainer(cfg: RunConfig, run_dir: Path, callbacks=()) -> TrainingLoop:
    """The real thing: vector env of ``cfg.sim``, the learner of ``cfg.algo`` with ``cfg.actor``,
    evaluation in PyBullet."""
    if cfg.robot_spec is None or cfg.prior == "auto":
        raise StructPriorError("build_trainer needs a resolved config (robot_spec and prior set; see tools.train)")
    if cfg.actor in AGNOSTIC_ACTORS:
        return build_agnostic_trainer(cfg, run_dir, callbacks)
    spec = robots.RobotSpec.from_dict(cfg.robot_spec)
    _, prior = spec_chain_and_prior(spec, cfg.prior)
    layout = observation_layout(cfg.task, prior.n)
    shac = cfg.algo == "shac"
    if not shac:
        check_buffer_fits(cfg, layout.dim, prior.n)
    env = make_vector_env(cfg.sim, spec, cfg.num_envs, cfg.task, cfg.device, cfg.compile)
    try:
        agent = build_agent(cfg, prior, layout, env.a_max)
        buffer = None if shac else ReplayBuffer(layout.dim, prior.n, cfg.td3.buffer_size, cfg.device)
    except RuntimeError as exc:  # torch's allocation failure: CPU "can't allocate", CUDA "out of memory"
        env.close()
        if "alloc" not in str(exc) and "out of memory" not in str(exc):
            raise
        raise StructPriorError(
            f"not enough memory for this run's networks and replay buffer ({first_line(exc)}); "
            "lower the net.* sizes or td3.buffer_size"
        ) from None
    if cfg.compile and not shac:
        agent.compile()
    eval_env = TrackingEnv(spec, cfg.task)  # evaluation always runs in PyBullet

    def evaluate_fn(policy):
        episodes = run_episodes(eval_env, policy, cfg.eval_episodes)
        return evaluation_row(episodes), episodes

    def reference_fn():
        dls = DLSController.for_env(eval_env)
        summary = summarize(r.metrics() for r in run_episodes(eval_env, dls, cfg.eval_episodes))
        return {"policy": "dls", "episodes": cfg.eval_episodes, **summary}

    extra = {"prior": prior.to_dict(), "layout": layout.to_dict(), "a_max": env.a_max}
    return TrainingLoop(cfg, run_dir, env, make_learner(cfg, env, agent, buffer), evaluate_fn, reference_fn,
                        callbacks, extra, spec=spec, prior=prior, eval_env=eval_env,
                        train_seed=train_seed(cfg.seed))  # fmt: skip


def agnostic_parts(cfg: RunConfig) -> tuple[list[robots.RobotSpec], list[StructuralPrior]]:
    specs = resolve_specs(cfg)
    return specs, [spec_chain_and_prior(spec, cfg.prior)[1] for spec in specs]


def build_agnostic_trainer(cfg: RunConfig, run_dir: Path, callbacks=()) -> TrainingLoop:
    """A robot-agnostic actor (method §11) on one or several arms: their twins in one vector env, or
    (TD3, ``sim`` pybullet) their PyBullet envs round-robin; evaluation on each arm's PyBullet env
    (mean and per-robot metrics in metrics.jsonl)."""
    specs, priors = agnostic_parts(cfg)
    if cfg.sim == "pybullet":
        env = MultiRobotPyBulletEnv(specs, priors, cfg.num_envs, cfg.task)
    else:
        env = MultiRobotTwinEnv(specs, priors, cfg.num_envs, cfg.task, cfg.device)
    layout, shac = env.layout, cfg.algo == "shac"
    try:
        if not shac:
            check_buffer_fits(cfg, layout.dim, env.n)
        agent = build_agent(cfg, priors[0], layout, 1.0, env.n)
        buffer = None if shac else ReplayBuffer(layout.dim, env.n, cfg.td3.buffer_size, cfg.device)
    except BaseException:
        env.close()
        raise
    eval_envs = [TrackingEnv(spec, cfg.task) for spec in specs]
    tables = [RobotTable(prior, e.layout, e.a_max, TorchArm(spec.urdf, spec.base, spec.ee))
              for prior, e, spec in zip(priors, eval_envs, specs)]  # fmt: skip

    def evaluate_fn(policy):
        episodes = []
        for spec, e, table in zip(specs, eval_envs, tables):
            for rec in run_episodes(e, UniversalPolicy(policy.actor, table, policy.device), cfg.eval_episodes):
                rec.robot = spec.name
                episodes.append(rec)
        return evaluation_row(episodes), episodes

    def reference_fn():
        per = {}
        for spec, e in zip(specs, eval_envs):
            per[spec.name] = summarize(r.metrics() for r in run_episodes(e, DLSController.for_env(e), cfg.eval_episodes))
        pooled = {k: {"mean": float(np.mean([p[k]["mean"] for p in per.values()])),
                      "std": float(np.mean([p[k]["std"] for p in per.values()]))} for k in next(iter(per.values()))}  # fmt: skip
        return {"policy": "dls", "episodes": cfg.eval_episodes, **pooled, "per_robot": per}

    extra = {"prior": priors[0].to_dict(), "layout": layout.to_dict(), "a_max": 1.0}
    return TrainingLoop(cfg, run_dir, env, make_learner(cfg, env, agent, buffer), evaluate_fn, reference_fn,
                        callbacks, extra, close_after=tuple(eval_envs[1:]), spec=specs[0], prior=priors[0],
                        eval_env=eval_envs[0], train_seed=train_seed(cfg.seed))  # fmt: skip
