"""TD3 as GT-TD3 trains it (method §5, Table 2), readable top to bottom.

    y   = r + γ (1 − terminated) min_k Q'_k(s', ã)
    ã   = clip(π'(s') + ε, −a_max, a_max),   ε = clip(N(0, (σ a_max)²), −c a_max, c a_max)
    L_Q = SmoothL1(Q_1(s, a), y) + SmoothL1(Q_2(s, a), y)
    L_π = −Q_1(s, π(s)) + λ mean((π(s)/a_max)²) + λ_u mean(u(s)²)     every d critic updates
          (π = a_max tanh(u); λ_u, ``preact_reg``, acts before the tanh, where a saturated
          output still has a gradient: see method §5)
    θ' ← τ θ + (1 − τ) θ'                              critics after every critic update,
                                                        actor after every actor update
A time-limit truncation is not terminal: the buffer stores only ``terminated`` and the target
bootstraps through truncations. Gradients are clipped to norm 1.0 on actor and critics.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn.functional as F
from torch import nn

from agents.config import TD3Config


class TD3:
    def __init__(self, actor: nn.Module, critic: nn.Module, a_max: float, cfg: TD3Config, device="cpu"):
        self.cfg, self.a_max, self.device = cfg, float(a_max), torch.device(device)
        self.actor = actor.to(self.device)
        self.critic = critic.to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        # parameter lists are cached: walking the module tree every update costs as much as a small net
        self.actor_params, self.critic_params = list(self.actor.parameters()), list(self.critic.parameters())
        self.actor_target_params = list(self.actor_target.parameters())
        self.critic_target_params = list(self.critic_target.parameters())
        self.actor_opt = _adam(self.actor_params, cfg.actor_lr)
        self.critic_opt = _adam(self.critic_params, cfg.critic_lr)
        self.critic_updates = 0

    def compile(self) -> None:
        """torch.compile the four networks in place (optional: see benchmarks/bench_update.py).

        Actors compile their ``preact`` (which ``forward`` calls), so TD3 can read u compiled too."""
        for net in (self.actor, self.actor_target):
            if hasattr(net, "preact"):
                net.preact = torch.compile(net.preact)
            else:
                net.compile()
        for net in (self.critic, self.critic_target):
            net.compile()

    # --- the target (method §5) ---------------------------------------------------------------
    @torch.no_grad()
    def target(self, r, s2, terminated, generator: torch.Generator | None = None) -> torch.Tensor:
        cfg, a_max = self.cfg, self.a_max
        a2 = self.actor_target(s2)
        noise = torch.randn(a2.shape, generator=generator, device=a2.device) * (cfg.policy_noise * a_max)
        eps = noise.clamp(-cfg.noise_clip * a_max, cfg.noise_clip * a_max)
        a_tilde = (a2 + eps).clamp(-a_max, a_max)
        q1, q2 = self.critic_target(s2, a_tilde)
        return r + cfg.gamma * (1.0 - terminated) * torch.min(q1, q2)

    # --- one update round ---------------------------------------------------------------------
    def update(self, batch, generator: torch.Generator | None = None, actor: bool = True) -> dict[str, float]:
        """One critic update, and an actor update every ``policy_delay`` (``actor=False``: critic only)."""
        out = self.update_critic(batch, generator)
        if actor and self.critic_updates % self.cfg.policy_delay == 0:
            out |= self.update_actor(batch[0])
        return out

    def update_critic(self, batch, generator: torch.Generator | None = None) -> dict[str, float]:
        s, a, r, s2, terminated = batch
        y = self.target(r, s2, terminated, generator)
        q1, q2 = self.critic(s, a)
        critic_loss = F.smooth_l1_loss(q1, y) + F.smooth_l1_loss(q2, y)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        nn.utils.clip_grad_norm_(self.critic_params, self.cfg.grad_clip)
        self.critic_opt.step()
        soft_update(self.critic_target_params, self.critic_params, self.cfg.tau)
        self.critic_updates += 1
        return {"critic_loss": critic_loss.item(), "q1": q1.mean().item()}

    def update_actor(self, s: torch.Tensor) -> dict[str, float]:
        # the critic is a fixed function here: freezing it skips its weight gradients (~1/6 of the work)
        self.critic.requires_grad_(False)
        try:
            # a BoundedActor exposes u; any other module is taken as already bounded (no u term)
            u = self.actor.preact(s) if hasattr(self.actor, "preact") else None
            pi = self.actor(s) if u is None else self.a_max * torch.tanh(u)
            q_pi = self.critic.q1(s, pi)
            actor_loss = -q_pi.mean() + self.cfg.action_reg * ((pi / self.a_max) ** 2).mean()
            if self.cfg.preact_reg and u is not None:
                actor_loss = actor_loss + self.cfg.preact_reg * (u**2).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
        finally:
            self.critic.requires_grad_(True)
        nn.utils.clip_grad_norm_(self.actor_params, self.cfg.grad_clip)
        self.actor_opt.step()
        soft_update(self.actor_target_params, self.actor_params, self.cfg.tau)
        out = {"actor_loss": actor_loss.item()}
        if u is not None:  # the collapse monitor: median |u| (saturation when it grows past ~3)
            out["preact_abs"] = u.detach().abs().median().item()
        return out

    # --- exploration: the behaviour policy is the agent's, not the collector's -------------------
    @torch.no_grad()
    def explore(self, s: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """a = clip(π(s) + N(0, (σ_explore a_max)²), ±a_max) for a batch of states (B, D)."""
        a = self.actor(s)
        noise = torch.randn(a.shape, generator=generator, device=a.device) * (self.cfg.exploration_noise * self.a_max)
        return (a + noise).clamp(-self.a_max, self.a_max)

    def random_actions(self, batch: int, action_dim: int, generator: torch.Generator) -> torch.Tensor:
        """Uniform actions in ±a_max (the warm-up phase's behaviour policy)."""
        u = torch.rand(batch, action_dim, generator=generator, device=generator.device)
        return (u * 2 - 1) * self.a_max

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "critic_updates": self.critic_updates,
        }

    def load_state_dict(self, d: dict) -> None:
        """Load a saved state; one that does not fit these networks is refused before any is loaded."""
        self.check_state_dict(d)
        for k in NETWORKS + OPTIMISERS:
            getattr(self, k).load_state_dict(d[k])
        self.critic_updates = d["critic_updates"]

    def check_state_dict(self, d) -> None:
        """ValueError naming the first entry of ``d`` (a checkpoint's, untrusted) that this agent
        could not use: a missing network, a weight or Adam moment of another shape, a bogus count."""
        if not isinstance(d, dict):
            raise ValueError(f"agent state is a {type(d).__name__}, not a mapping")
        missing = [k for k in (*NETWORKS, *OPTIMISERS, "critic_updates") if k not in d]
        if missing:
            raise ValueError(f"agent state has no {', '.join(missing)}")
        for k in NETWORKS:
            _check_tensors(d[k], getattr(self, k).state_dict(), f"agent.{k}")
        for k, params in zip(OPTIMISERS, (self.actor_params, self.critic_params)):
            _check_adam(d[k], getattr(self, k).state_dict(), params, f"agent.{k}")
        if type(d["critic_updates"]) is not int or d["critic_updates"] < 0:
            raise ValueError(f"agent.critic_updates must be a count, got {d['critic_updates']!r}")


