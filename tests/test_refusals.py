"""Fast direct tests of refusals and limits that were reached only through full training runs (issue 32):
a checkpoint whose digest does not match, one holding NaN, of another robot or actor, of an unknown
version, or not a checkpoint at all; the structural check of a resumed state; the twin's joint limits."""

from __future__ import annotations

import pytest
import torch

from agents.checkpoint import SCHEMA, check_like, digest, load_checkpoint, non_finite, save_checkpoint
from envs.kinematic_env import KinematicTrackingVectorEnv
from structprior.errors import StructPriorError


def payload(**extra) -> dict:
    return {"config": {"robot": "iiwa", "actor": "gt"}, "w": torch.linspace(-1, 1, 6).reshape(2, 3), "k": 3} | extra


def test_a_checkpoint_edited_after_saving_is_refused_by_its_digest(tmp_path):
    p = tmp_path / "checkpoint.pt"
    save_checkpoint(p, payload())
    ck = torch.load(p, weights_only=True)
    ck["w"][0, 0] = 0.5  # a plausible value: only the digest can tell
    torch.save(ck, p)
    with pytest.raises(StructPriorError, match="do not match their sha256 digest"):
        load_checkpoint(p)
    ck["digest"] = {"sha256": digest(ck)}  # re-signed, it loads
    torch.save(ck, p)
    assert float(load_checkpoint(tmp_path)["w"][0, 0]) == 0.5


def test_a_version_3_checkpoint_without_a_digest_is_refused_and_version_2_is_read(tmp_path):
    p = tmp_path / "checkpoint.pt"
    ck = payload() | {"schema": SCHEMA, "version": 3}
    torch.save(ck, p)
    with pytest.raises(StructPriorError, match="has no digest"):
        load_checkpoint(p)
    torch.save(ck | {"version": 2}, p)  # before digests: content checks only
    assert load_checkpoint(p)["k"] == 3
    torch.save(ck | {"version": 4}, p)
    with pytest.raises(StructPriorError, match="schema version 4"):
        load_checkpoint(p)
    torch.save({"schema": "other", "version": 3}, p)
    with pytest.raises(StructPriorError, match="not a structprior checkpoint"):
        load_checkpoint(p)


def test_a_checkpoint_holding_nan_is_refused_naming_the_tensor(tmp_path):
    save_checkpoint(tmp_path / "checkpoint.pt", payload(agent={"actor": {"b": torch.tensor([0.0, float("nan")])}}))
    with pytest.raises(StructPriorError, match=r"NaN or infinite values \(agent\.actor\.b\)"):
        load_checkpoint(tmp_path)


def test_robot_actor_and_config_checks(tmp_path):
    save_checkpoint(tmp_path / "checkpoint.pt", payload())
    assert load_checkpoint(tmp_path, robot="iiwa", actor="gt")["k"] == 3
    with pytest.raises(StructPriorError, match="robot 'iiwa', not 'panda'"):
        load_checkpoint(tmp_path, robot="panda")
    with pytest.raises(StructPriorError, match="actor 'gt', not 'mlp'"):
        load_checkpoint(tmp_path, actor="mlp")
    save_checkpoint(tmp_path / "checkpoint.pt", payload(config={"robot": "iiwa", "actor": 3}))
    with pytest.raises(StructPriorError, match="no valid run config"):
        load_checkpoint(tmp_path)


def test_files_that_are_not_checkpoints(tmp_path):
    p = tmp_path / "checkpoint.pt"
    p.write_bytes(b"")
    with pytest.raises(StructPriorError, match="is empty"):
        load_checkpoint(p)
    p.write_bytes(b"hello, not a zip")
    with pytest.raises(StructPriorError, match="not a PyTorch file"):
        load_checkpoint(p)
    torch.save({"obj": Exception("runs code")}, p)  # an object, not plain data
    with pytest.raises(StructPriorError, match="was refused"):
        load_checkpoint(p)
    with pytest.raises(StructPriorError, match="no checkpoint at"):
        load_checkpoint(tmp_path / "missing")
    (tmp_path / "d" / "checkpoint.pt").mkdir(parents=True)
    with pytest.raises(StructPriorError, match="is a directory"):
        load_checkpoint(tmp_path / "d")


def test_digest_sees_dtype_shape_and_container_kind():
    base = {"w": torch.zeros(2, 3)}
    assert digest(base) != digest({"w": torch.zeros(3, 2)})  # same bytes, another shape
    assert digest(base) != digest({"w": torch.zeros(2, 3, dtype=torch.float64)})
    assert digest({"l": [1, 2]}) != digest({"l": (1, 2)})
    assert digest({"a": None}) != digest({"a": "None"})
    assert digest(base | {"digest": "ignored"}) == digest(base)  # the digest entry itself is left out
    with pytest.raises(StructPriorError, match="not plain data"):
        digest({"x": object()})


