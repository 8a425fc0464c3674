"""Real arms from their published Denavit–Hartenberg tables: arms no set here contains (issue 29).

The arms of the evidence (robots.ARM_SETS) all come from example-robot-data; a policy chosen on
them could still fit that collection's habits. These six are written from the standard-DH models of
Peter Corke's Robotics Toolbox for Python (``roboticstoolbox/models/DH``, each citing its source):
kinematics and joint ranges as published; links, masses and inertias are placeholders (a sphere and
1 kg per link, effort 300 N·m), so PyBullet's dynamics are not the real robots'. None is a
near-duplicate of an arm of any set (robots.similarity; tests/test_dh_arms.py).

Standard DH, link i: T_i = Rz(θ_i + offset_i) Tz(d_i) Tx(a_i) Rx(α_i), joint i turning about z_{i−1}.
In URDF joint i's origin is link i−1's fixed part, Rz(offset_{i−1}) Tz(d_{i−1}) Tx(a_{i−1}) Rx(α_{i−1})
(identity for the first), its axis z (−z where the table flips the joint), and ``tool0`` is fixed at
the last link's.

    .venv/bin/python -m robots.dh OUT_DIR     # writes OUT_DIR/NAME.urdf for each arm, prints their paths
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robots.procedural import link_xml, prepare_arm_folder, print_arm_paths

DEG = math.pi / 180


@dataclass(frozen=True)
class DHLink:
    """One standard-DH row (m, rad) and the joint's range (rad)."""

    d: float
    a: float
    alpha: float
    lower: float
    upper: float
    offset: float = 0.0
    flip: bool = False


def _rows(d, a, alpha, limits, offset=None, flip=None) -> tuple[DHLink, ...]:
    n = len(d)
    offset, flip = offset or [0.0] * n, flip or [False] * n
    return tuple(DHLink(d[i], a[i], alpha[i], limits[i][0], limits[i][1], offset[i], flip[i]) for i in range(n))


_PI = math.pi
_MICO_A = 30 * DEG  # Kinova's "DH Parameters of Mico" v1.0.8: the wrist's 60° links
_MICO_K = math.sin(_MICO_A) / math.sin(2 * _MICO_A)
# name: (rows, source). Ranges where the toolbox model gives none, written here: Sawyer's as Rethink's
# URDF gives them (recalled, not checked against it); Mico's two limited joints as its DH document, the
# rest turning freely (±2 turns); Orion 5's a half turn for the shoulder, a turn for the others (chosen).
ARMS: dict[str, tuple[tuple[DHLink, ...], str]] = {
    "puma560": (_rows([0.672, 0, 0.15005, 0.4318, 0, 0], [0, 0.4318, 0.0203, 0, 0, 0],
                      [_PI / 2, 0, -_PI / 2, _PI / 2, -_PI / 2, 0],
                      [(-160 * DEG, 160 * DEG), (-45 * DEG, 225 * DEG), (-225 * DEG, 45 * DEG),
                       (-110 * DEG, 170 * DEG), (-100 * DEG, 100 * DEG), (-266 * DEG, 266 * DEG)]),
                "Unimation Puma 560; Corke & Armstrong-Hélouvry, ICRA 1994"),
    "irb140": (_rows([0.352, 0, 0, 0.380, 0, 0.065], [0.070, 0.360, 0, 0, 0, 0],
                     [-_PI / 2, 0, -_PI / 2, _PI / 2, -_PI / 2, 0],
                     [(-180 * DEG, 180 * DEG), (-100 * DEG, 100 * DEG), (-220 * DEG, 60 * DEG),
                      (-200 * DEG, 200 * DEG), (-120 * DEG, 120 * DEG), (-400 * DEG, 400 * DEG)]),
               "ABB IRB 140 data sheet"),
    "kr5": (_rows([0.4, 0.135, 0.135, 0.62, 0, 0], [0.18, 0.6, 0.12, 0, 0, 0],
                  [_PI / 2, _PI, -_PI / 2, _PI / 2, -_PI / 2, 0],
                  [(-155 * DEG, 155 * DEG), (-180 * DEG, 65 * DEG), (-110 * DEG, 170 * DEG),
                   (-165 * DEG, 165 * DEG), (-140 * DEG, 140 * DEG), (-180 * DEG, 180 * DEG)]),
            "KUKA KR5 (G. Sinha, IIT Kanpur)"),
    "sawyer": (_rows([0.317, 0.1925, 0.400, 0.1685, 0.400, 0.1363, 0.13375], [0.081, 0, 0, 0, 0, 0, 0],
                     [-_PI / 2] * 6 + [0.0],
                     [(-3.0503, 3.0503), (-3.8095, 2.2736), (-3.0426, 3.0426), (-3.0439, 3.0439),
                      (-2.9761, 2.9761), (-2.9761, 2.9761), (-4.7124, 4.7124)]),
               "Rethink Sawyer; D. Layeghi, Dynamic and Kinematic Modelling of the Sawyer Arm, 2017"),
    "mico": (_rows([0.2755, 0, -0.0070, -(0.1233 + _MICO_K * 0.0741), -(2 * _MICO_K * 0.0741), -(_MICO_K * 0.0741 + 0.16)],
                   [0, 0.29, 0, 0, 0, 0], [_PI / 2, _PI, _PI / 2, 2 * _MICO_A, 2 * _MICO_A, _PI],
                   [(-4 * _PI, 4 * _PI), (47 * DEG, 313 * DEG), (19 * DEG, 341 * DEG),
                    (-4 * _PI, 4 * _PI), (-4 * _PI, 4 * _PI), (-4 * _PI, 4 * _PI)],
                   offset=[0, -_PI / 2, _PI / 2, 0, -_PI, 100 * DEG], flip=[True] + [False] * 5),
             "Kinova Mico, DH Parameters of Mico v1.0.8, 2013"),
    "orion5": (_rows([0.053, 0, 0, 0], [0, 0.170384, -0.136307, 0.126], [_PI / 2, 0, 0, 0],
                     [(-_PI, _PI), (0, _PI), (0, 2 * _PI), (0, 2 * _PI)]),
               "RAWR Robotics Orion 5 (A. Dua, 2017)"),
}


