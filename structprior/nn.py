"""Reusable torch modules that turn a :class:`StructuralPrior` into network inputs and biases.

- :class:`NodeFeatureEncoder`: flat state → N joint-level features (method §3), with a learnable
  1-d joint identity concatenated. It reads the state by field name through an
  :class:`~structprior.layout.ObsLayout` (fields q, qd, p_ee, goal), so it serves any
  environment that declares those fields, in any order.
- :class:`StructuralAttentionBias`: B_h = α_h P + tanh(Δ_h) for H heads (method §4), an additive
  float mask for any attention, e.g. ``F.scaled_dot_product_attention(q, k, v, attn_mask=bias())``.
"""

from __future__ import annotations

import torch
from torch import nn

from structprior.layout import ObsLayout
from structprior.prior import StructuralPrior

EPS = 1e-6


def _buffer(x) -> torch.Tensor:
    return torch.tensor(x.copy(), dtype=torch.float32)


class NodeFeatureEncoder(nn.Module):
    """s (B, D) with fields q, qd, p_ee, goal → x (B, N, 7) per method §3.

    x̃_i = [q_i, q̇_i / v_max, (Σ_{k≤i} q_k) / (N·3), ρ / ρ_max, ĝ_x, ĝ_y] with v = g − p_ee,
    ρ = ||v||, ĝ = v / max(ρ, ε); then the learnable identity e_i ∈ R is appended.

    Optional fields, used when the layout has them (the ``tracking`` task): ``a_prev`` adds
    a_prev,i / v_max to joint i; ``ref_err`` (cm) adds its three components / 5 (so a 5 cm lag is 1)
    and ``phase`` adds t/T, both shared by every joint like ρ and ĝ.
    """

    base_dim = 6
    REF_ERR_SCALE = 5.0  # cm

    def __init__(self, prior: StructuralPrior, layout: ObsLayout, identity_dim: int = 1):
        super().__init__()
        layout.require("q", "qd", "p_ee", "goal")
        q = layout.slice("q")
        if q.stop - q.start != prior.n:
            raise ValueError(f"observation has {q.stop - q.start} joint angles, the prior {prior.n} joints")
        self.layout = layout
        self.n = prior.n
        self.velocity_bound = float(prior.velocity_bound)
        self.workspace_scale = float(prior.workspace_scale)
        self.cum_scale = float(prior.n * prior.cumulative_angle_scale)
        self.identity = nn.Parameter(torch.randn(prior.n, identity_dim) * 0.1)
        self.extras = tuple(f for f in ("a_prev", "ref_err", "phase") if f in layout)
        self.raw_dim = self.base_dim + sum({"a_prev": 1, "ref_err": 3, "phase": 1}[f] for f in self.extras)
        self.out_dim = self.raw_dim + identity_dim

    def raw(self, s: torch.Tensor) -> torch.Tensor:
        n, get = self.n, self.layout.get
        q, qd = get(s, "q"), get(s, "qd")
        v = get(s, "goal") - get(s, "p_ee")
        rho = v.norm(dim=-1, keepdim=True)
        g_hat = v / rho.clamp_min(EPS)
        per_state = [rho / self.workspace_scale, g_hat[:, :2]]  # (B, 3)
        per_joint = [q, qd / self.velocity_bound, q.cumsum(-1) / self.cum_scale]
        if "a_prev" in self.extras:
            per_joint.append(get(s, "a_prev") / self.velocity_bound)
        if "ref_err" in self.extras:
            per_state.append(get(s, "ref_err") / self.REF_ERR_SCALE)
        if "phase" in self.extras:
            per_state.append(get(s, "phase"))
        per_state = torch.cat(per_state, dim=-1)
        return torch.cat([torch.stack(per_joint, dim=-1), per_state[:, None, :].expand(-1, n, -1)], dim=-1)

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        x = self.raw(s)
        return torch.cat([x, self.identity.expand(x.shape[0], -1, -1)], dim=-1)


class StructuralAttentionBias(nn.Module):
    """B_h = α_h P + tanh(Δ_h), h = 1..H; α_h init 1, Δ_h init 0 (method §4). Returns (H, N, N)."""

    def __init__(self, prior: StructuralPrior, heads: int):
        super().__init__()
        self.register_buffer("P", _buffer(prior.P))
        self.alpha = nn.Parameter(torch.ones(heads))
        self.delta = nn.Parameter(torch.zeros(heads, prior.n, prior.n))

    def forward(self) -> torch.Tensor:
        return self.alpha[:, None, None] * self.P + torch.tanh(self.delta)
