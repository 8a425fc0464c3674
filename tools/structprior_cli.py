"""`structprior build` / `show`: make, print and save a structural prior (method §1–§3); `inspect`: a
policy's Rerun recording; `export`: a trained actor as one policy file (tools/export.py)."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from pathlib import Path

import numpy as np

from structprior.errors import StructPriorError, printable
from structprior.files import check_distinct_outputs, check_output_path
from structprior.prior import PRESETS, StructuralPrior
from tools.common import (chain_and_prior, check_free_space, probe_folder, resolve_robot, run_cli, staged_output,
                          with_trajectory)

#: the summary prints the N×N matrices only up to this N (a 2000-joint arm would print 4 M numbers)
MAX_PRINTED_MATRIX = 24


def summary(prior: StructuralPrior) -> str:
    """Readable joint table and the matrices with 2 decimals; names from the file escaped (untrusted)."""
    src = prior.source
    lines = [
        f"robot: {printable(Path(src.get('urdf', '?')).name)}  base: {printable(str(src.get('base')))}  "
        f"ee: {printable(str(src.get('ee')))}  preset: {printable(str(src.get('preset')))}  N = {prior.n}",
        f"sha256: {printable(src.get('urdf_sha256', '')[:16])}…  velocity bound {prior.velocity_bound:g} rad/s  "
        f"workspace scale {prior.workspace_scale:.3f} m",
        "",
        f"{'#':>2}  {'joint':<24} {'type':<10} {'lower°':>8} {'upper°':>8} {'r°':>7} {'l mm':>7} {'w':>5}",
    ]
    for i, name in enumerate(prior.joint_names):
        lines.append(
            f"{i + 1:>2}  {printable(name):<24} {prior.joint_types[i]:<10} {math.degrees(prior.lower[i]):8.1f} "
            f"{math.degrees(prior.upper[i]):8.1f} {prior.r[i]:7.1f} {prior.l[i] * 1000:7.1f} {prior.w[i]:5.2f}"
        )
    if prior.n > MAX_PRINTED_MATRIX:
        lines += ["", f"D, C, S, P: {prior.n}×{prior.n}, not printed for N > {MAX_PRINTED_MATRIX}; see the JSON file"]
        return "\n".join(lines)
    for key, title in (("D", "path distance"), ("C", "range coupling"), ("S", "symmetry"), ("P", "P = C − D + S")):
        lines += ["", f"{key} ({title})", _matrix(getattr(prior, key))]
    return "\n".join(lines)


def _matrix(m: np.ndarray) -> str:
    return "\n".join("  " + " ".join(f"{v:6.2f}" for v in row) for row in m)


def default_out(name_or_path: str) -> Path:
    spec, path = resolve_robot(name_or_path)
    return Path(f"{spec.name if spec else path.stem}.prior.json")


def check_outputs(inputs: list[Path], out: Path, rerun: Path | None = None, *, recording: bool = False) -> None:
    """Refuse, before any work, outputs that would destroy an input, each other, or a non-file.

    ``recording``: ``out`` is a Rerun recording (``inspect``), which also needs free disk space.
    """
    check_output_path(out, inputs=inputs, flag="--out")
    probe_folder(out, "--out")
    if recording:
        check_free_space(out, "--out")
    if rerun is not None:
        check_output_path(rerun, inputs=inputs, flag="--rerun")
        probe_folder(rerun, "--rerun")
        check_free_space(rerun, "--rerun")
        check_distinct_outputs(out=out.resolve(), rerun=rerun.resolve())  # resolved: `x` and `d/../x` are one file


def policy_inputs(policy: Path) -> list[Path]:
    """A checkpoint, or a run folder with every file in it but recordings: what --out must not overwrite."""
    if not policy.is_dir():
        return [policy]
    return [policy, *(f for f in policy.iterdir() if f.is_file() and f.suffix != ".rrd")]


def cmd_build(args: argparse.Namespace) -> int:
    _, urdf = resolve_robot(args.robot)
    out = Path(args.out) if args.out is not None else default_out(args.robot)
    rerun = Path(args.rerun) if args.rerun is not None else None
    check_outputs([urdf], out, rerun)
    _, prior, _ = chain_and_prior(args.robot, ee=args.ee, base=args.base, preset=args.preset)
    prior.save(out)
    if args.json:
        print(prior.to_json(), end="")
    else:
        print(summary(prior))
        print(f"\nwrote {printable(str(out))}")
    if rerun is not None:
        from tools.viz_prior import log_prior_recording

        with staged_output(rerun, "--rerun") as tmp:
            log_prior_recording(prior, tmp)
        print(f"wrote {printable(str(rerun))}  (open with: rerun {printable(str(rerun))})")
    return 0


def cmd_show(args: argparse.Namespace) -> int:
    prior = StructuralPrior.load(args.prior)
    print(prior.to_json() if args.json else summary(prior), end="\n" if not args.json else "")
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    import robots
    from envs import TrackingEnv
    from envs.dls import DLSController
    from tools.viz_inspect import inspect_recording

    if args.episodes <= 0:
        raise StructPriorError(f"--episodes must be positive, got {args.episodes}")
    inputs = [] if args.policy == "dls" else policy_inputs(Path(args.policy))
    if args.out is not None:
        check_outputs(inputs, Path(args.out), recording=True)
    figure = None if args.figure is None else check_figure(Path(args.figure), inputs)
    check_distinct_outputs(out=args.out, figure=figure)
    if args.policy == "dls":
        spec, task = robots.resolve(args.robot or "iiwa"), with_trajectory(None, args.trajectory)
        env = TrackingEnv(spec, task)
        policy, actor, label = DLSController.for_env(env), None, "dls"
        env.close()
    else:
        from tools.evaluate import load_policy

        policy, cfg, _ = load_policy(args.policy)
        if args.robot and args.robot != cfg.robot:
            raise StructPriorError(f"{args.policy} is a policy for robot '{cfg.robot}', not '{args.robot}'")
        spec, actor, label = robots.RobotSpec.from_dict(cfg.robot_spec), policy.actor, cfg.actor
        task = with_trajectory(cfg.task, args.trajectory)
    if figure is not None and not hasattr(actor, "biases"):
        raise StructPriorError(f"--figure draws a GT policy's attention biases; {printable(args.policy)} is '{label}', "
                               "which has none (inspect a run trained with --actor gt)")
    out = Path(args.out or f"inspect_{label}_{spec.name}.rrd")
    check_outputs(inputs, out, recording=True)
    check_distinct_outputs(out=out, figure=figure)
    with contextlib.ExitStack() as stack:  # both files appear only when both are written
        tmp = stack.enter_context(staged_output(out, "--out"))
        fig = None if figure is None else stack.enter_context(staged_output(figure, "--figure"))
        rows = inspect_recording(policy, actor, spec, tmp, args.episodes, task, fig, figure_type(figure))
    for i, m in enumerate(rows):
        rmse, dev = m["rmse"] * 1000, m["max_deviation"] * 1000
        print(f"episode {i}: success {m['success']:.0f}  RMSE {rmse:.1f} mm  max dev {dev:.1f} mm")
    shown = printable(str(out))
    print(f"wrote {shown} ({out.stat().st_size / 1e6:.1f} MB)  (open with: rerun {shown})")
    if figure is not None:
        print(f"wrote {printable(str(figure))} (P, α_h P, tanh Δ_h and the mean attention per layer and head)")
    return 0


FIGURE_TYPES = (".png", ".pdf", ".svg")


def figure_type(path: Path | None) -> str | None:
    return None if path is None else path.suffix.lower().lstrip(".")


def check_figure(path: Path, inputs: list[Path]) -> Path:
    if path.suffix.lower() not in FIGURE_TYPES:
        raise StructPriorError(f"--figure {printable(str(path))}: name a {', '.join(FIGURE_TYPES)} file "
                               "(matplotlib writes the type the suffix names)")
    return check_output_path(path, inputs=inputs, flag="--figure")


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
    i.add_argument("--trajectory", metavar="FAMILY[,FAMILY…]|FILE", help="the reference to follow: line, arc, "
                   "figure8, spline or a CSV/NPY file of t, x, y, z rows (default: the run's)")
    i.add_argument("--figure", metavar="BIASES.png", help="also write P, α_h P, tanh Δ_h and the mean attention per "
                   "layer and head of a GT policy as one figure (.png, .pdf or .svg)")
    i.set_defaults(func=cmd_inspect)
    e = sub.add_parser("export", help="write a trained actor as one policy file (.onnx for onnxruntime, .pt2 for "
                       "torch.export) with its observation layout, action bounds and joint names inside")
    e.add_argument("run", metavar="CHECKPOINT_OR_RUN_DIR")
    e.add_argument("--out", required=True, metavar="POLICY.onnx|POLICY.pt2")
    e.add_argument("--robot", help="a ugt run: the one arm (name or URDF) the file drives (default: its first "
                   "training arm)")
    e.add_argument("--ee", metavar="LINK", help="end-effector link of the --robot URDF")
    e.set_defaults(func=cmd_export)
    return p


def cmd_export(args: argparse.Namespace) -> int:
    from tools.export import cmd_export as run

    return run(args)


def _main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    return args.func(args)


main = run_cli(_main, "structprior")

if __name__ == "__main__":
    sys.exit(main())
