"""A trained actor as an evaluation policy (the ``envs.evaluation.Policy`` protocol, by shape)."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class ActorPolicy:
    """``act(obs (D,)) → action (N,)``: the actor's deterministic output, no exploration noise."""

    def __init__(self, actor: nn.Module, device: str | torch.device = "cpu"):
        self.actor, self.device = actor.eval(), torch.device(device)
        self.name = getattr(actor, "kind", "actor")

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.actor(torch.as_tensor(obs, dtype=torch.float32, device=self.device)[None])[0].cpu().numpy()

    __call__ = act


class UniversalPolicy(ActorPolicy):
    """A robot-agnostic actor (``ugt``) on one robot: its own observation → the padded universal one
    (``table.encode``) → the actor → that robot's joint velocities (``table.decode``)."""

    def __init__(self, actor: nn.Module, table, device: str | torch.device = "cpu"):
        super().__init__(actor, device)
        self.table = table

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        s = torch.as_tensor(obs, dtype=torch.float32, device=self.device)[None]
        return self.table.decode(self.actor(self.table.encode(s)))[0].cpu().numpy()

    __call__ = act