NETWORKS = ("actor", "critic", "actor_target", "critic_target")
OPTIMISERS = ("actor_opt", "critic_opt")


def _check_tensors(sd, ref: dict, where: str) -> None:
    """``sd`` has exactly ``ref``'s keys, each a tensor of the same shape and dtype."""
    if not isinstance(sd, dict) or set(sd) != set(ref):
        raise ValueError(f"{where} holds other weights than this network's")
    for k, r in ref.items():
        v = sd[k]
        if not isinstance(v, torch.Tensor) or v.shape != r.shape or v.dtype != r.dtype:
            got = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
            raise ValueError(f"{where}.{k} is {got}; this network needs {r.dtype} {tuple(r.shape)}")


def _group_value_ok(key: str, v, ref) -> bool:
    """An optimiser hyper-parameter of the type this optimiser uses, finite, and a positive lr."""
    floats = [x for x in (v if isinstance(v, tuple) else (v,)) if isinstance(x, float)]
    same = type(v) is type(ref) and (not isinstance(v, tuple) or len(v) == len(ref))
    return same and all(math.isfinite(x) for x in floats) and (key != "lr" or v > 0)


def _check_adam(sd, ref: dict, params: list[torch.Tensor], where: str) -> None:
    """An Adam state dict that fits ``params``: torch checks neither moment shapes nor group values,
    and a fused step on a moment of the wrong size corrupts memory."""
    if not (isinstance(sd, dict) and isinstance(sd.get("state"), dict) and isinstance(sd.get("param_groups"), list)):
        raise ValueError(f"{where} is not an optimiser state")
    if len(sd["param_groups"]) != len(ref["param_groups"]):
        raise ValueError(f"{where} has {len(sd['param_groups'])} parameter groups, this optimiser 1")
    for group, ref_group in zip(sd["param_groups"], ref["param_groups"]):
        if not isinstance(group, dict) or set(group) != set(ref_group) or group["params"] != ref_group["params"]:
            raise ValueError(f"{where} has a parameter group of another optimiser")
        for k, r in ref_group.items():
            if not _group_value_ok(k, group[k], r):
                raise ValueError(f"{where} hyper-parameter {k} is {group[k]!r}; expected a {type(r).__name__}")
    for i, st in sd["state"].items():
        if type(i) is not int or not 0 <= i < len(params):
            raise ValueError(f"{where} has state for parameter {i!r}, which this network does not have")
        p = params[i]
        if not isinstance(st, dict) or set(st) != {"step", "exp_avg", "exp_avg_sq"}:
            raise ValueError(f"{where} state of parameter {i} is not Adam's (step, exp_avg, exp_avg_sq)")
        for k in ("exp_avg", "exp_avg_sq"):
            m = st[k]
            if not isinstance(m, torch.Tensor) or m.shape != p.shape or m.dtype != p.dtype:
                got = tuple(m.shape) if isinstance(m, torch.Tensor) else type(m).__name__
                raise ValueError(f"{where} {k} of parameter {i} is {got}; the parameter is {tuple(p.shape)}")
        if not isinstance(st["step"], torch.Tensor) or st["step"].numel() != 1 or float(st["step"]) < 0:
            raise ValueError(f"{where} step of parameter {i} is not a count")


@torch.no_grad()
def soft_update(target: list[torch.Tensor], source: list[torch.Tensor], tau: float) -> None:
    """θ' ← τ θ + (1 − τ) θ' for every parameter, in one fused call."""
    torch._foreach_lerp_(target, source, tau)


def _adam(params: list[torch.Tensor], lr: float) -> torch.optim.Adam:
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)  # one kernel for all parameters
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)
