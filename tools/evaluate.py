"""`evaluate RUN_DIR_OR_CHECKPOINT [--episodes N] [--stability] [--robot R]`: method §7 metrics of a
trained actor on its robot's held-out targets (in PyBullet, on the run's task), mean ± std, with the
DLS reference beside it. Writes ``evaluation.json`` next to the checkpoint. A robot-agnostic run
(actor ``ugt``) is evaluated on each robot it trained on, or zero-shot on ``--robot NAME|URDF[,…]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import torch

import robots
from agents import AGNOSTIC_ACTORS, ActorPolicy, UniversalPolicy, make_actor
from agents.checkpoint import first_line, load_checkpoint, resolve_checkpoint
from envs import TrackingEnv
from envs.dls import DLSController
from envs.evaluation import STABILITY_LEVELS, TARGET_SETS, evaluate_policy, format_table, stability_study
from envs.task import TaskConfig
from structprior.errors import StructPriorError, printable
from structprior.files import atomic_write_text
from structprior.layout import ObsLayout
from structprior.prior import StructuralPrior
from structprior.torch_kinematics import TorchArm
from structprior.universal import MAX_JOINTS, RobotTable
from tools.common import (log_test_use, resolve_robots, run_cli, set_threads, spec_chain_and_prior, test_arms_in,
                          with_trajectory)
from tools.config import RunConfig
from tools.pretrained import resolve_run


def load_policy(path: str) -> tuple[ActorPolicy, RunConfig, dict]:
    """Rebuild the actor of a checkpoint (untrusted input: digest, finite values, config, shapes checked)."""
    ck = load_checkpoint(path)
    try:
        cfg = RunConfig.from_dict(ck["config"])
        for spec in cfg.robot_spec if isinstance(cfg.robot_spec, list) else [cfg.robot_spec]:
            robots.RobotSpec.from_dict(spec)
        prior = StructuralPrior.from_dict(ck["prior"], where=f"{path} (prior)")
        layout = ObsLayout.from_dict(ck["layout"])
        actor = make_actor(cfg.actor, prior, cfg.net, float(ck["a_max"]), layout)
        actor.load_state_dict(ck["agent"]["actor"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # StructPriorError included: name the file
        raise StructPriorError(f"{path} does not hold a usable actor ({first_line(exc)})") from None
    return ActorPolicy(actor), cfg, ck


def evaluate_dls(args) -> int:
    """`evaluate dls --robot R`: the reference controller's table (and stability study) alone."""
    env = TrackingEnv(robots.resolve(args.robot or "iiwa", **({"ee": args.ee} if args.ee else {})),
                      with_trajectory(None, args.trajectory, args.followable))  # fmt: skip
    dls = DLSController.for_env(env)
    summary = {"dls": evaluate_policy(env, dls, args.episodes, seed0=seed0(args))[0]}
    print(f"dls on {env.spec_robot.name}, {args.episodes} {args.targets} episodes")
    print(format_table(summary))
    if args.stability:
        study = stability_study(env, dls, args.episodes, seed0=seed0(args))
        print("\nstability study (method §7)")
        print(format_table({f"σ_q={s:.2f}": v for s, v in study.items()}))
    env.close()
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="evaluate", description=__doc__.split("\n")[0])
    p.add_argument("run", metavar="RUN_DIR_OR_CHECKPOINT", help="or 'dls' for the reference controller alone, or "
                   "'pretrained' for the robot-agnostic GT that ships with structprior (tools/pretrained.py)")
    p.add_argument("--robot", help="robot name or URDF for 'dls' (default iiwa); a run evaluates on its own robot, "
                   "a ugt run also on any other arm (comma-separated)")  # fmt: skip
    p.add_argument("--ee", metavar="LINK", help="end-effector link of the --robot URDF(s) of a ugt run's zero-shot "
                   "evaluation (a branching arm, e.g. with a gripper)")  # fmt: skip
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--targets", choices=list(TARGET_SETS), default="validation",
                   help="validation (default: what every choice is made on) or test (only to report a final "
                        "result; each use is logged in results/test_log.jsonl)")  # fmt: skip
    p.add_argument("--trajectory", metavar="FAMILY[,FAMILY…]|FILE", help="the reference to follow instead of the "
                   "run's: line, arc, figure8, spline (sampled per episode) or a CSV/NPY file of t, x, y, z rows "
                   "(s, m, base frame)")  # fmt: skip
    p.add_argument("--followable", action="store_true", help="draw only references the arm can follow (task."
                   "followable: a kinematic DLS run checks each; lines no controller can track are redrawn)")
    p.add_argument("--stability", action="store_true", help="run the method §7 perturbation study too")
    p.add_argument(
        "--threads", type=int, help="torch CPU threads (default: 1 on machines with ≤ 2 cores, else torch's default)"
    )
    return p