def test_non_finite_paths_and_check_like():
    assert non_finite([torch.zeros(1), {"q": torch.tensor([float("-inf")])}]) == "1.q"
    assert non_finite(torch.tensor([1.0, float("nan")])) == "the checkpoint"
    assert non_finite({"i": torch.tensor([2**31])}) is None  # integer tensors are never NaN
    ref = {"w": torch.zeros(2), "n": 1.0, "l": [1, "a"]}
    check_like({"w": torch.ones(2), "n": 3, "l": [5, "b"]}, ref, "ck")  # an int where a float was saved is fine
    for bad, word in (({"w": torch.ones(3), "n": 1.0, "l": [1, "a"]}, r"ck\.w is a torch.float32 tensor of shape"),
                      ({"w": torch.ones(2), "n": "x", "l": [1, "a"]}, r"ck\.n should be a float"),
                      ({"w": torch.ones(2), "n": 1.0, "l": [1]}, r"ck\.l should be a list of 2"),
                      ({"w": torch.ones(2), "n": 1.0}, "other entries than this run's"),
                      ({"w": [0.0, 0.0], "n": 1.0, "l": [1, "a"]}, r"ck\.w should be a tensor")):  # fmt: skip
        with pytest.raises(StructPriorError, match=word):
            check_like(bad, ref, "ck")


def test_the_twin_stops_every_joint_at_its_limit():
    """Full speed into the limits: q lands on the limit exactly, q̇ is what the joint really moved."""
    env = KinematicTrackingVectorEnv("iiwa", 2, dtype=torch.float64)
    env.reset(seed=0)
    dt = env.cfg.control_dt
    a = torch.stack([torch.full((7,), env.a_max), torch.full((7,), -env.a_max)]).double()
    bound = torch.stack([env.upper, env.lower])
    hit = torch.zeros(2, 7, dtype=torch.bool)
    for _ in range(200):
        q_prev = env.q.clone()
        env.step(a * 10)  # beyond ±a_max: clipped to ±a_max first
        assert bool(((env.q >= env.lower) & (env.q <= env.upper)).all())
        torch.testing.assert_close(env.qd, (env.q - q_prev) / dt)
        assert float((env.q - q_prev).abs().max()) <= env.a_max * dt + 1e-12
        hit |= env.q == bound
        if bool(env.needs_reset.any()):
            break
    assert bool(hit.all()), "every joint of both envs reached its limit"


# --- an agent state from a checkpoint (agents/td3.py check_state_dict) --------------------------------
def td3_agent():
    from agents import TD3, TD3Config, TwinCritic

    torch.manual_seed(0)
    agent = TD3(torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.Tanh()), TwinCritic(3, 2, 8), 1.0, TD3Config())
    batch = (torch.randn(8, 3), torch.rand(8, 2), torch.rand(8), torch.randn(8, 3), torch.zeros(8))
    agent.update(batch)
    agent.update(batch)  # the second updates the actor too (policy delay 2): both Adams have moments now
    return agent


