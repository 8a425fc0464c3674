"""SHAC — short-horizon actor-critic (Xu et al. 2022) through the differentiable kinematic twin
(method §9), readable top to bottom.

One :meth:`SHAC.learn` call is one iteration:

1. roll the E envs h steps with the actor, keeping the autograd graph (the twin is differentiable
   in the actions; the state is cut at the window's start, ``env.detach()``); the action is
   a = a_max tanh(u(s) + σε), ε ~ N(0, I) drawn from the agent's generator (reparameterised);
2. actor loss  L_π = −1/(h E) Σ_env Σ_segments [ Σ_k γ^k r_k + γ^K V'(s_end) ]  (+ λ_u mean u²)
   where a segment ends at the window's end or where the env's episode ends inside the window
   (truncation: bootstrap V' on the episode's final observation; termination: V' = 0; the
   discount and the sum restart with the next episode); one Adam step, gradient norm clipped;
3. critic V(s): ``critic_iterations`` passes over minibatches of the window's (detached)
   observations, regressed (MSE) on TD(λ) targets built from the window's rewards and V';
4. target critic θ' ← α θ' + (1 − α) θ; the running mean/std of observations (the critic's input
   normaliser) absorbs the window.

Three departures from the paper's algorithm, each a setting (method §9 has the measurements):
``stagger`` desynchronises the envs' episodes once, at the first window; ``policy_feedback_grad``
(off by default) would also backpropagate through the actor's input s_t — by default the gradient
reaches each action through the twin's state and the later rewards, with the later actions held
fixed; ``bootstrap_grad`` scales the gradient through V'(s_end) (1, SHAC's, by default).

The actor sees raw observations, exactly as under TD3 (the four actors scale their own inputs,
method §3), so ``ActorPolicy``, evaluation and checkpoints need nothing new; only the critic,
which is SHAC's own, reads normalised observations.

The env is duck-typed (``agents`` does not import ``envs``): ``num_envs``, ``obs()`` (the
current (E, D) observation), ``needs_reset`` ((E,) bool: the next step autoresets that env),
``detach()``, ``state_dict()``/``load_state_dict()`` (for ``stagger``), ``cfg.episode_steps``, and
a Gymnasium ``step`` that returns torch tensors and is differentiable in the actions — that is
:class:`envs.kinematic_env.KinematicTrackingVectorEnv`. Its episodes must be running (``reset``
once before the first ``learn``); SHAC never resets it. Everything random in ``learn`` comes from
the agent's own generator and the env's, so agent + env state dicts resume a run exactly.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn

from agents.config import SHACConfig
from agents.td3 import _check_adam, _check_tensors, soft_update
from agents.value import RunningMeanStd, ValueCritic


class SHAC:
    """``SHAC(actor, obs_dim, cfg, device)``; per iteration ``stats = learn(env)``."""

    def __init__(self, actor: nn.Module, obs_dim: int, cfg: SHACConfig | None = None, device="cpu", seed: int = 0):
        self.cfg = cfg = cfg or SHACConfig()
        self.device = torch.device(device)
        self.actor = actor.to(self.device)
        self.has_preact = hasattr(actor, "preact")  # tanh-bounded: the noise and λ_u act on u
        self.a_max = float(actor.a_max)
        self.critic = ValueCritic(obs_dim, cfg.critic_hidden).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.obs_rms = RunningMeanStd(obs_dim).to(self.device)
        self.actor_params, self.critic_params = list(self.actor.parameters()), list(self.critic.parameters())
        self.critic_target_params = list(self.critic_target.parameters())
        self.actor_opt = _adam(self.actor_params, cfg.actor_lr, cfg.betas)
        self.critic_opt = _adam(self.critic_params, cfg.critic_lr, cfg.betas)
        self.gen = torch.Generator(device=self.device).manual_seed(seed)
        self.windows = 0  # learn calls so far
        self.env_steps = 0  # h·E per learn call
        self.ep_return = None  # (E,) undiscounted return of each env's running episode (for stats)

    # --- acting -----------------------------------------------------------------------------------
    def act(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        """(a, u, ε): the actor's action (with the graph unless under no_grad), reparameterised noise
        before the tanh when ``noise_std`` > 0; u (None for an actor without ``preact``); the noise
        ε drawn (None without noise), so the same action can be recomputed from (s, ε)."""
        base = self._base(s)
        eps = self._randn(base.shape) if self.cfg.noise_std else None
        return self._squash(base, eps), (base if self.has_preact else None), eps

    def _base(self, s: torch.Tensor) -> torch.Tensor:
        """What the noise is added to: u(s) for a tanh-bounded actor, else the action π(s)."""
        return self.actor.preact(s) if self.has_preact else self.actor(s)

    def _squash(self, base: torch.Tensor, eps: torch.Tensor | None) -> torch.Tensor:
        """a from the actor's output and ε: a_max tanh(u + σε), or clip(π(s) + σ a_max ε) for an
        actor without ``preact``."""
        sigma = self.cfg.noise_std
        if self.has_preact:
            return self.a_max * torch.tanh(base if eps is None else base + sigma * eps)
        return base if eps is None else (base + sigma * self.a_max * eps).clamp(-self.a_max, self.a_max)

    def _backward_batched(self, actor_loss: torch.Tensor, leaves: list, obs_buf: torch.Tensor, noise_buf: list) -> None:
        """The actor's gradient of L_π (+ λ_u mean u²) in two backward passes that give the same
        gradient as one through the window: first through the twin only, to g_i = ∂L_π/∂a_i for every
        action of the window (cheap), then the actor's forward again on all h·E window states at
        once with the same noise, and the vector–Jacobian product Σ_i g_i · ∂a_i/∂θ. Exact because,
        with ``policy_feedback_grad`` off, θ reaches L_π only through the actions; the gain is that
        one batched actor pass costs less than h small ones (GT at E = 16, h = 8: 43 vs 71 ms)."""
        cfg = self.cfg
        g = torch.autograd.grad(actor_loss, leaves, allow_unused=True)
        g = torch.stack([torch.zeros_like(a) if gi is None else gi for gi, a in zip(g, leaves)])
        s = obs_buf.reshape(-1, obs_buf.shape[-1])
        base = self._base(s)
        eps = torch.stack(noise_buf).reshape(base.shape) if noise_buf[0] is not None else None
        surrogate = (self._squash(base, eps) * g.reshape(base.shape)).sum()
        if cfg.preact_reg and self.has_preact:
            surrogate = surrogate + cfg.preact_reg * (base * base).mean()  # = the mean over steps of mean u²
        surrogate.backward()

    def _randn(self, shape) -> torch.Tensor:
        return torch.randn(shape, generator=self.gen, device=self.device)

    def value(self, critic: nn.Module, s: torch.Tensor, norm: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        return critic((s - norm[0]) * norm[1]) if self.cfg.obs_norm else critic(s)

    # --- one iteration ----------------------------------------------------------------------------
    def learn(self, env, progress: float | None = None) -> dict[str, float]:
        """One window of h steps of every env, one actor step, the critic fit and the target update.

        ``progress`` ∈ [0, 1], the fraction of the run done (the trainer's step / total steps, a
        benchmark's elapsed / budget), sets the linear learning-rate decay; None: the decay runs
        over ``lr_decay_windows`` learn calls (0: constant rates)."""
        cfg, dev = self.cfg, self.device
        h, E, gamma = cfg.horizon, env.num_envs, cfg.gamma
        lr_a, lr_c = self._set_lr(progress)
        norm = self.obs_rms.snapshot()
        if self.ep_return is None or self.ep_return.shape[0] != E:
            self.ep_return = torch.zeros(E, device=dev)

        if self.windows == 0 and cfg.stagger:
            self.stagger(env)
        env.detach()
        obs = env.obs().to(dev, torch.float32)
        autoreset = env.needs_reset.to(dev).clone()
        D = obs.shape[-1]
        obs_buf = torch.zeros(h, E, D, device=dev)
        rew_buf, next_v = torch.zeros(h, E, device=dev), torch.zeros(h, E, device=dev)
        cut_buf = torch.zeros(h, E, dtype=torch.bool, device=dev)  # a segment (λ-return) ends here
        valid_buf = torch.zeros(h, E, dtype=torch.bool, device=dev)  # a real transition (not an autoreset)
        acc = torch.zeros(E, device=dev)  # Σ γ^t r_t of the running segment (with the graph)
        disc = torch.ones(E, device=dev)  # γ^t of the next reward in the segment
        total = torch.zeros((), device=dev)
        preact_sq, finished, u_abs = torch.zeros((), device=dev), [], []

        batched = cfg.batched_actor_grad and not cfg.policy_feedback_grad
        leaves, noise_buf = [], []  # the batched path: the actions as leaves, the noise drawn for them
        for i in range(h):
            obs_buf[i] = obs.detach()
            valid = ~autoreset
            if batched:  # act without a graph; the actor's backward runs once, batched, below
                with torch.no_grad():
                    a, u, eps = self.act(obs)
                a = a.requires_grad_(True)
                leaves.append(a)
                noise_buf.append(eps)
            else:
                a, u, _ = self.act(obs if cfg.policy_feedback_grad else obs.detach())
            if u is not None:
                u_abs.append(u.detach().abs().median())
                if cfg.preact_reg and not batched:
                    preact_sq = preact_sq + (u * u).mean()
            obs, r, term, trunc, _ = env.step(a)
            obs = obs.to(dev, torch.float32)
            r = r.to(dev, torch.float32) * cfg.reward_scale
            term, trunc = term.to(dev), trunc.to(dev)
            done = (term | trunc) & valid
            cut = done | (i == h - 1)
            acc = acc + disc * r  # r = 0 on an autoreset step, whose disc is 1: no change
            if bool(cut.any()):
                with torch.no_grad():
                    v_all = self.value(self.critic_target, obs, norm)
                idx = cut.nonzero().flatten()
                v = self.value(self.critic_target, _scale_grad(obs[idx], cfg.bootstrap_grad), norm)
                v = v.masked_fill(term[idx], 0.0)
                total = total + (acc[idx] + gamma * disc[idx] * v).sum()
                next_v[i] = v_all.masked_fill(term, 0.0)
            else:
                with torch.no_grad():
                    next_v[i] = self.value(self.critic_target, obs, norm).masked_fill(term, 0.0)
            rew_buf[i], cut_buf[i], valid_buf[i] = r.detach(), cut, valid
            with torch.no_grad():  # episode bookkeeping for the stats (undiscounted, unscaled)
                self.ep_return = self.ep_return + r.detach() / cfg.reward_scale
                if bool(done.any()):
                    finished.append(self.ep_return[done].clone())
                self.ep_return = self.ep_return.masked_fill(done | ~valid, 0.0)
            # the next segment of an ended env starts after its autoreset step: γ⁰, empty sum
            restart = cut | ~valid
            acc = acc.masked_fill(restart, 0.0)
            disc = torch.where(restart, torch.ones_like(disc), disc * gamma)
            autoreset = done

        actor_loss = -total / (h * E)
        self.actor_opt.zero_grad(set_to_none=True)
        if batched:
            self._backward_batched(actor_loss, leaves, obs_buf, noise_buf)
        else:
            loss = actor_loss + (cfg.preact_reg * preact_sq / h if cfg.preact_reg else 0.0)
            loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.actor_params, cfg.grad_clip)
        if torch.isfinite(grad_norm):
            self.actor_opt.step()
        env.detach()  # free the window's graph held by the env's state

        targets = self.td_lambda(rew_buf, next_v, cut_buf)
        s_fit, y_fit = obs_buf[valid_buf], targets[valid_buf]
        critic_loss = self.fit_critic(s_fit, y_fit, norm)
        soft_update(self.critic_target_params, self.critic_params, 1.0 - cfg.target_alpha)
        if cfg.obs_norm:
            self.obs_rms.update(obs_buf)
        self.windows += 1
        self.env_steps += h * E
        valid_n = valid_buf.sum().clamp_min(1)
        stats = {
            "actor_loss": float(actor_loss.detach()),
            "grad_norm": float(grad_norm),
            "reward": float((rew_buf * valid_buf).sum() / valid_n) / cfg.reward_scale,
            "value": float(y_fit.mean()) if len(y_fit) else math.nan,
            "env_steps": h * E,
            "actor_lr": lr_a,
            "critic_lr": lr_c,
        }
        if critic_loss is not None:  # no fit, no loss: left out rather than NaN in the logs
            stats["critic_loss"] = critic_loss
        if u_abs:  # the saturation monitor (as TD3's): median |u|, saturated past ~3
            stats["preact_abs"] = float(torch.stack(u_abs).median())
        if finished:
            rets = torch.cat(finished)
            stats |= {"episodes": len(rets), "return": float(rets.mean())}
        else:
            stats |= {"episodes": 0}
        return stats

    def stagger(self, env) -> None:
        """Desynchronise the envs: env k's running episode is cut to a random length L_k ∈ [1, T]
        and turned into "hold still" (goal = p_0 = the current end-effector position, clock at
        T − L_k), so that the real episodes that follow start at E different times. Without it
        every env sits at the same phase t/T of the same-length episode forever, each window holds
        16 of the 200 phases only, and the critic (fitted on one window) and the actor chase the
        phase band of the moment (method §9). Works through the twin's ``state_dict`` /
        ``load_state_dict``; an env without them (or without a time limit) is left alone."""
        if not (hasattr(env, "state_dict") and hasattr(env, "load_state_dict")):
            return
        d = env.state_dict()
        T = getattr(getattr(env, "cfg", None), "episode_steps", None)
        keys = {"t", "p", "goal", "p0", "needs_reset"}
        if not isinstance(T, int) or not keys <= set(d) or bool(d["needs_reset"].any()):
            return
        E = d["t"].shape[0]
        length = 1 + torch.randint(0, T, (E,), generator=self.gen, device=self.device).cpu()
        d["t"] = (T - length).to(d["t"].dtype)
        d["goal"], d["p0"] = d["p"].clone(), d["p"].clone()
        if "path" in d:  # a curved reference (envs.trajectory): hold still on the current position too
            d["path"] = d["p"][:, None, :].expand_as(d["path"]).clone()
        env.load_state_dict(d)

    # --- the critic ---------------------------------------------------------------------------------
    @torch.no_grad()
    def td_lambda(self, r: torch.Tensor, v_next: torch.Tensor, cut: torch.Tensor) -> torch.Tensor:
        """G_i = r_i + γ [(1 − λ) V'(s_{i+1}) + λ G_{i+1}], and G_i = r_i + γ V'(s_{i+1}) where the
        segment ends (episode end or window end); (h, E) → (h, E)."""
        gamma, lam = self.cfg.gamma, self.cfg.lam
        G = torch.zeros_like(r)
        nxt = torch.zeros_like(r[0])
        for i in reversed(range(r.shape[0])):
            blend = torch.where(cut[i], v_next[i], (1 - lam) * v_next[i] + lam * nxt)
            G[i] = r[i] + gamma * blend
            nxt = G[i]
        return G

    def fit_critic(self, s: torch.Tensor, y: torch.Tensor, norm) -> float | None:
        """``critic_iterations`` passes of minibatch MSE regression; the last pass's mean loss, None
        when nothing was fitted (no passes, or no valid transition in the window)."""
        cfg, n = self.cfg, len(y)
        if n == 0 or cfg.critic_iterations == 0:
            return None
        bs = max(1, math.ceil(n / cfg.critic_batches))
        last = math.nan
        for _ in range(cfg.critic_iterations):
            perm = torch.randperm(n, generator=self.gen, device=self.device)
            losses = []
            for k in range(0, n, bs):
                j = perm[k : k + bs]
                loss = ((self.value(self.critic, s[j], norm) - y[j]) ** 2).mean()
                self.critic_opt.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.critic_params, cfg.grad_clip)
                self.critic_opt.step()
                losses.append(loss.detach())
            last = float(torch.stack(losses).mean())
        return last

    def _set_lr(self, progress: float | None = None) -> tuple[float, float]:
        """Linear decay from the configured rates to ``lr_final``: at ``progress`` of the run, else
        over ``lr_decay_windows`` learn calls."""
        cfg = self.cfg
        if progress is not None:
            if not (isinstance(progress, int | float) and 0 <= progress <= 1):
                raise ValueError(f"progress must be a number in [0, 1], got {progress!r}")
            frac = float(progress)
        else:
            frac = min(self.windows / cfg.lr_decay_windows, 1.0) if cfg.lr_decay_windows else 0.0
        lrs = []
        for opt, lr0 in ((self.actor_opt, cfg.actor_lr), (self.critic_opt, cfg.critic_lr)):
            lr = lr0 + (cfg.lr_final - lr0) * frac
            for g in opt.param_groups:
                g["lr"] = lr
            lrs.append(lr)
        return lrs[0], lrs[1]

    # --- checkpoints ----------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "obs_rms": self.obs_rms.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "gen": self.gen.get_state(),
            "windows": self.windows,
            "env_steps": self.env_steps,
            "ep_return": None if self.ep_return is None else self.ep_return.detach().cpu().clone(),
        }

    def load_state_dict(self, d: dict) -> None:
        """Continue from :meth:`state_dict`'s output; checked whole before anything is loaded."""
        self.check_state_dict(d)
        for k in NETWORKS:
            getattr(self, k).load_state_dict(d[k])
        self.actor_opt.load_state_dict(d["actor_opt"])
        self.critic_opt.load_state_dict(d["critic_opt"])
        self.gen.set_state(d["gen"])
        self.windows, self.env_steps = d["windows"], d["env_steps"]
        er = d["ep_return"]
        self.ep_return = None if er is None else er.to(self.device, torch.float32).clone()

    def load_critic(self, d: dict) -> None:
        """Take the value critic, its target and the observation statistics of another agent's
        :meth:`state_dict` (a fine-tune's start); the actor, optimisers and counters stay."""
        if not isinstance(d, dict) or any(k not in d for k in CRITIC_PARTS):
            raise ValueError(f"agent state has no {', '.join(CRITIC_PARTS)}")
        for k in CRITIC_PARTS:
            _check_tensors(d[k], getattr(self, k).state_dict(), f"agent.{k}")
        for k in CRITIC_PARTS:
            getattr(self, k).load_state_dict(d[k])

    def check_state_dict(self, d) -> None:
        """ValueError naming the first entry of ``d`` (untrusted, from a checkpoint) this agent cannot use."""
        if not isinstance(d, dict):
            raise ValueError(f"agent state is a {type(d).__name__}, not a mapping")
        missing = [k for k in (*NETWORKS, *OPTIMISERS, "gen", "windows", "env_steps", "ep_return") if k not in d]
        if missing:
            raise ValueError(f"agent state has no {', '.join(missing)}")
        for k in NETWORKS:
            _check_tensors(d[k], getattr(self, k).state_dict(), f"agent.{k}")
        for k, params in zip(OPTIMISERS, (self.actor_params, self.critic_params)):
            _check_adam(d[k], getattr(self, k).state_dict(), params, f"agent.{k}")
        g = d["gen"]
        if not isinstance(g, torch.Tensor) or g.dtype != torch.uint8 or g.shape != self.gen.get_state().shape:
            raise ValueError("agent.gen is not a torch generator state of this device")
        for k in ("windows", "env_steps"):
            if type(d[k]) is not int or d[k] < 0:
                raise ValueError(f"agent.{k} must be a count, got {d[k]!r}")
        er = d["ep_return"]
        if er is not None and not (isinstance(er, torch.Tensor) and er.ndim == 1 and er.is_floating_point()):
            raise ValueError("agent.ep_return must be None or a 1-d float tensor")
        if isinstance(er, torch.Tensor) and not bool(torch.isfinite(er).all()):
            raise ValueError("agent.ep_return holds NaN or inf")


def _scale_grad(x: torch.Tensor, c: float) -> torch.Tensor:
    """``x`` in the forward pass; its gradient times ``c`` in the backward pass."""
    if c == 1.0:
        return x
    if c == 0.0:
        return x.detach()
    return c * x + (1.0 - c) * x.detach()


def _adam(params: list[torch.Tensor], lr: float, betas: tuple[float, float]) -> torch.optim.Adam:
    try:
        return torch.optim.Adam(params, lr=lr, betas=betas, fused=True)  # one kernel for all parameters
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, betas=betas, foreach=True)


NETWORKS = ("actor", "critic", "critic_target", "obs_rms")
CRITIC_PARTS = NETWORKS[1:]
OPTIMISERS = ("actor_opt", "critic_opt")
