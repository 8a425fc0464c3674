"""Agents: the four actors (method §4), twin critics, a tensor replay buffer, TD3 (method §5) and
the policy wrapper that evaluates a trained actor. Independent of ``envs``: actors are built from
a prior and an observation layout, whatever env declared it."""

from agents.actors import ACTORS, GNNActor, GTActor, MLPActor, TransformerActor, TwinCritic, make_actor
from agents.buffer import ReplayBuffer
from agents.config import NetConfig, TD3Config
from agents.policy import ActorPolicy
from agents.td3 import TD3

__all__ = [
    "ACTORS",
    "ActorPolicy",
    "GNNActor",
    "GTActor",
    "MLPActor",
    "NetConfig",
    "ReplayBuffer",
    "TD3",
    "TD3Config",
    "TransformerActor",
    "TwinCritic",
    "make_actor",
]
