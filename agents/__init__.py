"""Agents: the four actors (method §4), twin critics, a tensor replay buffer, TD3 (method §5), SHAC
(§9), the learners that drive them (``agents.learner``) under one training loop with callbacks
(``agents.loop``), the checkpoint format, and the policy wrapper that evaluates a trained actor.
Independent of ``envs``: actors are built from a prior and an observation layout, whatever env
declared it, and the loop takes any Gymnasium vector env."""

from agents.actors import (
    ACTORS,
    AGNOSTIC_ACTORS,
    GNNActor,
    GTActor,
    MLPActor,
    TransformerActor,
    TwinCritic,
    UniversalGTActor,
    make_actor,
)
from agents.buffer import ReplayBuffer
from agents.config import NetConfig, TD3Config
from agents.policy import ActorPolicy, UniversalPolicy
from agents.td3 import TD3

__all__ = [
    "ACTORS",
    "AGNOSTIC_ACTORS",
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
    "UniversalGTActor",
    "UniversalPolicy",
    "make_actor",
]
