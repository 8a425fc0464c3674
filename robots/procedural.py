"""Procedurally generated serial arms: more training bodies for the robot-agnostic actor (method §11).

Three training arms are few bodies to generalise from (SMP, MetaMorph and Body Transformer train
on dozens to thousands of morphologies), so :func:`random_arm_urdf` writes random 6- or 7-joint
revolute arms in the style of real ones: each joint frame is the parent's turned by one of
{0, ±90° about x, ±90° about y} (so consecutive axes are parallel or perpendicular, as in a DH
chain), offset along the parent's z by a link length, sometimes also sideways (a UR-style
shoulder offset); the lengths are scaled to a random total reach. Every link has an inertia and a
small sphere (PyBullet loads the file for evaluation), the hand is a fixed ``tool0``.

    .venv/bin/python -m robots.procedural OUT_DIR [--count 12] [--seed 0] [--six-share P] [--planar-share P] [--reach LO HI]

writes OUT_DIR/rand_SEED_I.urdf for the arms whose automatic spec (robots.auto) derives — an arm
that cannot become a task (e.g. a singular chain) is skipped and the next seed drawn — and prints
their paths, comma-separated, for ``train --actor ugt --robot iiwa,panda,ur5,<those>``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np

from structprior.errors import StructPriorError

REACH = (0.6, 1.3)  # m, the total of the link offsets
MAX_SEED = 2**40  # arm seeds are seed · 100003 + draw
TURNS = ((0, 0, 0), (math.pi / 2, 0, 0), (-math.pi / 2, 0, 0), (0, math.pi / 2, 0), (0, -math.pi / 2, 0))
TURN_P = (0.3, 0.2, 0.2, 0.15, 0.15)
SIDE_OFFSET_P = 0.25  # chance of a sideways offset (m, up to ±0.15 before scaling)


def link_xml(name: str, mass: float, radius: float = 0.04, collision: bool = True) -> str:
    """A URDF link: ``mass`` kg at its origin with a small isotropic inertia, a sphere to see (and to
    collide with, unless ``collision`` is false)."""
    i = 0.004 * mass
    sphere = f'<geometry><sphere radius="{radius:g}"/></geometry>'
    return (f'  <link name="{name}">\n'
            f'    <inertial><mass value="{mass:.3f}"/><origin xyz="0 0 0"/>'
            f'<inertia ixx="{i:.5f}" iyy="{i:.5f}" izz="{i:.5f}" ixy="0" ixz="0" iyz="0"/></inertial>\n'
            f'    <visual>{sphere}</visual>\n'
            + (f'    <collision>{sphere}</collision>\n' if collision else '')
            + '  </link>\n')  # fmt: skip


def random_arm_urdf(
    seed: int, n: int | None = None, name: str | None = None, six_share: float | None = None,
    planar_share: float | None = None, reach: tuple[float, float] = REACH,
) -> str:
    """The URDF text of a random revolute arm of ``n`` joints (default: 6 or 7, drawn; 6 with
    probability ``six_share``, or evenly when it is None — the draw the first arm sets used).

    ``planar_share``: the chance that a joint whose axis is parallel to its parent's sits at the end
    of a link *across* that axis (along the parent's x) instead of along it — the planar
    shoulder–elbow–wrist linkage of UR-style arms, which the default draw (None) never makes.
    ``reach``: the range (m) the arm's total link length is drawn from."""
    rng = np.random.default_rng(seed)
    if n is None:
        n = int(rng.choice([6, 7])) if six_share is None else int(rng.choice([6, 7], p=[six_share, 1 - six_share]))
    name = name or f"rand_{seed}"
    lengths = rng.uniform(0.05, 0.45, n + 1)  # joint i's offset along its parent's z; the last: tool0
    lengths[0] = rng.uniform(0.1, 0.3)
    side = np.where(rng.random(n + 1) < SIDE_OFFSET_P, rng.uniform(-0.15, 0.15, n + 1), 0.0)
    scale = rng.uniform(*reach) / lengths.sum()
    lengths, side = lengths * scale, side * scale
    turns = [TURNS[0]] + [TURNS[k] for k in rng.choice(len(TURNS), n - 1, p=TURN_P)]  # joint 1: a base yaw
    across = np.zeros(n, bool)
    if planar_share is not None:  # only then: the default draw stays the one earlier arm sets used
        across = (rng.random(n) < planar_share) & np.array([i > 0 and t == TURNS[0] for i, t in enumerate(turns)])
    parts = [f'<?xml version="1.0"?>\n<robot name="{name}">\n', link_xml("base_link", 4.0)]
    parent = "base_link"
    for i in range(n):
        child = f"link{i + 1}"
        lim = rng.uniform(1.5, 3.0)
        rpy = " ".join(f"{a:.6f}" for a in turns[i])
        xyz = f"{lengths[i]:.4f} {side[i]:.4f} 0" if across[i] else f"0 {side[i]:.4f} {lengths[i]:.4f}"
        parts.append(link_xml(child, float(rng.uniform(0.5, 3.0))))
        parts.append(f'  <joint name="joint{i + 1}" type="revolute">\n'
                     f'    <parent link="{parent}"/><child link="{child}"/>\n'
                     f'    <origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="0 0 1"/>\n'
                     f'    <limit lower="{-lim:.3f}" upper="{lim:.3f}" effort="100" '
                     f'velocity="{rng.uniform(1.5, 3.0):.3f}"/>\n'
                     '  </joint>\n')  # fmt: skip
        parent = child
    parts.append(link_xml("tool0", 0.1))
    parts.append(f'  <joint name="tool0_joint" type="fixed">\n    <parent link="{parent}"/><child link="tool0"/>\n'
                 f'    <origin xyz="0 0 {lengths[n]:.4f}" rpy="0 0 0"/>\n  </joint>\n</robot>\n')  # fmt: skip
    return "".join(parts)


def prepare_arm_folder(out: Path, names: list[Path]) -> None:
    """Before any arm file is written: refuse a link or non-file where one goes, then make ``out``."""
    for path in names:
        if os.path.lexists(path) and (path.is_symlink() or not path.is_file()):
            raise StructPriorError(f"{path} exists and is not a regular file (a link, folder or pipe); remove it")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise StructPriorError(f"cannot create {out}: {exc.strerror}; pick another folder") from None


def print_arm_paths(write) -> int:
    """A writer CLI's ending: the paths ``write()`` returns, comma-separated (for ``--robot``), or its
    refusal in one line and exit code 2."""
    try:
        paths = write()
    except (StructPriorError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(",".join(str(x) for x in paths))
    return 0


def write_random_arms(
    out_dir: str | Path, count: int, seed: int = 0, six_share: float | None = None,
    planar_share: float | None = None, reach: tuple[float, float] = REACH, overwrite: bool = False,
) -> list[Path]:
    """``count`` random arms whose automatic spec derives, as OUT_DIR/rand_SEED_I.urdf (draws
    further seeds for those that cannot become a task). Files are written atomically and never
    through a link; an arm file already there is refused unless ``overwrite`` (runs pin the arms
    they trained on by sha256, so a replaced arm is refused by their resume and evaluate)."""
    from robots.auto import derive_spec  # lazy: pinocchio
    from structprior.files import atomic_write_text

    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed <= MAX_SEED:
        raise StructPriorError(f"--seed must be an integer between 0 and {MAX_SEED}, got {seed!r}")
    out = Path(out_dir)
    names = [out / f"rand_{seed}_{i}.urdf" for i in range(count)]
    prepare_arm_folder(out, names)
    paths: list[Path] = []
    draw = 0
    while len(paths) < count:
        if draw > 10 * count + 10:
            hint = "a wider --reach (HI ≥ 0.3 m)" if reach[1] < 0.3 else "another --seed"
            raise StructPriorError(f"only {len(paths)} of {count} random arms became tasks; try {hint}")
        arm_seed = seed * 100_003 + draw
        draw += 1
        path = names[len(paths)]
        text = random_arm_urdf(arm_seed, name=path.stem, six_share=six_share, planar_share=planar_share, reach=reach)
        if os.path.lexists(path) and path.read_text(errors="replace") == text:
            paths.append(path)  # the same command again: the same arm, kept as it is
            continue
        if os.path.lexists(path) and not overwrite:
            raise StructPriorError(f"{path} holds another arm, which runs may have trained on; "
                                   "pick another folder or --seed, or pass --overwrite")  # fmt: skip
        atomic_write_text(path, text)
        try:
            derive_spec(path, ee="tool0")
        except StructPriorError:
            path.unlink()
            continue
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m robots.procedural", description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--count", type=int, default=12)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--six-share", type=float, default=None, help="chance of a 6-joint arm (default: even draw)")
    p.add_argument("--planar-share", type=float, default=None,
                   help="chance of a link across a parallel joint axis (UR-style; default: none)")
    p.add_argument("--overwrite", action="store_true", help="replace arm files already in OUT")
    p.add_argument("--reach", type=float, nargs=2, default=REACH, metavar=("LO", "HI"),
                   help=f"range of the arms' total link length, m (default {REACH[0]} {REACH[1]})")
    args = p.parse_args(argv)
    if not 0.05 <= args.reach[0] <= args.reach[1] <= 10:
        print(f"--reach takes LO HI with 0.05 <= LO <= HI <= 10 (m), got {args.reach[0]} {args.reach[1]}", file=sys.stderr)
        return 2
    for flag, v in (("--six-share", args.six_share), ("--planar-share", args.planar_share)):
        if v is not None and not 0 <= v <= 1:
            print(f"{flag} must be between 0 and 1, got {v}", file=sys.stderr)
            return 2
    if not 1 <= args.count <= 1000:
        print(f"--count must be between 1 and 1000, got {args.count}", file=sys.stderr)
        return 2
    return print_arm_paths(lambda: write_random_arms(args.out, args.count, args.seed, args.six_share,
                                                     args.planar_share, tuple(args.reach), overwrite=args.overwrite))


if __name__ == "__main__":
    sys.exit(main())
