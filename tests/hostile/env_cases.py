"""Hostile inputs to the environments (class 8): the PyBullet env, the kinematic twin, the vector
env and the task config. Bad input must end in one ValueError line that names the problem and the
fix; a "handled" case is a documented success whose result is checked here.

One PyBullet env and one twin per module, created on first use; every case starts by resetting
what it uses (or builds its own env when it closes it), so cases do not depend on their order.
"""

from __future__ import annotations

import atexit
import math
from pathlib import Path

import numpy as np
import torch

from hostile import Result, api, case

_CACHE: dict[str, object] = {}
_PROBLEMS: dict[str, str | None] = {}


@atexit.register
def _close_cached() -> None:  # before interpreter teardown, when PyBullet's __del__ would fail noisily
    for env in _CACHE.values():
        env.close()


def _pb(**overrides):
    """The module's PyBullet env (ur5, N = 6) for these task overrides, freshly reset with seed 0."""
    from envs import TrackingEnv

    key = "pb" + repr(sorted(overrides.items()))
    if key not in _CACHE:
        _CACHE[key] = TrackingEnv("ur5", **overrides)
    env = _CACHE[key]
    env.reset(seed=0)
    return env


def _twin():
    """The module's kinematic twin (ur5, E = 2), freshly reset with seed 0."""
    from envs.kinematic_env import KinematicTrackingVectorEnv

    if "twin" not in _CACHE:
        _CACHE["twin"] = KinematicTrackingVectorEnv("ur5", 2)
    env = _CACHE["twin"]
    env.reset(seed=0)
    return env


def handled(**limits):
    """Register a "handled" case whose attack returns (Result, problem or None)."""

    def register(attack):
        name = attack.__name__

        def run(tmp: Path) -> Result:
            r, problem = attack(tmp)
            _PROBLEMS[name] = problem
            return r

        run.__name__ = name
        return case(8, expect="handled", check=lambda tmp, r: _PROBLEMS.pop(name, None), **limits)(run)

    return register


def _step(value):
    return api(lambda: _pb().step(value))


# --- PyBullet env: actions ----------------------------------------------------------------------
@case(8)
def env_action_complex_array(tmp: Path) -> Result:
    return _step(np.full(6, 0.1 + 1j))


@case(8)
def env_action_complex_list(tmp: Path) -> Result:
    return _step([0.1j] * 6)


@case(8)
def env_action_strings(tmp: Path) -> Result:
    return _step(["0.1"] * 6)


@case(8)
def env_action_object_array(tmp: Path) -> Result:
    return _step(np.array([None] * 6, dtype=object))


@case(8)
def env_action_ragged_list(tmp: Path) -> Result:
    return _step([0.1, [0.2, 0.3], 0, 0, 0, 0])


@case(8)
def env_action_wrong_length(tmp: Path) -> Result:
    return _step([0.0] * 5)


@case(8)
def env_action_batch_of_one(tmp: Path) -> Result:
    return _step(np.zeros((1, 6)))


@case(8)
def env_action_none(tmp: Path) -> Result:
    return _step(None)


@case(8)
def env_action_bool_array(tmp: Path) -> Result:
    return _step(np.ones(6, dtype=bool))


@case(8)
def env_action_inf(tmp: Path) -> Result:
    return _step(np.array([0, 0, np.inf, 0, 0, 0]))


@handled()
def env_action_huge_finite_is_clipped(tmp: Path):
    """A finite 1e300 is clipped to a_max like any out-of-range action: same step as ±a_max."""
    got = {}
    r = api(lambda: got.setdefault("huge", _pb().step(np.array([1e300, -1e300, 0, 0, 0, 0]))))
    if r.code:
        return r, None
    env = _pb()
    want = env.step(np.array([env.a_max, -env.a_max, 0, 0, 0, 0]))
    same = np.array_equal(got["huge"][0], want[0]) and got["huge"][1] == want[1]
    return r, None if same else "a 1e300 action did not give the a_max step"


@handled()
def env_action_list_and_tensor(tmp: Path):
    """A list and a torch tensor (even one that requires grad) step like the numpy array."""
    a = [0.3, -0.2, 0.1, 0.0, 0.5, -0.4]
    outs = []

    def go():
        for x in (np.array(a), a, tuple(a), torch.tensor(a, requires_grad=True), np.array(a, dtype=np.float32)):
            outs.append(_pb().step(x)[0])

    r = api(go)
    if r.code:
        return r, None
    same = all(np.allclose(o, outs[0], atol=1e-6) for o in outs)
    return r, None if same else "a list / tensor action stepped differently from the array"


# --- PyBullet env: reset ------------------------------------------------------------------------
@case(8)
def env_reset_seed_negative(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=-1))


@case(8)
def env_reset_seed_float(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=1.5))


@case(8)
def env_reset_seed_string(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed="7"))


