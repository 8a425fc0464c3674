"""How alike two serial arms are, after normalising reach: the kinematic similarity behind the arm
splits (issue 26).

A policy that generalises across arms sees an arm through its structure, not its size (the prior
and the observation are scaled by the reach, method §2 and §11), so an arm that is a scaled copy of
a training arm (UR3 and UR10 of UR5) is no evidence of transfer. The descriptor of an arm at its
home pose has three parts, each a profile along the chain sampled at :data:`SAMPLES` points of the
normalised joint index s ∈ [0, 1] (a step function: joint i covers s ∈ [(i−1)/N, i/N)):

- **length**: the cumulative link length from the first joint's origin to the end-effector,
  divided by the total (so the reach is 1);
- **axes**: |cos| of the angle between consecutive joint axes (1 parallel, 0 perpendicular), the
  pattern that tells a 3-axis wrist from an offset wrist;
- **ranges**: each joint's half range, capped at a full turn as the robot-agnostic actor reads it
  (``structprior.universal.RANGE_CAP``: ±360° joints look like ±180° ones), / 180°.

:func:`distance` is the mean absolute difference of the three profiles, weighted
:data:`WEIGHTS`, plus :data:`JOINT_COUNT_WEIGHT` per joint of difference in count. Arms closer than
:data:`NEAR_DUPLICATE` are near-duplicates and must sit in the same set (tests/test_arm_sets.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from structprior.universal import RANGE_CAP

SAMPLES = 64
WEIGHTS = {"length": 1.0, "axes": 0.5, "ranges": 0.25}
JOINT_COUNT_WEIGHT = 0.05
# chosen from the registry's own pairs (RESULTS.md arm_similarity, bench_evidence.py arms), in the
# widest gap of the sorted distances near the bottom: UR5/UR10 0.019, UR5/UR3 0.036, SO-101/SO-100
# 0.044, iiwa/TIAGo Pro 0.045, UR3/UR10 0.049, Panda/xArm7 0.064 lie below it; iiwa/xArm7 is at 0.088
NEAR_DUPLICATE = 0.075


@dataclass(frozen=True)
class Descriptor:
    """An arm's reach-normalised profiles along its chain (each (SAMPLES,)), and its joint count."""

    name: str
    n: int
    length: np.ndarray
    axes: np.ndarray
    ranges: np.ndarray


def _profile(values: np.ndarray) -> np.ndarray:
    """A per-joint sequence as a step function of s ∈ [0, 1), sampled at SAMPLES points."""
    s = (np.arange(SAMPLES) + 0.5) / SAMPLES
    return np.asarray(values, dtype=float)[np.minimum((s * len(values)).astype(int), len(values) - 1)]


def joint_axes(spec) -> tuple[np.ndarray, object]:
    """(N, 3) unit axes of the chain's joints in the base frame at the spec's home pose, and the chain."""
    from structprior import extract_chain
    from structprior.kinematics import PinocchioArm

    chain = extract_chain(spec.urdf, ee=spec.ee, base=spec.base, q=spec.home)
    arm = PinocchioArm(spec.urdf, chain)
    pin.forwardKinematics(arm.model, arm.data, arm.config(np.asarray(spec.home, dtype=float)))
    pin.computeJointJacobians(arm.model, arm.data)
    axes = []
    for j in range(1, arm.model.njoints):  # the motion subspace's angular part, in the world frame
        J = pin.getJointJacobian(arm.model, arm.data, j, pin.LOCAL_WORLD_ALIGNED)
        w = J[3:, arm.model.joints[j].idx_v]
        axes.append(w / (np.linalg.norm(w) or 1.0))
    return np.array(axes), chain


def describe(spec) -> Descriptor:
    """The descriptor of a robot spec (robots.get(name) or robots.example_arm(name))."""
    axes, chain = joint_axes(spec)
    lengths = np.asarray(chain.link_lengths, dtype=float)
    total = lengths.sum() or 1.0
    cos = np.abs(np.sum(axes[:-1] * axes[1:], axis=1)) if len(axes) > 1 else np.ones(1)
    return Descriptor(
        name=spec.name,
        n=chain.n,
        length=_profile(np.cumsum(lengths) / total),
        axes=_profile(cos),
        ranges=_profile(np.minimum(np.asarray(chain.ranges_deg, dtype=float), RANGE_CAP) / RANGE_CAP),
    )


def distance(a: Descriptor, b: Descriptor) -> float:
    """0 for a scaled copy; ~0.1 and above for arms of different designs (see NEAR_DUPLICATE)."""
    d = sum(w * float(np.mean(np.abs(getattr(a, k) - getattr(b, k)))) for k, w in WEIGHTS.items())
    return d + JOINT_COUNT_WEIGHT * abs(a.n - b.n)
