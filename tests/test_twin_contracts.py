"""The kinematic twin's small contracts, pinned: Gymnasium spaces, a float64 twin's dtypes, the
seed → target stream, the initial-noise option, reset/step info, non-root bases, and the wording
of its refusals (issue 32: these were the surviving mutants of envs/kinematic_env.py)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
import torch

import robots
from envs.kinematic_env import KinematicTrackingVectorEnv
from structprior import extract_chain


@pytest.fixture  # per test, not per module: mutation testing credits a constructor to the test that builds it
def twin64():
    return KinematicTrackingVectorEnv("iiwa", num_envs=5, dtype=torch.float64)


def refusal(fn, *args, **kw) -> str:
    with pytest.raises(ValueError) as e:
        fn(*args, **kw)
    return str(e.value)


def test_defaults():
    p = inspect.signature(KinematicTrackingVectorEnv).parameters
    assert (p["robot"].default, p["num_envs"].default, p["compile"].default) == ("iiwa", 64, False)
    env = KinematicTrackingVectorEnv()
    assert (env.spec_robot.name, env.num_envs, env.dtype) == ("iiwa", 64, torch.float32)
    assert env._transition == env._transition_eager and env.ready is False  # eager unless compile=True


def test_gymnasium_spaces(twin64):
    env = twin64
    obs_space, act_space = env.single_observation_space, env.single_action_space
    assert obs_space.shape == (env.layout.dim,) and obs_space.dtype == np.float32
    assert np.all(obs_space.low == -np.inf) and np.all(obs_space.high == np.inf)
    assert act_space.shape == (7,) and act_space.dtype == np.float32
    np.testing.assert_array_equal(act_space.low, np.full(7, -1.5, np.float32))
    np.testing.assert_array_equal(act_space.high, np.full(7, 1.5, np.float32))
    assert env.observation_space.shape == (5, env.layout.dim) and env.action_space.shape == (5, 7)
    assert env.action_space.dtype == np.float32


def test_a_float64_twin_keeps_float64_state(twin64):
    env = twin64
    obs, info = env.reset(seed=1)
    for name in ("q", "qd", "p", "goal", "p0", "a_prev", "lower", "upper", "home", "box_low", "box_high"):
        assert getattr(env, name).dtype == torch.float64, name
    assert env.t.dtype == torch.long and env.needs_reset.dtype == torch.bool
    assert env.reference().dtype == torch.float64 and env.sample_targets(3).dtype == torch.float64
    obs, r, term, trunc, info = env.step(torch.zeros(5, 7, dtype=torch.float64))
    assert obs.dtype == torch.float32 and r.dtype == torch.float32 and env.q.dtype == torch.float64


def _first_targets(env, seed: int, state: bool = False):
    """The targets a reset with this torch seed draws: rounds of uniform in-limit joints, FK, the box
    and distance test, kept in draw order (envs.task.sample_targets)."""
    g, found, k = torch.Generator().manual_seed(seed), [], env.num_envs
    while sum(map(len, found)) < k:
        u = torch.rand(max(4 * (k - sum(map(len, found))), 256), env.n, generator=g, dtype=env.dtype)
        p = env.fk(env.lower + u * (env.upper - env.lower))
        near = (p - env.home_ee).norm(dim=-1) >= env.cfg.min_target_distance
        found.append(p[(p >= env.box_low).all(-1) & (p <= env.box_high).all(-1) & near])
    return (torch.cat(found)[:k], g.get_state()) if state else torch.cat(found)[:k]


def test_seed_picks_the_target_stream_and_large_seeds_fold(twin64):
    env = twin64
    for seed in (0, 200, 2**32 - 1):  # torch's stream of the seed itself
        env.reset(seed=seed)
        torch.testing.assert_close(env.goal, _first_targets(env, seed), rtol=0, atol=0)
    for seed in (2**32, 2**64 - 1, 2**64, 2**70):  # past 32 bits, which torch's CPU generator keeps: folded
        env.reset(seed=seed)
        folded = int(np.random.SeedSequence(seed).generate_state(1, np.uint32)[0])
        torch.testing.assert_close(env.goal, _first_targets(env, folded), rtol=0, atol=0)
    env.reset(seed=1)
    first = env.goal.clone()
    env.reset(seed=2**32 + 1)
    assert not torch.equal(env.goal, first)  # not torch's low-32-bit alias of seed 1
    fresh = KinematicTrackingVectorEnv("iiwa", num_envs=5, dtype=torch.float64)
    fresh.reset()  # a fresh twin's generator starts at seed 0
    torch.testing.assert_close(fresh.goal, _first_targets(fresh, 0), rtol=0, atol=0)


def test_target_rounds_draw_four_per_missing_target():
    """Each round draws max(4 × missing, 256) configurations: the generator ends where that rule says
    (the targets themselves come in draw order whatever the round sizes)."""
    env = KinematicTrackingVectorEnv("ur5", num_envs=300, dtype=torch.float64)
    env.reset(seed=6)
    goals, state = _first_targets(env, 6, state=True)
    assert torch.equal(env.goal, goals) and torch.equal(env.gen.get_state(), state)


def test_reset_starts_at_home_at_rest_and_reports_reference_and_distance(twin64):
    env = twin64
    env.reset(seed=3)
    env.step(torch.ones(5, 7, dtype=torch.float64))
    obs, info = env.reset(seed=3)
    assert torch.equal(env.q, env.home.expand(5, -1)) and torch.all(env.qd == 0) and torch.all(env.a_prev == 0)
    assert set(info) == {"p_ref", "distance"}
    torch.testing.assert_close(info["p_ref"], env.p0)
    assert info["distance"].shape == (5,)
    torch.testing.assert_close(info["distance"], (env.p - env.goal).norm(dim=-1))


def test_initial_noise_option_perturbs_each_env_independently():
    env = KinematicTrackingVectorEnv("iiwa", num_envs=64, dtype=torch.float64)
    env.reset(seed=4, options={"init_noise_std": 0.05})
    dq = env.q - env.home
    inner = (env.q > env.lower + 1e-9) & (env.q < env.upper - 1e-9)  # the clip to limits aside
    assert 0.04 < dq[inner].std().item() < 0.06 and abs(dq[inner].mean().item()) < 0.01
    assert not torch.equal(dq[0], dq[1])  # one draw per env, not one shared
    again = env.q.clone()
    env.reset(seed=4, options={"init_noise_std": 0.05})
    assert torch.equal(env.q, again)  # the noise comes from the env's seeded generator
    g = torch.Generator().manual_seed(4)  # the noise is the generator's first draw, before the targets
    want = (env.home + 0.05 * torch.randn(64, 7, generator=g, dtype=torch.float64)).clamp(env.lower, env.upper)
    assert torch.equal(env.q, want)
    env.reset(seed=4, options={"init_noise_std": 0.0})
    torch.testing.assert_close(env.goal, _first_targets(env, 4), rtol=0, atol=0)  # σ = 0 draws no noise
    assert torch.equal(env.q, env.home.expand(64, -1))


def test_autoreset_restarts_at_rest():
    env = KinematicTrackingVectorEnv("ur5", num_envs=2, episode_steps=2)
    env.reset(seed=0)
    a = torch.ones(2, 6)
    env.step(a), env.step(a)  # the episodes end (truncated)
    env.step(a)  # next-step autoreset
    assert torch.all(env.qd == 0) and torch.all(env.t == 0)


def test_step_info_names(twin64):
    env = twin64
    env.reset(seed=0)
    *_, info = env.step(torch.zeros(5, 7, dtype=torch.float64))
    assert set(info) == {"p_ref", "distance", "is_success"} and info["is_success"].dtype == torch.bool
    torch.testing.assert_close(info["distance"], (env.p - env.goal).norm(dim=-1))


def test_reference_takes_an_explicit_step(twin64):
    env = twin64
    env.reset(seed=0)
    t = torch.full((5,), 67)  # 67/200 is not a float32 number: the fraction is computed in the env's dtype
    assert torch.equal(env.reference(t), env.p0 + (torch.tensor(67.0, dtype=torch.float64) / 200) * (env.goal - env.p0))
    torch.testing.assert_close(env.reference(), env.p0)  # t = 0 after a reset


def test_a_non_root_base_is_the_chain_base():
    spec = robots.example_arm("tiago_arm")  # base torso_lift_link, not the URDF root
    env = KinematicTrackingVectorEnv(spec, num_envs=1, dtype=torch.float64)
    chain = extract_chain(spec.urdf, ee=spec.ee, base=spec.base, q=spec.home)
    assert env.n == chain.n == 7
    np.testing.assert_allclose(env.lower.numpy(), chain.lower)


def test_refusal_wording():
    assert refusal(KinematicTrackingVectorEnv, "ur5", 1, dtype=torch.int32) == (
        "dtype must be torch.float32 or torch.float64, got torch.int32"
    )
    assert refusal(KinematicTrackingVectorEnv, "ur5", 1, device="gpu9") == (
        "unknown device 'gpu9'; use e.g. 'cpu' or 'cuda'"
    )
    assert refusal(KinematicTrackingVectorEnv, "ur5", 0).startswith("num_envs must be between 1 and")
    env = KinematicTrackingVectorEnv("ur5", 2)
    assert refusal(env.step, torch.zeros(2, 6)) == "no episode is running: call reset() before step()"
    assert refusal(env.load_state_dict, [1]) == "saved env state must be a dict, got list"
    env.reset(seed=0)
    good = env.state_dict()
    assert refusal(env.load_state_dict, {"q": good["q"]}) == (
        "saved env state lacks qd, a_prev, p, goal, p0, t, needs_reset, gen; it is not a twin's state_dict()"
    )
    assert refusal(env.load_state_dict, good | {"q": torch.zeros(3, 6)}) == (
        "saved env state q has shape (3, 6), this env needs (2, 6) (2 envs of a 6-joint arm)"
    )
    assert refusal(env.load_state_dict, good | {"q": [0.0] * 12}) == (
        "saved env state q has shape list, this env needs (2, 6) (2 envs of a 6-joint arm)"
    )
    assert refusal(env.load_state_dict, good | {"gen": torch.zeros(3)}) == (
        "saved env state gen is not a torch generator state"
    )
    for t in (torch.tensor([2**62, 0]), torch.tensor([0, 7])):
        env.load_state_dict(good | {"t": t})  # the bound itself and ordinary steps are accepted
    for t in (torch.tensor([2**62 + 1, 0]), torch.tensor([-1, 0])):
        assert "state t holds values of the wrong type" in refusal(env.load_state_dict, good | {"t": t})
    env.load_state_dict(good | {"q": good["q"].double()})
    assert env.q.dtype == torch.float32  # a saved state takes the env's dtype
    assert refusal(env.reset, options={"noise": 1}) == (
        "unknown reset option 'noise'; known: init_noise_std: a number ≥ 0 (rad)"
    )
    env.close()
    assert refusal(env.reset) == "this env is closed; make a new KinematicTrackingVectorEnv"


def test_an_unreachable_box_names_the_robot():
    spec = robots.resolve("ur5", target_low=[5.0, 5.0, 5.0], target_high=[6.0, 6.0, 6.0])
    env = KinematicTrackingVectorEnv(spec, num_envs=1, max_target_tries=256)
    assert refusal(env.reset, seed=0).startswith("robot 'ur5': target box (5, 5, 5)–(6, 6, 6) is unreachable")
