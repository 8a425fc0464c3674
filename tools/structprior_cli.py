"""`structprior build` / `structprior show`: make, print and save a structural prior (method §1–§3)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from structprior.errors import StructPriorError
from structprior.prior import PRESETS, StructuralPrior
from tools.common import chain_and_prior, resolve_robot, run_cli


def summary(prior: StructuralPrior) -> str:
    """Readable joint table and the matrices with 2 decimals."""
    src = prior.source
    lines = [
        f"robot: {Path(src.get('urdf', '?')).name}  base: {src.get('base')}  ee: {src.get('ee')}  "
        f"preset: {src.get('preset')}  N = {prior.n}",
        f"sha256: {src.get('urdf_sha256', '')[:16]}…  velocity bound {prior.velocity_bound:g} rad/s  "
        f"workspace scale {prior.workspace_scale:.3f} m",
        "",
        f"{'#':>2}  {'joint':<24} {'type':<10} {'lower°':>8} {'upper°':>8} {'r°':>7} {'l mm':>7} {'w':>5}",
    ]
    for i, name in enumerate(prior.joint_names):
        lines.append(
            f"{i + 1:>2}  {name:<24} {prior.joint_types[i]:<10} {math.degrees(prior.lower[i]):8.1f} "
            f"{math.degrees(prior.upper[i]):8.1f} {prior.r[i]:7.1f} {prior.l[i] * 1000:7.1f} {prior.w[i]:5.2f}"
        )
    for key, title in (("D", "path distance"), ("C", "range coupling"), ("S", "symmetry"), ("P", "P = C − D + S")):
        lines += ["", f"{key} ({title})", _matrix(getattr(prior, key))]
    return "\n".join(lines)


def _matrix(m: np.ndarray) -> str:
    return "\n".join("  " + " ".join(f"{v:6.2f}" for v in row) for row in m)


def default_out(name_or_path: str) -> Path:
    spec, path = resolve_robot(name_or_path)
    return Path(f"{spec.name if spec else path.stem}.prior.json")


def cmd_build(args: argparse.Namespace) -> int:
    _, prior, _ = chain_and_prior(args.robot, ee=args.ee, base=args.base, preset=args.preset)
    out = Path(args.out) if args.out else default_out(args.robot)
    prior.save(out)
    if args.json:
        print(json.dumps(prior.to_dict(), indent=1))
    else:
        print(summary(prior))
        print(f"\nwrote {out}")
    if args.rerun:
        from tools.viz import log_prior_recording

        log_prior_recording(prior, args.rerun)
        print(f"wrote {args.rerun}  (open with: rerun {args.rerun})")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    prior = StructuralPrior.load(args.prior)
    print(json.dumps(prior.to_dict(), indent=1) if args.json else summary(prior))
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    import robots
    from envs import TrackingEnv
    from envs.dls import DLSController
    from tools.viz import inspect_recording

    if args.episodes <= 0:
        raise StructPriorError(f"--episodes must be positive, got {args.episodes}")
    if args.policy == "dls":
        spec, task = robots.resolve(args.robot or "iiwa"), None
        env = TrackingEnv(spec)
        policy, actor, label = DLSController.for_env(env), None, "dls"
        env.close()
    else:
        from tools.evaluate import load_policy

        policy, cfg, _ = load_policy(args.policy)
        if args.robot and args.robot != cfg.robot:
            raise StructPriorError(f"{args.policy} is a policy for robot '{cfg.robot}', not '{args.robot}'")
        spec, actor, label, task = robots.RobotSpec.from_dict(cfg.robot_spec), policy.actor, cfg.actor, cfg.task
    out = Path(args.out or f"inspect_{label}_{spec.name}.rrd")
    rows = inspect_recording(policy, actor, spec, out, args.episodes, task)
    for i, m in enumerate(rows):
        rmse, dev = m["rmse"] * 1000, m["max_deviation"] * 1000
        print(f"episode {i}: success {m['success']:.0f}  RMSE {rmse:.1f} mm  max dev {dev:.1f} mm")
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)  (open with: rerun {out})")
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="structprior", description="Structural priors for serial robot arms.")
    sub = p.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="derive the structural prior of a URDF or registered robot")
    b.add_argument("robot", metavar="URDF_OR_ROBOT_NAME")
    b.add_argument("--ee", help="end-effector link (default: the registry's, or the deepest leaf)")
    b.add_argument("--base", help="base link (default: the registry's, or the URDF root)")
    b.add_argument("--preset", choices=PRESETS, default="urdf", help="'paper': the paper's l and r verbatim")
    b.add_argument("--out", help="where to write the prior JSON (default: NAME.prior.json)")
    b.add_argument("--json", action="store_true", help="print the JSON instead of the summary")
    b.add_argument("--rerun", metavar="PRIOR.rrd", help="also write a Rerun recording of the prior")
    b.set_defaults(func=cmd_build)
    s = sub.add_parser("show", help="print a saved prior")
    s.add_argument("prior", metavar="PRIOR.json")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_show)
    i = sub.add_parser("inspect", help="write a Rerun recording of a saved policy's rollouts (or 'dls')")
    i.add_argument("policy", metavar="CHECKPOINT_OR_RUN_DIR|dls")
    i.add_argument("--robot", help="robot for 'dls' (default iiwa); checked against a checkpoint's")
    i.add_argument("--episodes", type=int, default=1)
    i.add_argument("--out", metavar="FILE.rrd")
    i.set_defaults(func=cmd_inspect)
    return p


def _main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    return args.func(args)


main = run_cli(_main, "structprior")

if __name__ == "__main__":
    sys.exit(main())
