"""A robot-agnostic observation: any arm of up to ``MAX_JOINTS`` joints as padded node features
plus its prior, so one network serves several bodies (method §11).

A robot's own observation (any task layout with the fields of :class:`~structprior.nn.NodeFeatureEncoder`
and the ``tracking`` extras a_prev, ref_err, phase) becomes, per sample, the concatenation of

| field | size | unit | meaning |
|---|---|---|---|
| `nodes` | M·F | – | per joint (F = 21): the method §3 features x̃_i (11: q, q̇/v_max, Σq/(3N), a_prev/v_max, ρ/ρ_max, ĝ_x, ĝ_y, ref_err/5 cm, t/T); 5 Jacobian features: j_i = (∂p_ee/∂q_i)/reach (3, root frame), j_i·ref_err/5 cm, j_i·ĝ; 5 descriptors: l_i / reach, min(r_i, 180°) / 180°, w_i, i / (N−1), 1 if prismatic |
| `mask` | M | – | 1 for the robot's N joints, 0 for padding |
| `P` | M·M | – | the prior P (method §2), zero-padded |
| `A` | M·M | – | the row-normalised chain adjacency A, zero-padded |
| `hand` | 8 | m, m, m, rad/s | g − p_ee (3), p_ref(t+1) − p_ee (3), the arm's reach Σl_i and its a_max: what a task-space actor needs to command the hand in metres (:func:`resolved_rate`) |

with M = ``MAX_JOINTS``. Joint identity comes from the descriptors, never from an index embedding,
so a joint of an unseen arm is described by what it is. The Jacobian features say what the joint
does now: j_i is how the hand moves per unit of q̇_i at the current q (FK of the arm's URDF,
:class:`~structprior.torch_kinematics.TorchArm`), and its products with the tracking error and the
goal direction are the transposed-Jacobian terms J^T e of a classical tracker, per joint. Actions are normalised: a network outputs
ã ∈ [−1, 1]^M and the robot gets a_i = ã_i · a_max for its first N entries (:meth:`RobotTable.decode`).

:class:`RobotTable` holds one robot's constant part (descriptors, P, A, mask) and converts
observations (torch, batched, differentiable) and actions.
"""

from __future__ import annotations

import numpy as np
import torch

from structprior.errors import StructPriorError
from structprior.layout import ObsField, ObsLayout
from structprior.nn import NodeFeatureEncoder
from structprior.prior import StructuralPrior
from structprior.torch_kinematics import TorchArm

MAX_JOINTS = 10  # M: the largest arm one robot-agnostic network serves (an input size limit)
RAW_DIM = 11  # NodeFeatureEncoder.raw with all three tracking extras
JACOBIAN_DIM = 5
DESCRIPTOR_DIM = 5
NODE_DIM = RAW_DIM + JACOBIAN_DIM + DESCRIPTOR_DIM
W_COLUMN = RAW_DIM + JACOBIAN_DIM + 2  # w_i among a node's features (descriptors: l, r, w, …)
HAND_DIM = 8  # the `hand` field: g − p_ee, ref_err, reach, a_max
DAMPING = 0.05  # m: λ of the damped pseudo-inverse, the DLS controller's (envs.dls)
NEEDS = ("q", "qd", "p_ee", "goal", "a_prev", "ref_err", "phase")


def universal_layout(m: int = MAX_JOINTS) -> ObsLayout:
    return ObsLayout(
        (
            ObsField("nodes", m * NODE_DIM, "-", "per-joint features and descriptors, padded"),
            ObsField("mask", m, "-", "1 for a real joint, 0 for padding"),
            ObsField("P", m * m, "-", "prior P, zero-padded"),
            ObsField("A", m * m, "-", "row-normalised chain adjacency, zero-padded"),
            ObsField("hand", HAND_DIM, "m, rad/s", "g − p_ee, ref_err (m), reach (m), a_max (rad/s)"),
        )
    )


RANGE_CAP = 180.0  # degrees: a half range beyond a full turn reaches no angle that 180° does not


def joint_descriptors(prior: StructuralPrior) -> np.ndarray:
    """(N, 5): link length / reach, min(half range, 180°) / 180°, node weight w, chain position, prismatic.

    The range is capped at a full turn (±180°): UR and xArm joints are limited to ±360°, and without
    the cap their descriptor (2.0) lay outside everything the training arms show (≤ 1.0)."""
    n = prior.n
    reach = float(np.sum(prior.l)) or 1.0
    pos = np.arange(n) / max(n - 1, 1)
    prismatic = np.array([t == "prismatic" for t in prior.joint_types], dtype=float)
    return np.stack([prior.l / reach, np.minimum(prior.r, RANGE_CAP) / RANGE_CAP, prior.w, pos, prismatic], axis=1)