@handled()
def env_reset_seed_huge(tmp: Path):
    """reset(seed=2**70) is a valid (non-negative integer) seed: reproducible like any other."""
    goals = []
    r = api(lambda: goals.extend(_pb().reset(seed=2**70)[0][-3:] for _ in range(2)))
    if r.code:
        return r, None
    return r, None if np.array_equal(goals[0], goals[1]) else "the same huge seed gave two targets"


@case(8)
def env_reset_goal_nan(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=0, options={"goal": [0.3, np.nan, 0.3]}))


@case(8)
def env_reset_goal_wrong_shape(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=0, options={"goal": [0.3, 0.3]}))


@case(8)
def env_reset_goal_complex(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=0, options={"goal": np.array([0.3, 0.1, 0.3j])}))


@case(8)
def env_reset_goal_out_of_reach(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=0, options={"goal": [50.0, 0.0, 0.0]}))


@case(8)
def env_reset_unknown_option(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=0, options={"gaol": [0.3, 0.1, 0.3]}))


@case(8)
def env_reset_options_not_a_dict(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=0, options=[("goal", [0.3, 0.1, 0.3])]))


@case(8)
def env_reset_noise_nan(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=0, options={"init_noise_std": float("nan")}))


@case(8)
def env_reset_noise_negative(tmp: Path) -> Result:
    return api(lambda: _pb().reset(seed=0, options={"init_noise_std": -0.1}))


# --- PyBullet env: episode and lifecycle ----------------------------------------------------------
@case(8)
def env_step_after_truncation(tmp: Path) -> Result:
    def go():
        env = _pb(episode_steps=2)
        env.step(np.zeros(6))
        assert env.step(np.zeros(6))[3]  # truncated
        env.step(np.zeros(6))

    return api(go)


@case(8)
def env_step_after_termination(tmp: Path) -> Result:
    def go():
        env = _pb(terminate_on_success=True)
        goal = env.layout.get(env.reset(seed=0)[0], "p_ee").astype(float)
        env.reset(seed=0, options={"goal": goal})  # the start is the goal: success at once
        assert env.step(np.zeros(6))[2]  # terminated
        env.step(np.zeros(6))

    return api(go)


@case(8)
def env_step_before_reset(tmp: Path) -> Result:
    from envs import TrackingEnv

    env = TrackingEnv("ur5")
    try:
        return api(lambda: env.step(np.zeros(6)))
    finally:
        env.close()


@handled()
def env_close_twice(tmp: Path):
    from envs import TrackingEnv

    env = TrackingEnv("ur5")
    env.reset(seed=0)
    return api(lambda: (env.close(), env.close())), None


@case(8)
def env_step_after_close(tmp: Path) -> Result:
    from envs import TrackingEnv

    env = TrackingEnv("ur5")
    env.reset(seed=0)
    env.close()
    return api(lambda: env.step(np.zeros(6)))


@case(8)
def env_reset_after_close(tmp: Path) -> Result:
    from envs import TrackingEnv

    env = TrackingEnv("ur5")
    env.close()
    return api(lambda: env.reset(seed=0))


# --- task config --------------------------------------------------------------------------------
def _task(**fields) -> Result:
    from envs.task import TaskConfig

    return api(lambda: TaskConfig(**fields))


@case(8)
def env_task_physics_steps_negative(tmp: Path) -> Result:
    from envs import TrackingEnv

    return api(lambda: TrackingEnv("ur5", physics_steps=-5))


@case(8)
def env_task_time_step_nan(tmp: Path) -> Result:
    return _task(time_step=float("nan"))


@case(8)
def env_task_episode_steps_fraction(tmp: Path) -> Result:
    return _task(episode_steps=1.5)


@case(8)
def env_task_flag_as_text(tmp: Path) -> Result:
    return _task(terminate_on_success="false")  # a truthy string would turn the flag on


@case(8)
def env_task_weight_inf(tmp: Path) -> Result:
    return _task(w_goal=math.inf)


@case(8)
def env_task_threshold_zero(tmp: Path) -> Result:
    return _task(success_threshold=0.0)


@case(8)
def env_task_noise_text(tmp: Path) -> Result:
    return _task(init_noise_std="0.1")


@case(8)
def env_task_unknown_override(tmp: Path) -> Result:
    from envs import TrackingEnv

    return api(lambda: TrackingEnv("ur5", episode_stpes=100))


@case(8)
def env_task_from_config_json(tmp: Path) -> Result:
    """A run's config.json edited by hand: the task section is checked like a constructor call."""
    from envs.task import TaskConfig

    d = TaskConfig().to_dict() | {"physics_steps": "10"}
    return api(lambda: TaskConfig.from_dict(d))


# --- kinematic twin -----------------------------------------------------------------------------
@case(8)
def env_twin_seed_negative(tmp: Path) -> Result:
    return api(lambda: _twin().reset(seed=-1))


@case(8)
def env_twin_seed_float(tmp: Path) -> Result:
    return api(lambda: _twin().reset(seed=1.5))