def seed0(args) -> int:
    return TARGET_SETS[args.targets]


def _main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    set_threads(args.threads)
    if not 1 <= args.episodes <= 10_000:
        raise StructPriorError(f"--episodes must be between 1 and 10000, got {args.episodes}")
    arms = test_arms_in(args.robot)
    if args.targets == "test" or arms:
        log_test_use(["evaluate", *(sys.argv[1:] if argv is None else argv)], targets=args.targets, test_arms=arms)
    if args.run == "dls":
        return evaluate_dls(args)
    args.run = resolve_run(args.run)
    if args.run.endswith(".onnx"):
        return evaluate_file(args)
    path = resolve_checkpoint(args.run).parent / "evaluation.json"  # a policy file writes nothing
    if os.path.lexists(path) and not path.is_file():  # checked before minutes of evaluation, not after
        raise StructPriorError(f"{path} is not a regular file, and evaluate writes its results there; move it away")
    policy, cfg, ck = load_policy(args.run)
    if cfg.actor in AGNOSTIC_ACTORS:
        return evaluate_agnostic(args, policy, cfg, ck, path)
    if args.ee:
        raise StructPriorError(f"{args.run} is bound to its robot's chain; --ee is for dls and ugt runs on other arms")
    if args.robot is not None and args.robot != cfg.robot:
        raise StructPriorError(
            f"{args.run} is a policy of robot '{cfg.robot}'; actors are bound to their robot's joints, drop --robot"
            " (the robot-agnostic actor ugt runs on any arm)"
        )
    task = with_trajectory(cfg.task, args.trajectory, args.followable)
    env = TrackingEnv(robots.RobotSpec.from_dict(cfg.robot_spec), task)
    dls = DLSController.for_env(env)
    with torch.no_grad():
        results = {
            cfg.actor: evaluate_policy(env, policy, args.episodes, seed0=seed0(args))[0],
            "dls": evaluate_policy(env, dls, args.episodes, seed0=seed0(args))[0],
        }
    print(f"{cfg.actor} on {cfg.robot}, step {ck['step']}, {args.episodes} {args.targets} episodes, trajectory "
          f"{printable(env.cfg.trajectory)}")
    print(format_table(results))
    out = {"step": ck["step"], "robot": cfg.robot, "actor": cfg.actor, "episodes": args.episodes,
           "targets": args.targets, "followable": task.followable, "metrics": results}  # fmt: skip
    if args.stability:
        pols = ((cfg.actor, policy), ("dls", dls))
        study = {name: stability_study(env, pol, args.episodes, seed0=seed0(args)) for name, pol in pols}
        keys = ("negative_dV_ratio", "final_error", "recovery_step", "stability_success")
        print("\nstability study (method §7)")
        for sigma in STABILITY_LEVELS:
            sub = {n: {k: study[n][sigma][k] for k in keys} for n in study}
            print(f"\nσ_q = {sigma:.2f} rad\n{format_table(sub)}")
        out["stability"] = {n: {str(s): v for s, v in study[n].items()} for n in study}
    env.close()
    atomic_write_text(path, json.dumps(out, indent=1))
    print(f"\nwrote {path}")
    return 0