def dh_transform(row: DHLink, q: float) -> np.ndarray:
    """T_i of one row at joint angle q (4×4): Rz(q + offset) Tz(d) Tx(a) Rx(α)."""
    th = (-q if row.flip else q) + row.offset
    ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(row.alpha), math.sin(row.alpha)
    return np.array([[ct, -st * ca, st * sa, row.a * ct], [st, ct * ca, -ct * sa, row.a * st],
                     [0, sa, ca, row.d], [0, 0, 0, 1.0]])  # fmt: skip


def dh_forward(rows: tuple[DHLink, ...], q) -> np.ndarray:
    """The tool frame (4×4) of the DH chain at q: Π_i T_i(q_i)."""
    T = np.eye(4)
    for row, qi in zip(rows, q):
        T = T @ dh_transform(row, float(qi))
    return T


def _origin(row: DHLink | None) -> str:
    """URDF origin of a row's fixed part Rz(offset) Tz(d) Tx(a) Rx(α): xyz = Rz(offset)(a, 0, d), rpy = (α, 0, offset)."""
    if row is None:
        return '<origin xyz="0 0 0" rpy="0 0 0"/>'
    c, s = math.cos(row.offset), math.sin(row.offset)
    return f'<origin xyz="{row.a * c:.6f} {row.a * s:.6f} {row.d:.6f}" rpy="{row.alpha:.9f} 0 {row.offset:.9f}"/>'


def dh_urdf(name: str, rows: tuple[DHLink, ...]) -> str:
    """The URDF text of a standard-DH revolute arm, ``base_link`` to a fixed ``tool0``."""
    parts = [f'<?xml version="1.0"?>\n<robot name="{name}">\n', link_xml("base_link", 4.0, 0.03, collision=False)]
    parent, prev = "base_link", None
    for i, row in enumerate(rows):
        child = f"link{i + 1}"
        parts.append(link_xml(child, 1.0, 0.03, collision=False))
        parts.append(f'  <joint name="joint{i + 1}" type="revolute">\n'
                     f'    <parent link="{parent}"/><child link="{child}"/>\n'
                     f'    {_origin(prev)}<axis xyz="0 0 {-1 if row.flip else 1}"/>\n'
                     f'    <limit lower="{row.lower:.6f}" upper="{row.upper:.6f}" effort="300" velocity="2.0"/>\n'
                     '  </joint>\n')  # fmt: skip
        parent, prev = child, row
    parts.append(link_xml("tool0", 0.1, 0.03, collision=False))
    parts.append(f'  <joint name="tool0_joint" type="fixed">\n    <parent link="{parent}"/><child link="tool0"/>\n'
                 f'    {_origin(prev)}\n  </joint>\n</robot>\n')  # fmt: skip
    return "".join(parts)


def write_dh_arms(out_dir: str | Path) -> list[Path]:
    """Every arm of :data:`ARMS` as OUT_DIR/NAME.urdf (atomic writes, never through a link)."""
    from structprior.files import atomic_write_text

    out = Path(out_dir)
    paths = [out / f"{name}.urdf" for name in ARMS]
    prepare_arm_folder(out, paths)
    for path, (rows, _source) in zip(paths, ARMS.values()):
        atomic_write_text(path, dh_urdf(path.stem, rows))
    return paths


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m robots.dh", description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path, help="folder for NAME.urdf, one per arm (robots/dh_arms holds them)")
    args = p.parse_args(argv)
    return print_arm_paths(lambda: write_dh_arms(args.out))


if __name__ == "__main__":
    sys.exit(main())
