"""The GT actor (or any actor of method §4) as a Stable-Baselines3 policy, for TD3 and SAC.

    import gymnasium as gym
    import envs  # registers structprior/Tracking-v0
    from stable_baselines3 import TD3
    from agents.sb3 import GTPolicy, gt_policy_kwargs

    env = gym.make("structprior/Tracking-v0", task="tracking")
    model = TD3(GTPolicy, env, policy_kwargs=gt_policy_kwargs(env))
    model.learn(20_000); model.save("gt_td3")
    action, _ = TD3.load("gt_td3").predict(obs, deterministic=True)

What SB3 gets: the actor is this project's (the prior, node weights and attention biases of the
env's robot), built with a_max = 1 so that it outputs a ∈ [−1, 1]^N, which SB3 rescales to the
action space (±a_max) as it does for its own policies. The critics stay SB3's MLPs (this
project's TD3 uses an MLP critic too, method §5). For SAC the GT's pre-activation u is the
Gaussian's mean before SAC's tanh squash, and its log-std is a learned vector independent of the
state (SB3's own SAC actor predicts it from the state; the GT's head has one output per joint).
Both policies save and load with SB3's ``save``/``load`` (the prior travels in the policy kwargs).

Why here and not in ``structprior``: the actors are agents'; ``structprior`` depends on no other
folder of the project (tests/test_layers.py).
"""

from __future__ import annotations

import torch
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN, SACPolicy
from stable_baselines3.td3.policies import TD3Policy
from torch import nn

from agents.actors import ACTORS, make_actor
from agents.config import NetConfig
from structprior.chain import extract_chain
from structprior.errors import StructPriorError
from structprior.layout import ObsLayout
from structprior.prior import StructuralPrior, build_prior


def gt_policy_kwargs(env, actor: str = "gt", net: NetConfig | None = None, preset: str = "urdf") -> dict:
    """``policy_kwargs`` for :class:`GTPolicy` / :class:`GTSACPolicy` on a structprior env (or its
    wrapper): the prior of its robot (as ``train`` builds it), its observation layout, the actor."""
    base = getattr(env, "unwrapped", env)
    spec, layout = getattr(base, "spec_robot", None), getattr(base, "layout", None)
    if spec is None or not isinstance(layout, ObsLayout):
        raise StructPriorError("gt_policy_kwargs needs a structprior env (gym.make('structprior/Tracking-v0', …))")
    chain = extract_chain(spec.urdf, ee=spec.ee, base=spec.base, q=spec.home)
    prior = build_prior(chain, preset, spec.velocity_bound, spec.workspace_scale)
    return {"prior": prior, "layout": layout, "actor": actor, "net": net or NetConfig()}


def _check(observation_space, action_space, prior: StructuralPrior, layout: ObsLayout, actor: str) -> None:
    if not isinstance(prior, StructuralPrior) or not isinstance(layout, ObsLayout):
        raise StructPriorError("the GT policies need policy_kwargs=gt_policy_kwargs(env) (a prior and a layout)")
    if actor not in ACTORS:
        raise StructPriorError(f"actor '{actor}' is not one of {', '.join(ACTORS)} (ugt is not offered for SB3)")
    if observation_space.shape != (layout.dim,) or action_space.shape != (prior.n,):
        raise StructPriorError(
            f"the env's spaces {observation_space.shape} → {action_space.shape} do not fit the prior's robot "
            f"({layout.dim} observations → {prior.n} joints); build the kwargs from this env"
        )


class _GTActor(BasePolicy):
    """SB3's TD3 actor interface around one of our actors: ``forward(obs) → a ∈ [−1, 1]^N``."""

    def __init__(self, observation_space, action_space, prior, layout, actor="gt", net=None):
        super().__init__(observation_space, action_space, squash_output=True)
        _check(observation_space, action_space, prior, layout, actor)
        self.prior, self.layout, self.kind, self.net = prior, layout, actor, net or NetConfig()
        self.mu = make_actor(actor, prior, self.net, 1.0, layout)

    def _get_constructor_parameters(self) -> dict:
        return super()._get_constructor_parameters() | {
            "prior": self.prior, "layout": self.layout, "actor": self.kind, "net": self.net}  # fmt: skip

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mu(obs.float())

    def _predict(self, observation, deterministic: bool = False) -> torch.Tensor:
        return self(observation)  # TD3's actor is deterministic


class _GTSACActor(_GTActor):
    """SB3's SAC actor interface: a squashed Gaussian with mean u (the actor's pre-activation)."""

    def __init__(self, observation_space, action_space, prior, layout, actor="gt", net=None, log_std_init=-1.0):
        super().__init__(observation_space, action_space, prior, layout, actor, net)
        self.log_std_init = float(log_std_init)
        self.log_std = nn.Parameter(torch.full((prior.n,), self.log_std_init))
        self.action_dist = SquashedDiagGaussianDistribution(prior.n)

    def _get_constructor_parameters(self) -> dict:
        return super()._get_constructor_parameters() | {"log_std_init": self.log_std_init}

    def get_action_dist_params(self, obs: torch.Tensor):
        mean = self.mu.preact(obs.float())
        return mean, torch.clamp(self.log_std, LOG_STD_MIN, LOG_STD_MAX).expand_as(mean), {}

    def forward(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        mean, log_std, _ = self.get_action_dist_params(obs)
        return self.action_dist.actions_from_params(mean, log_std, deterministic=deterministic)

    def action_log_prob(self, obs: torch.Tensor):
        mean, log_std, _ = self.get_action_dist_params(obs)
        return self.action_dist.log_prob_from_params(mean, log_std)

    def _predict(self, observation, deterministic: bool = False) -> torch.Tensor:
        return self(observation, deterministic)

    def reset_noise(self, batch_size: int = 1) -> None:
        raise StructPriorError("the GT SAC policy has no gSDE; drop use_sde")


class _GTMixin:
    """``prior``, ``layout``, ``actor``, ``net`` (``gt_policy_kwargs``) kept for ``make_actor`` and save/load."""

    actor_class: type

    def _gt_init(self, prior, layout, actor, net, extra=None):
        self.gt_kwargs = {"prior": prior, "layout": layout, "actor": actor, "net": net or NetConfig()} | (extra or {})

    def make_actor(self, features_extractor=None):
        return self.actor_class(self.observation_space, self.action_space, **self.gt_kwargs).to(self.device)

    def _get_constructor_parameters(self) -> dict:
        return super()._get_constructor_parameters() | self.gt_kwargs


class GTPolicy(_GTMixin, TD3Policy):
    """TD3 policy whose actor (and target actor) is ours, critics SB3's MLP (``net_arch`` sizes them)."""

    actor_class = _GTActor

    def __init__(self, observation_space, action_space, lr_schedule, prior=None, layout=None, actor="gt",
                 net=None, **kwargs):  # fmt: skip
        self._gt_init(prior, layout, actor, net)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)


class GTSACPolicy(_GTMixin, SACPolicy):
    """SAC policy whose actor is ours (a squashed Gaussian around the GT's output), critics SB3's MLP."""

    actor_class = _GTSACActor

    def __init__(self, observation_space, action_space, lr_schedule, prior=None, layout=None, actor="gt",
                 net=None, log_std_init: float = -1.0, **kwargs):  # fmt: skip
        if kwargs.get("use_sde"):
            raise StructPriorError("the GT SAC policy has no gSDE; drop use_sde")
        self._gt_init(prior, layout, actor, net, {"log_std_init": log_std_init})
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)
