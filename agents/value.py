"""SHAC's value side (method §9): the critic V(s) and the running observation statistics it reads through."""

from __future__ import annotations

import torch
from torch import nn


class RunningMeanStd(nn.Module):
    """Mean and variance of every observation seen (Chan et al.'s parallel merge, float64)."""

    def __init__(self, dim: int, eps: float = 1e-4):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(eps, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[0]).double()
        m, v, k = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        total = self.count + k
        delta = m - self.mean
        self.var.copy_((self.var * self.count + v * k + delta**2 * self.count * k / total) / total)
        self.mean.add_(delta * k / total)
        self.count.copy_(total)

    def snapshot(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(mean, 1/std) as float32, frozen for one window."""
        return self.mean.float().clone(), (self.var + 1e-8).rsqrt().float()


class ValueCritic(nn.Module):
    """V(s) = MLP(ŝ): 2 × (Linear → LayerNorm → ELU) → 1, ŝ = the normalised observation."""

    def __init__(self, obs_dim: int, hidden: int = 128):
        super().__init__()
        layers, d = [], obs_dim
        for _ in range(2):
            layers += [nn.Linear(d, hidden), nn.LayerNorm(hidden), nn.ELU()]
            d = hidden
        self.body = nn.Sequential(*layers, nn.Linear(d, 1))

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return self.body(s).squeeze(-1)
