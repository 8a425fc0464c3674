"""URDF → serial kinematic chain (method §1).

:class:`Joint` and :class:`Chain` are immutable descriptions. :func:`extract_chain` walks the
URDF tree from the base link to the end-effector link, keeps the actuated joints (revolute,
continuous, prismatic; mimic joints are not nodes, fixed joints are folded into transforms) and
records the world position of every joint origin and of the end-effector at the zero
configuration, or at the given home pose. yourdfpy parses the file; the transforms are composed
here, once along the base → ee path, so extraction is O(N) in the number of joints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh.transformations as tra
import yourdfpy

from structprior.errors import StructPriorError
from structprior.urdf import load_urdf

ACTUATED_TYPES = ("revolute", "continuous", "prismatic")
UNSUPPORTED_TYPES = ("floating", "planar")


@dataclass(frozen=True)
class Joint:
    """One actuated joint of the chain: a node of the structural graph."""

    name: str
    type: str
    parent: str
    child: str
    lower: float
    upper: float
    velocity: float | None
    effort: float | None

    @property
    def range_deg(self) -> float:
        """Half range r_i in degrees (method §1).

        Revolute: (upper − lower)/2 in degrees. Continuous: 180. Prismatic: our rule is to read
        the half stroke in metres as radians (1 m of travel counts like 1 rad of sweep at 1 m
        reach), i.e. degrees((upper − lower)/2), so prismatic and revolute ranges share a scale.
        """
        if self.type == "continuous":
            return 180.0
        return math.degrees((self.upper - self.lower) / 2.0)


@dataclass(frozen=True)
class Chain:
    """A serial chain base → ee: its joints in order and their origins (metres, base frame)."""

    joints: tuple[Joint, ...]
    base: str
    ee: str
    origins: np.ndarray = field(repr=False)  # (N+1, 3): o_1..o_N, o_{N+1} = ee origin
    q_ref: tuple[float, ...] = ()  # configuration the origins were taken at
    urdf_path: str = ""
    urdf_sha256: str = ""

    def __post_init__(self) -> None:
        self.origins.setflags(write=False)

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @property
    def link_lengths(self) -> np.ndarray:
        """l_k = ||o_{k+1} − o_k||, k = 1..N (l_N: last joint → ee), in metres."""
        return np.linalg.norm(np.diff(self.origins, axis=0), axis=1)

    @property
    def ranges_deg(self) -> np.ndarray:
        return np.array([j.range_deg for j in self.joints])

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints])


def _tree(urdf: yourdfpy.URDF) -> tuple[dict[str, object], set[str]]:
    """child link → joint, and the set of link names (one parent per link: checked by load_urdf)."""
    by_child = {j.child: j for j in urdf.robot.joints}
    links = {lk.name for lk in urdf.robot.links}
    return by_child, links


def _root(by_child: dict[str, object], links: set[str]) -> str:
    roots = sorted(links - set(by_child))
    if not roots:
        what = "declares no links" if not links else "has no root link: every link is a joint's child (a cycle)"
        raise StructPriorError(f"URDF {what}; a URDF is a tree with one root link")
    if len(roots) != 1:
        raise StructPriorError(f"URDF has {len(roots)} root links ({', '.join(roots)}); pass --base LINK")
    return roots[0]


def _path(by_child: dict, base: str, tip: str) -> list | None:
    """Joints from base to tip, in order, or None when tip is not below base; a cycle is an error."""
    out = []
    link, seen = tip, set()
    while link != base:
        joint = by_child.get(link)
        if joint is None:
            return None
        if link in seen:
            raise StructPriorError(
                f"the joints above link '{tip}' form a cycle through '{link}'; a URDF's links form a tree"
            )
        seen.add(link)
        out.append(joint)
        link = joint.parent
    return out[::-1]


def _is_node(joint) -> bool:
    return joint.type in ACTUATED_TYPES and joint.mimic is None


def _node_depths(by_child: dict, base: str) -> dict[str, int]:
    """Every link below ``base`` → number of node joints on its path from ``base``; one pass, O(N)."""
    children: dict[str, list] = {}
    for j in by_child.values():
        children.setdefault(j.parent, []).append(j)
    depth, todo = {base: 0}, [base]
    while todo:
        link = todo.pop()
        for j in children.get(link, ()):
            if j.child not in depth:  # one parent per link, so only a cycle through base could revisit
                depth[j.child] = depth[link] + _is_node(j)
                todo.append(j.child)
    return depth


def _choose_ee(by_child: dict, links: set[str], base: str) -> str:
    """The single leaf below ``base`` whose path holds the most actuated joints (method §1)."""
    parents = {j.parent for j in by_child.values()}
    best = {leaf: d for leaf, d in _node_depths(by_child, base).items() if leaf not in parents and leaf != base}
    if not best:
        raise StructPriorError(f"no link lies below base link '{base}'; pick another --base")
    top = max(best.values())
    leaves = sorted(k for k, v in best.items() if v == top)
    if len(leaves) > 1:
        raise StructPriorError(
            f"the tree branches into {len(leaves)} equally long chains; pick one with --ee "
            f"(candidates: {', '.join(leaves)})"
        )
    return leaves[0]


def _limits(joint) -> tuple[float, float]:
    """lower, upper of a node joint; refused when no finite, usable half range r follows (method §1.5, §1.8)."""
    if joint.type == "continuous":
        return -math.pi, math.pi
    lim = joint.limit
    if lim is None or lim.lower is None or lim.upper is None:
        raise StructPriorError(f"joint '{joint.name}' ({joint.type}) has no <limit lower upper>; add one")
    lo, hi = float(lim.lower), float(lim.upper)
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
        raise StructPriorError(
            f"joint '{joint.name}' has invalid limits [{lo:g}, {hi:g}]; give lower <= upper, both finite"
        )
    if hi == lo:
        raise StructPriorError(
            f"joint '{joint.name}' has limits lower = upper = {lo:g}, so it cannot move; "
            "make it a fixed joint or give its real limits"
        )
    r = math.degrees((hi - lo) / 2.0)
    if not math.isfinite(r * r):  # r_i² enters C (method §2); `**` would raise OverflowError instead
        raise StructPriorError(
            f"joint '{joint.name}' has limits [{lo:g}, {hi:g}], too far apart for a joint range; give its real limits"
        )
    return lo, hi


def _to_joint(j) -> Joint:
    lower, upper = _limits(j)
    lim = j.limit
    return Joint(
        name=j.name,
        type=j.type,
        parent=j.parent,
        child=j.child,
        lower=lower,
        upper=upper,
        velocity=None if lim is None or lim.velocity is None else float(lim.velocity),
        effort=None if lim is None or lim.effort is None else float(lim.effort),
    )


def extract_chain(
    urdf_path: str | Path,
    ee: str | None = None,
    base: str | None = None,
    q: Sequence[float] | None = None,
) -> Chain:
    """Extract the serial chain base → ee from a URDF file (method §1).

    ``q`` (N values, chain order) is the configuration at which joint origins are measured;
    default zeros. Every kind of bad input raises :class:`StructPriorError`.
    """
    urdf, sha = load_urdf(urdf_path)
    by_child, links = _tree(urdf)
    for name, what in ((base, "--base"), (ee, "--ee")):
        if name is not None and name not in links:
            raise StructPriorError(f"{what} link '{name}' is not in {urdf_path}; links: {', '.join(sorted(links))}")
    base = base or _root(by_child, links)
    ee = ee or _choose_ee(by_child, links, base)
    path = _path(by_child, base, ee)
    if path is None:
        raise StructPriorError(f"link '{ee}' is not connected below base link '{base}'; check --base/--ee")
    for j in path:
        if j.type in UNSUPPORTED_TYPES:
            raise StructPriorError(
                f"joint '{j.name}' on the chain is {j.type}, which is not supported; "
                "only revolute, continuous, prismatic and fixed joints may lie between base and ee"
            )
    nodes = [j for j in path if _is_node(j)]
    if not nodes:
        raise StructPriorError(f"no actuated joints between '{base}' and '{ee}'; a chain needs at least one")
    joints = tuple(_to_joint(j) for j in nodes)
    q_ref = np.zeros(len(joints)) if q is None else np.asarray(q, dtype=float)
    if q_ref.shape != (len(joints),):
        raise StructPriorError(f"home pose has {q_ref.size} values, the chain has {len(joints)} joints")
    origins = _origins(path, {j.name: float(v) for j, v in zip(joints, q_ref)})
    return Chain(joints, base, ee, origins, tuple(float(v) for v in q_ref), str(urdf_path), sha)


def _joint_value(joint, q: dict[str, float]) -> float:
    """A joint's position: its chain value, 0 off the chain; a mimic joint follows its driver as in yourdfpy."""
    if joint.mimic is None:
        return q.get(joint.name, 0.0)
    return q.get(joint.mimic.joint, 0.0) * joint.mimic.multiplier + joint.mimic.offset


def _motion(joint, value: float) -> np.ndarray:
    """The joint's own transform at ``value`` (yourdfpy's convention: origin, then the motion)."""
    origin = np.eye(4) if joint.origin is None else joint.origin
    if joint.type == "prismatic":
        return origin @ tra.translation_matrix(value * joint.axis)
    if joint.type in ("revolute", "continuous"):
        return origin @ tra.rotation_matrix(value, joint.axis)
    return origin


def _origins(path: list, q: dict[str, float]) -> np.ndarray:
    """o_1..o_N, o_{N+1} (method §1.6): child-frame positions of the node joints and the ee, base frame.

    One product along the path, O(N): yourdfpy's scene-graph query re-multiplies the whole path for
    every frame, which made a 2000-joint chain take minutes.
    """
    pose, out = np.eye(4), []
    for j in path:
        pose = pose @ _motion(j, _joint_value(j, q))
        if _is_node(j):
            out.append(pose[:3, 3].copy())
    out.append(pose[:3, 3].copy())
    return np.array(out)