def evaluate_file(args) -> int:
    """`evaluate POLICY.onnx`: an exported policy (structprior.policy, onnxruntime) on the robot and task
    its metadata names (``--robot``: the same arm from another URDF path), beside the DLS controller."""
    from structprior.policy import load

    if args.stability or args.ee:
        raise StructPriorError("--stability and --ee are for checkpoints; evaluate the run directory instead")
    policy = load(args.run)
    try:
        spec = robots.RobotSpec.from_dict(policy.meta["robot_spec"])
        task = TaskConfig.from_dict(dict(policy.meta["task"]))
    except (KeyError, TypeError) as exc:
        raise StructPriorError(f"{args.run}: its robot or task metadata is unusable ({first_line(exc)})") from None
    if args.robot:
        spec = resolve_robots(args.robot)[0]
    env = TrackingEnv(spec, with_trajectory(task, args.trajectory, args.followable))
    try:
        if env.layout.to_dict() != policy.layout.to_dict() or list(env.chain.names) != policy.joint_names:
            raise StructPriorError(f"{args.run} reads {policy.obs_dim} values for joints {policy.joint_names}; "
                                   f"this arm ({spec.name}) gives {env.layout.dim} for {env.chain.names}")
        results = {policy.name: evaluate_policy(env, policy, args.episodes, seed0=seed0(args))[0],
                   "dls": evaluate_policy(env, DLSController.for_env(env), args.episodes, seed0=seed0(args))[0]}
    finally:
        env.close()
    print(f"{policy.name} (policy file) on {printable(spec.name)}, step {printable(str(policy.meta['source'].get('step')))}, "
          f"{args.episodes} {args.targets} episodes")
    print(format_table(results))
    return 0


def evaluate_agnostic(args, policy: ActorPolicy, cfg: RunConfig, ck: dict, path) -> int:
    """A robot-agnostic policy on its training robots, or zero-shot on ``--robot`` (any serial arm
    of up to ``MAX_JOINTS`` joints; a registered name or a URDF), beside the DLS controller."""
    if args.stability:
        raise StructPriorError("--stability is not offered for the robot-agnostic actor yet; drop it")
    trained = [s["name"] for s in (cfg.robot_spec if isinstance(cfg.robot_spec, list) else [cfg.robot_spec])]
    if args.ee and not args.robot:
        raise StructPriorError("--ee picks the end-effector of --robot arms; give --robot URDF too")
    ee = {"ee": args.ee} if args.ee else {}
    specs = resolve_robots(args.robot, **ee) if args.robot else [robots.RobotSpec.from_dict(d) for d in (
        cfg.robot_spec if isinstance(cfg.robot_spec, list) else [cfg.robot_spec])]  # fmt: skip
    task = with_trajectory(cfg.task, args.trajectory, args.followable)
    out = {"step": ck["step"], "actor": cfg.actor, "trained_on": trained, "episodes": args.episodes,
           "targets": args.targets, "followable": task.followable, "robots": {}}  # fmt: skip
    priors = {}
    for spec in specs:  # every arm checked before any is evaluated
        priors[spec.name] = prior = spec_chain_and_prior(spec, cfg.prior)[1]
        if prior.n > MAX_JOINTS:
            raise StructPriorError(f"--robot {spec.name} has {prior.n} joints; the robot-agnostic actor reads at most "
                                   f"{MAX_JOINTS}: leave it out")  # fmt: skip
    for spec in specs:
        prior = priors[spec.name]
        env = TrackingEnv(spec, task)
        try:
            arm = TorchArm(spec.urdf, spec.base, spec.ee)
            table = RobotTable(prior, env.layout, env.a_max, arm)
            with torch.no_grad():
                results = {
                    cfg.actor: evaluate_policy(
                        env, UniversalPolicy(policy.actor, table), args.episodes, seed0=seed0(args)
                    )[0],
                    "dls": evaluate_policy(env, DLSController.for_env(env), args.episodes, seed0=seed0(args))[0],
                }
        finally:
            env.close()
        seen = "trained on" if spec.name in trained else "zero-shot"
        print(f"\n{cfg.actor} on {spec.name} ({prior.n} joints, {seen}), step {ck['step']}, "
              f"{args.episodes} {args.targets} episodes")
        print(format_table(results))
        out["robots"][spec.name] = {"joints": prior.n, "seen": spec.name in trained, "metrics": results}
    atomic_write_text(path, json.dumps(out, indent=1))
    print(f"\nwrote {path}")
    return 0


main = run_cli(_main, "evaluate")

if __name__ == "__main__":
    sys.exit(main())