class RobotTable:
    """One robot's constant padded fields and its observation/action conversions.

    ``RobotTable(prior, layout, a_max, arm)``; ``encode(s)`` (B, D) → (B, D_u); ``decode(ã)`` (B, M) → (B, N).
    ``arm`` is the chain's :class:`TorchArm` (its URDF, base and ee)."""

    def __init__(self, prior: StructuralPrior, layout: ObsLayout, a_max: float, arm: TorchArm, m: int = MAX_JOINTS):
        if prior.n > m:
            raise StructPriorError(
                f"this arm has {prior.n} joints; a robot-agnostic policy serves arms of at most {m}"
            )
        missing = [f for f in NEEDS if f not in layout]
        if missing:
            raise StructPriorError(
                f"the robot-agnostic observation needs the tracking task's fields (missing {', '.join(missing)}); "
                "use --task tracking"
            )
        if arm.names != list(prior.joint_names):
            raise StructPriorError(f"the arm's joints {arm.names} are not the prior's {list(prior.joint_names)}")
        self.n, self.m, self.a_max, self.arm = prior.n, m, float(a_max), arm
        self.reach = float(np.sum(prior.l)) or 1.0
        self.layout, self.out = layout, universal_layout(m)
        self.features = NodeFeatureEncoder(prior, layout).requires_grad_(False)  # its .raw only
        n = prior.n
        desc = np.zeros((m, DESCRIPTOR_DIM))
        desc[:n] = joint_descriptors(prior)
        P, A, mask = np.zeros((m, m)), np.zeros((m, m)), np.zeros(m)
        P[:n, :n], A[:n, :n], mask[:n] = prior.P, prior.A, 1.0
        self._desc = torch.tensor(desc, dtype=torch.float32)
        self._const = torch.tensor(np.concatenate([mask, P.ravel(), A.ravel()]), dtype=torch.float32)

    def encode(self, s: torch.Tensor) -> torch.Tensor:
        """(B, D) native observations → (B, D_u), differentiable in ``s``."""
        raw = self.features.raw(s)  # (B, N, 11)
        get, b = self.layout.get, s.shape[0]
        j = self.arm.jacobian(get(s, "q")).transpose(1, 2) / self.reach  # (B, N, 3): j_i per joint
        v = get(s, "goal") - get(s, "p_ee")
        g_hat = v / v.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        e = get(s, "ref_err") / NodeFeatureEncoder.REF_ERR_SCALE
        jac = torch.cat([j, (j @ e[:, :, None]), (j @ g_hat[:, :, None])], dim=-1)  # (B, N, 5)
        pad = s.new_zeros(b, self.m - self.n, RAW_DIM + JACOBIAN_DIM)
        desc = self._desc.to(s.device, s.dtype).expand(b, -1, -1)
        nodes = torch.cat([torch.cat([torch.cat([raw, jac], dim=-1), pad], dim=1), desc], dim=-1).reshape(b, -1)
        scale = s.new_tensor([self.reach, self.a_max]).expand(b, -1)
        hand = torch.cat([v, get(s, "ref_err") / 100.0, scale], dim=-1)  # ref_err: cm → m
        return torch.cat([nodes, self._const.to(s.device, s.dtype).expand(b, -1), hand], dim=-1)

    def decode(self, a: torch.Tensor) -> torch.Tensor:
        """(B, M) normalised actions → (B, N) joint velocities of this robot."""
        return a[..., : self.n] * self.a_max


def resolved_rate(J: torch.Tensor, v: torch.Tensor, null: torch.Tensor, damping: float = DAMPING) -> torch.Tensor:
    """q̇ = J⁺_λ v + (I − J⁺_λ J) q̇₀ with J⁺_λ = Jᵀ(JJᵀ + λ²I)⁻¹: the joint velocities that move the
    hand at v (m/s) with the least joint motion, plus q̇₀ projected where the hand does not move.

    J (B, 3, M) m/rad (a padded joint's column is zero, so its q̇ is q̇₀'s, which callers zero), v
    (B, 3), null q̇₀ (B, M). Differentiable in all three; the damping keeps it bounded at singularities."""
    inv = inverse_3x3(J @ J.transpose(1, 2) + damping**2 * torch.eye(3, dtype=J.dtype, device=J.device))

    def pinv(x: torch.Tensor) -> torch.Tensor:  # J⁺_λ x, x (B, 3)
        return (J.transpose(1, 2) @ (inv @ x[..., None])).squeeze(-1)

    return pinv(v) + null - pinv((J @ null[..., None]).squeeze(-1))


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                        a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], dim=-1)  # fmt: skip


def inverse_3x3(A: torch.Tensor) -> torch.Tensor:
    """A⁻¹ of (B, 3, 3) by cofactors, [r₁×r₂ | r₂×r₀ | r₀×r₁] / det for rows r_i: plain arithmetic, so an
    ONNX export of a task-space actor works (torch.linalg.solve and inv have no ONNX op). For the
    damped JJᵀ + λ²I, symmetric with det ≥ λ⁶, it is as exact as a solve."""
    r0, r1, r2 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
    c0, c1, c2 = _cross(r1, r2), _cross(r2, r0), _cross(r0, r1)
    det = (r0 * c0).sum(-1)
    return torch.stack([c0, c1, c2], dim=-1) / det[..., None, None]