@handled()
def env_twin_seed_huge(tmp: Path):
    goals = []
    r = api(lambda: goals.extend(_twin().reset(seed=2**70)[0][:, -3:].clone() for _ in range(2)))
    if r.code:
        return r, None
    return r, None if torch.equal(goals[0], goals[1]) else "the same huge seed gave two targets"


@handled()
def env_twin_action_huge_finite_is_clipped(tmp: Path):
    """A finite 1e300 (float64) is clipped to a_max like in PyBullet, not mistaken for inf."""
    got = {}
    big = np.zeros((2, 6))
    big[:, 0], big[:, 1] = 1e300, -1e300
    r = api(lambda: got.setdefault("huge", _twin().step(big)))
    if r.code:
        return r, None
    env = _twin()
    lim = np.zeros((2, 6))
    lim[:, 0], lim[:, 1] = env.a_max, -env.a_max
    want = env.step(lim)
    same = torch.equal(got["huge"][0], want[0]) and torch.equal(got["huge"][1], want[1])
    return r, None if same else "a 1e300 action did not give the a_max step"


@case(8)
def env_twin_action_nan(tmp: Path) -> Result:
    return api(lambda: _twin().step(torch.full((2, 6), float("nan"))))


@case(8)
def env_twin_action_complex(tmp: Path) -> Result:
    return api(lambda: _twin().step(torch.full((2, 6), 0.1 + 0.1j)))


@case(8)
def env_twin_action_strings(tmp: Path) -> Result:
    return api(lambda: _twin().step([["0.1"] * 6] * 2))


@case(8)
def env_twin_action_object_array(tmp: Path) -> Result:
    return api(lambda: _twin().step(np.array([[None] * 6] * 2, dtype=object)))


@case(8)
def env_twin_action_unbatched(tmp: Path) -> Result:
    return api(lambda: _twin().step(torch.zeros(6)))


@handled()
def env_twin_grad_step_then_reset(tmp: Path):
    """Actions that require grad: d(reward)/d(action) flows, and reset() works afterwards."""
    grads = []

    def go():
        from envs.kinematic_env import KinematicTrackingVectorEnv

        env = KinematicTrackingVectorEnv("ur5", 2)  # its own: the module's twin stays untouched
        env.reset(seed=0)
        a = torch.full((2, 6), 0.3, requires_grad=True)
        r = sum(env.step(a)[1].sum() for _ in range(3))
        r.backward()
        grads.append(a.grad)
        env.reset(seed=1)
        env.step(torch.zeros(2, 6))

    r = api(go)
    if r.code:
        return r, None
    g = grads[0]
    ok = g is not None and bool(torch.isfinite(g).all()) and float(g.abs().sum()) > 0
    return r, None if ok else f"d(reward)/d(action) is not finite and nonzero: {g}"


@case(8)
def env_twin_num_envs_zero(tmp: Path) -> Result:
    from envs.kinematic_env import KinematicTrackingVectorEnv

    return api(lambda: KinematicTrackingVectorEnv("ur5", 0))


@case(8)
def env_twin_num_envs_negative(tmp: Path) -> Result:
    from envs.kinematic_env import KinematicTrackingVectorEnv

    return api(lambda: KinematicTrackingVectorEnv("ur5", -3))


@case(8)
def env_twin_num_envs_huge(tmp: Path) -> Result:
    from envs.kinematic_env import KinematicTrackingVectorEnv

    return api(lambda: KinematicTrackingVectorEnv("ur5", 10**12))


@case(8)
def env_twin_num_envs_fraction(tmp: Path) -> Result:
    from envs.kinematic_env import KinematicTrackingVectorEnv

    return api(lambda: KinematicTrackingVectorEnv("ur5", 2.5))


@case(8)
def env_twin_step_before_reset(tmp: Path) -> Result:
    from envs.kinematic_env import KinematicTrackingVectorEnv

    return api(lambda: KinematicTrackingVectorEnv("ur5", 2).step(torch.zeros(2, 6)))


@case(8)
def env_twin_step_after_close(tmp: Path) -> Result:
    from envs.kinematic_env import KinematicTrackingVectorEnv

    env = KinematicTrackingVectorEnv("ur5", 2)
    env.reset(seed=0)
    env.close()
    return api(lambda: env.step(torch.zeros(2, 6)))


@case(8)
def env_twin_unknown_option(tmp: Path) -> Result:
    return api(lambda: _twin().reset(seed=0, options={"init_noise": 0.1}))


# --- PyBullet vector env ------------------------------------------------------------------------
@case(8)
def env_vector_num_envs_zero(tmp: Path) -> Result:
    from envs.vector import make_vector_env

    return api(lambda: make_vector_env("pybullet", "ur5", 0))


@case(8)
def env_vector_num_envs_negative(tmp: Path) -> Result:
    from envs.vector import make_vector_env

    return api(lambda: make_vector_env("pybullet", "ur5", -2))


@case(8, limit_s=20.0, isolate=True)
def env_vector_num_envs_huge(tmp: Path) -> Result:
    from envs.vector import make_vector_env

    return api(lambda: make_vector_env("pybullet", "ur5", 10**9))
