"""Agents: the four actors of SPEC §4, twin critics, a tensor replay buffer and TD3 (SPEC §5)."""

from agents.actors import ACTORS, GNNActor, GTActor, MLPActor, TransformerActor, TwinCritic, make_actor
from agents.buffer import ReplayBuffer
from agents.config import NetConfig, RunConfig, TD3Config, preset
from agents.td3 import TD3

__all__ = [
    "ACTORS",
    "GNNActor",
    "GTActor",
    "MLPActor",
    "NetConfig",
    "ReplayBuffer",
    "RunConfig",
    "TD3",
    "TD3Config",
    "TransformerActor",
    "TwinCritic",
    "make_actor",
    "preset",
]
