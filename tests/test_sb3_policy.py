"""The GT inside Stable-Baselines3 (issue 28, item 4): TD3 and SAC train, save, load and predict with our
actor and the env's prior; wrong kwargs are refused in one line."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import SAC, TD3

import envs  # noqa: F401  (registers structprior/Tracking-v0)
from agents.actors import GTActor
from agents.config import NetConfig
from agents.sb3 import GTPolicy, GTSACPolicy, gt_policy_kwargs
from structprior.errors import StructPriorError

SMALL = NetConfig(d_model=32, ff_dim=32, head_hidden=32, gnn_hidden=16)


@pytest.mark.parametrize("algo, policy", [(TD3, GTPolicy), (SAC, GTSACPolicy)])
def test_sb3_trains_saves_and_loads_the_gt_policy(tmp_path, algo, policy):
    torch.set_num_threads(1)
    env = gym.make("structprior/Tracking-v0", task="tracking")
    kwargs = gt_policy_kwargs(env, net=SMALL)
    model = algo(policy, env, policy_kwargs=kwargs, learning_starts=40, batch_size=16, seed=0, device="cpu")
    gt = model.policy.actor.mu
    assert isinstance(gt, GTActor) and np.allclose(gt.biases[0].P.numpy(), kwargs["prior"].P)  # the env's prior
    before = [p.detach().clone() for p in gt.parameters()]
    model.learn(120)
    assert any(not torch.equal(p, q) for p, q in zip(gt.parameters(), before))  # the GT itself was trained
    model.save(tmp_path / "m")
    loaded = algo.load(tmp_path / "m", device="cpu")
    obs, _ = env.reset(seed=3)
    a, _ = model.predict(obs, deterministic=True)
    b, _ = loaded.predict(obs, deterministic=True)
    assert a.shape == (7,) and np.array_equal(a, b) and np.all(np.abs(a) <= env.action_space.high)
    env.close()


def test_wrong_policy_kwargs_are_one_line():
    env = gym.make("structprior/Tracking-v0", task="tracking")
    other = gym.make("structprior/Tracking-v0", robot="ur5", task="tracking")
    with pytest.raises(StructPriorError, match="do not fit the prior's robot"):
        TD3(GTPolicy, env, policy_kwargs=gt_policy_kwargs(other, net=SMALL), device="cpu")
    with pytest.raises(StructPriorError, match="gt_policy_kwargs"):
        TD3(GTPolicy, env, device="cpu")
    with pytest.raises(StructPriorError, match="not one of"):
        TD3(GTPolicy, env, policy_kwargs=gt_policy_kwargs(env, actor="ugt"), device="cpu")
    with pytest.raises(StructPriorError, match="no gSDE"):
        SAC(GTSACPolicy, env, use_sde=True, policy_kwargs=gt_policy_kwargs(env, net=SMALL), device="cpu")
    env.close()
    other.close()
