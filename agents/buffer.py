"""A preallocated tensor replay buffer on the training device."""

from __future__ import annotations

import torch


class ReplayBuffer:
    """Ring buffer of (s, a, r, s', terminated). Truncation is not stored: it is not terminal."""

    def __init__(self, state_dim: int, action_dim: int, capacity: int, device: str | torch.device = "cpu"):
        self.capacity, self.device = capacity, torch.device(device)
        self.s = torch.zeros(capacity, state_dim, device=self.device)
        self.a = torch.zeros(capacity, action_dim, device=self.device)
        self.r = torch.zeros(capacity, device=self.device)
        self.s2 = torch.zeros(capacity, state_dim, device=self.device)
        self.term = torch.zeros(capacity, device=self.device)
        self.ptr, self.size = 0, 0

    def add_batch(self, s, a, r, s2, terminated) -> None:
        """Add k transitions at once (tensors on any device)."""
        k = len(r)
        idx = (self.ptr + torch.arange(k, device=self.device)) % self.capacity
        self.s[idx] = s.to(self.device, torch.float32)
        self.a[idx] = a.to(self.device, torch.float32)
        self.r[idx] = r.to(self.device, torch.float32)
        self.s2[idx] = s2.to(self.device, torch.float32)
        self.term[idx] = terminated.to(self.device, torch.float32)
        self.ptr = int((self.ptr + k) % self.capacity)
        self.size = min(self.size + k, self.capacity)

    def sample(self, batch: int, generator: torch.Generator) -> tuple[torch.Tensor, ...]:
        idx = torch.randint(0, self.size, (batch,), generator=generator, device=generator.device)
        idx = idx.to(self.device)
        return self.s[idx], self.a[idx], self.r[idx], self.s2[idx], self.term[idx]

    def state_dict(self) -> dict:
        n = self.size
        return {
            "capacity": self.capacity,
            "ptr": self.ptr,
            "size": n,
            "s": self.s[:n].cpu().clone(),
            "a": self.a[:n].cpu().clone(),
            "r": self.r[:n].cpu().clone(),
            "s2": self.s2[:n].cpu().clone(),
            "term": self.term[:n].cpu().clone(),
        }

    def load_state_dict(self, d: dict) -> None:
        if d["capacity"] != self.capacity or d["s"].shape[1:] != self.s.shape[1:]:
            raise ValueError("replay buffer in the checkpoint has another capacity or state size")
        n = d["size"]
        for k in ("s", "a", "r", "s2", "term"):
            getattr(self, k)[:n] = d[k].to(self.device)
        self.ptr, self.size = int(d["ptr"]), int(n)