def _bad_td3_states(good: dict):
    import copy

    def edit(fn):
        d = copy.deepcopy(good)
        fn(d)
        return d

    yield [1, 2], "is a list, not a mapping"
    yield {k: v for k, v in good.items() if k != "critic_target"}, "has no critic_target"
    yield edit(lambda d: d["actor"].pop("0.bias")), "agent.actor holds other weights"
    yield edit(lambda d: d["actor"].__setitem__("0.weight", torch.zeros(2, 4))), r"agent.actor.0.weight is \(2, 4\)"
    yield edit(lambda d: d["actor"].__setitem__("0.weight", torch.zeros(2, 3, dtype=torch.float64))), "float32"
    yield edit(lambda d: d["critic"].__setitem__("weights.0", [0.0])), "agent.critic.weights.0 is list"
    yield edit(lambda d: d.__setitem__("actor_opt", {"state": {}})), "agent.actor_opt is not an optimiser state"
    yield edit(lambda d: d["actor_opt"]["param_groups"].append({})), "has 2 parameter groups"
    yield edit(lambda d: d["actor_opt"]["param_groups"][0].pop("lr")), "a parameter group of another optimiser"
    yield edit(lambda d: d["actor_opt"]["param_groups"][0].__setitem__("params", [0])), "another optimiser"
    yield edit(lambda d: d["actor_opt"]["param_groups"][0].__setitem__("lr", 0.0)), "hyper-parameter lr is 0.0"
    yield edit(lambda d: d["actor_opt"]["param_groups"][0].__setitem__("lr", -1e-3)), "hyper-parameter lr"
    yield edit(lambda d: d["actor_opt"]["param_groups"][0].__setitem__("betas", (0.9,))), "hyper-parameter betas"
    yield edit(lambda d: d["actor_opt"]["param_groups"][0].__setitem__("eps", float("nan"))), "hyper-parameter eps"
    yield edit(lambda d: d["actor_opt"]["param_groups"][0].__setitem__("eps", 1)), "expected a float"
    yield edit(lambda d: d["actor_opt"]["state"].__setitem__(2, d["actor_opt"]["state"][0])), "parameter 2, which"
    yield edit(lambda d: d["actor_opt"]["state"].__setitem__("0", {})), "parameter '0', which"
    yield edit(lambda d: d["critic_opt"]["state"][0].pop("exp_avg")), "is not Adam's"
    yield edit(lambda d: d["critic_opt"]["state"][1].__setitem__("exp_avg", torch.zeros(1))), "exp_avg of parameter 1"
    yield edit(lambda d: d["critic_opt"]["state"][0].__setitem__("exp_avg_sq", 0.0)), "exp_avg_sq of parameter 0 is"
    yield edit(lambda d: d["critic_opt"]["state"][0].__setitem__("step", torch.tensor(-1.0))), "is not a count"
    yield edit(lambda d: d["critic_opt"]["state"][0].__setitem__("step", torch.zeros(2))), "is not a count"
    yield edit(lambda d: d.__setitem__("critic_updates", -1)), "critic_updates must be a count"
    yield edit(lambda d: d.__setitem__("critic_updates", 1.0)), "critic_updates must be a count"


def test_td3_refuses_each_bad_agent_state_before_loading_anything():
    agent = td3_agent()
    good = agent.state_dict()
    before = [p.detach().clone() for p in agent.actor.parameters()]
    n = 0
    for bad, says in _bad_td3_states(good):
        with pytest.raises(ValueError, match=says):
            agent.load_state_dict(bad)
        n += 1
    assert n == 24 and all(torch.equal(a, b) for a, b in zip(before, agent.actor.parameters()))
    other = td3_agent()
    other.critic_updates = 0
    other.load_state_dict(good)  # a good state loads whole
    assert other.critic_updates == agent.critic_updates == 2
    assert all(torch.equal(a, b) for a, b in zip(other.critic_target.parameters(), agent.critic_target.parameters()))


def test_td3_update_reports_both_losses_follows_its_generator_and_counts_critic_updates():
    import copy

    from agents import TD3, TD3Config, TwinCritic

    torch.manual_seed(0)
    agent = TD3(
        torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.Tanh()),
        TwinCritic(3, 2, 8),
        1.0,
        TD3Config(policy_delay=1, preact_reg=0.5),
    )  # fmt: skip  (λ_u with an actor that has no u: unused)
    batch = (torch.randn(8, 3), torch.rand(8, 2), torch.rand(8), torch.randn(8, 3), torch.zeros(8))
    twin = copy.deepcopy(agent)
    torch.manual_seed(1)
    out = agent.update(batch, torch.Generator().manual_seed(7))
    torch.manual_seed(2)  # the global generator differs; the update draws from the one it is given
    twin.update(batch, torch.Generator().manual_seed(7))
    assert {"critic_loss", "q1", "actor_loss"} <= set(out) and "preact_abs" not in out
    assert all(torch.equal(a, b) for a, b in zip(agent.critic.parameters(), twin.critic.parameters()))
    for _ in range(2):
        agent.update(batch)
    assert agent.critic_updates == 3


def test_digest_hashes_keys_values_and_mixed_key_types():
    assert digest({"a": 1}) != digest({"b": 1}) and digest({"x": 1}) != digest({"x": 2})
    assert digest({1: "a", "b": 2}) == digest({"b": 2, 1: "a"})  # keys of two types sort by repr
    for bad, where in (({"x": [1, object()]}, r"checkpoint\.x\[1\]"), ({"x": {"y": object()}}, r"checkpoint\.x\.y"),
                       ({object(): 1}, "checkpoint holds")):  # fmt: skip
        with pytest.raises(StructPriorError, match=f"checkpoint field {where}.* a object, not plain data"):
            digest(bad)


def test_check_like_messages_name_the_entry_and_the_difference():
    ref = {"w": torch.zeros(2), "m": {"a": 1}, "l": [1, "a"], "s": "x"}
    good = {"w": torch.ones(2), "m": {"a": 2}, "l": [3, "b"], "s": "y"}
    for bad, says in (
        (good | {"w": [1.0, 2.0]}, r"^ck\.w should be a tensor, is a list$"),
        (good | {"m": [1]}, r"^ck\.m should be a mapping, is a list$"),
        (good | {"l": [3, 4]}, r"^ck\.l\[1\] should be a str, is 4$"),
    ):
        with pytest.raises(StructPriorError, match=says):
            check_like(bad, ref, "ck")
    extra = good | {f"k{i}": 0 for i in range(6)}
    with pytest.raises(StructPriorError) as err:
        check_like(extra, ref, "ck")
    assert str(err.value) == "ck has other entries than this run's (k0, k1, k2, k3, k4)"  # the first five, sorted
    with pytest.raises(StructPriorError) as err:
        check_like({"w": torch.ones(2), "n": "q" * 100}, {"w": torch.ones(2), "n": 1.0}, "ck")
    assert str(err.value) == "ck.n should be a float, is '" + "q" * 58 + "…"  # the value shown in 60 characters


def test_refusal_messages_of_unreadable_files(tmp_path):
    p = tmp_path / "checkpoint.pt"
    torch.save({"obj": Exception("runs code")}, p)
    with pytest.raises(StructPriorError, match="it asks to import exceptions.Exception; structprior checkpoints hold "
                                               "only tensors and numbers"):  # fmt: skip
        load_checkpoint(p)
    p.write_bytes(b"PK\x03\x04" + b"\x00" * 64)  # a zip header and nothing readable after it
    with pytest.raises(StructPriorError, match=r"is damaged, not a readable checkpoint \(.+\)"):
        load_checkpoint(p)
    import os

    fifo = tmp_path / "fifo.pt"
    os.mkfifo(fifo)
    with pytest.raises(StructPriorError, match="is not a regular file; give a run directory"):
        load_checkpoint(fifo)


def test_td3_state_checks_at_their_boundaries():
    """A count of 0 and an Adam step of 0 are valid; betas holding NaN are not; messages name what differs."""
    agent = td3_agent()
    good = agent.state_dict()
    agent.load_state_dict(good | {"critic_updates": 0})
    assert agent.critic_updates == 0
    zero = {**good, "critic_opt": {**good["critic_opt"], "state": {
        i: {**st, "step": torch.tensor(0.0)} for i, st in good["critic_opt"]["state"].items()}}}  # fmt: skip
    agent.load_state_dict(zero)
    nan_betas = {**good, "actor_opt": {**good["actor_opt"], "param_groups": [
        {**good["actor_opt"]["param_groups"][0], "betas": (0.9, float("nan"))}]}}  # fmt: skip
    with pytest.raises(ValueError, match="hyper-parameter betas is"):
        agent.load_state_dict(nan_betas)
    with pytest.raises(ValueError, match="^agent state has no actor_target, critic_target$"):
        agent.load_state_dict({k: v for k, v in good.items() if k not in ("actor_target", "critic_target")})
    for moment, says in ((0.0, "is float"), (torch.zeros(1), r"is \(1,\)")):
        bad = {**good, "critic_opt": {**good["critic_opt"], "state": {
            **good["critic_opt"]["state"], 0: {**good["critic_opt"]["state"][0], "exp_avg": moment}}}}  # fmt: skip
        with pytest.raises(ValueError, match=f"exp_avg of parameter 0 {says}; the parameter is"):
            agent.load_state_dict(bad)


def test_td3_targets_are_frozen_and_warm_up_actions_follow_their_generator():
    agent = td3_agent()
    assert not any(p.requires_grad for net in (agent.actor_target, agent.critic_target) for p in net.parameters())
    torch.manual_seed(1)
    a = agent.random_actions(5, 2, torch.Generator().manual_seed(3))
    torch.manual_seed(2)
    assert a.shape == (5, 2) and torch.equal(a, agent.random_actions(5, 2, torch.Generator().manual_seed(3)))


def test_td3_optimisers_take_the_configured_learning_rates():
    from agents import TD3, TD3Config, TwinCritic

    cfg = TD3Config(actor_lr=3e-4, critic_lr=7e-4)
    agent = TD3(torch.nn.Linear(3, 2), TwinCritic(3, 2, 8), 1.0, cfg)
    assert agent.actor_opt.param_groups[0]["lr"] == 3e-4 and agent.critic_opt.param_groups[0]["lr"] == 7e-4
