"""Checks of what callers hand the environments: seeds, actions, reset options, env counts.

Both simulators call these, so one bad input gets the same one-line ``ValueError``
(:class:`~structprior.errors.StructPriorError`) from either, naming the problem and the fix:

- seed: ``None`` or an integer ≥ 0 of any size (Gymnasium's rule; bools, floats, strings refused).
- action: real numbers (ints and floats; lists, tuples, numpy arrays, torch tensors) of exactly the
  expected shape; NaN and ±inf refused; a finite value out of ±a_max is clipped to it. Strings,
  complex numbers, bools, ``None`` and ragged lists are refused.
- reset options: a dict with known keys only; ``goal`` three finite numbers, ``init_noise_std``
  a finite number ≥ 0.
- ``step()`` with no episode running (before the first ``reset()`` or after one ended):
  :class:`ResetNeededError`, which is both a ``ValueError`` and Gymnasium's ``ResetNeeded`` (what
  Gymnasium's ``OrderEnforcing`` wrapper raises for a step before reset).

Each check costs a few type tests on the hot path; conversions happen only for other inputs.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Mapping

import gymnasium as gym
import numpy as np
import torch

import robots
from structprior.errors import StructPriorError, printable

MAX_TWIN_ENVS = 2**20  # kinematic twin copies; beyond this the state and FK buffers run to gigabytes
MAX_PYBULLET_ENVS = 256  # PyBullet worlds stepped in series in one process (use the twin for more)


class ResetNeededError(StructPriorError, gym.error.ResetNeeded):
    """``step()`` with no episode running: call ``reset()`` first."""


class EnvClosedError(StructPriorError):
    """The env was closed: make a new one."""


def show(value, limit: int = 80) -> str:
    """A short, terminal-safe repr of a caller's value for a message."""
    return printable(repr(value), limit)


def is_real(v) -> bool:
    """A real number: int or float (Python or numpy), not a bool."""
    return isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)


def robot_spec(robot) -> robots.RobotSpec:
    """A robot argument: a registered name or a URDF path (``robots.resolve``), or a RobotSpec."""
    if isinstance(robot, robots.RobotSpec):
        return robot
    if isinstance(robot, str | os.PathLike):
        return robots.resolve(robot)
    raise StructPriorError(
        f"robot must be a registered name ({', '.join(robots.names())}), a URDF path or a RobotSpec, "
        f"got {type(robot).__name__}"
    )


def check_seed(seed) -> int | None:
    """``None`` or a Python/numpy integer ≥ 0 (any size), as an ``int``."""
    if seed is None:
        return None
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, int | np.integer):
        raise StructPriorError(f"seed must be None or an integer ≥ 0, got {show(seed)}")
    if seed < 0:
        raise StructPriorError(f"seed must be an integer ≥ 0, got {int(seed)}")
    return int(seed)


def check_count(name: str, value, most: int) -> int:
    """An integer in [1, most] (a number of envs)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise StructPriorError(f"{name} must be an integer between 1 and {most}, got {show(value)}")
    if not 1 <= value <= most:
        raise StructPriorError(f"{name} must be between 1 and {most}, got {int(value)}")
    return int(value)


def _kind(dtype) -> str:
    return {"b": "bools", "c": "complex numbers (pass .real)", "U": "text", "S": "bytes", "O": "Python objects"}.get(
        dtype.kind, f"dtype {dtype}"
    )


def real_array(x, what: str) -> np.ndarray:
    """``x`` (list, tuple, array, tensor, number) as a float64 numpy array, or a one-line error."""
    if isinstance(x, torch.Tensor):
        if x.is_complex() or x.dtype == torch.bool:
            raise StructPriorError(f"{what} must hold real numbers, got a {x.dtype} tensor")
        return x.detach().cpu().double().numpy()
    try:
        a = np.asarray(x)
    except (ValueError, TypeError):
        raise StructPriorError(
            f"{what} must be an array of real numbers, got a ragged or non-numeric {type(x).__name__}"
        ) from None
    if a.dtype.kind == "O" and a.size and all(is_real(v) for v in a.flat):
        try:
            a = a.astype(float)  # e.g. Python ints too big for int64
        except OverflowError:
            raise StructPriorError(f"{what} holds a number too large for a float") from None
    if a.dtype.kind not in "fiu":
        raise StructPriorError(f"{what} must hold real numbers, got {_kind(a.dtype)}: {show(x)}")
    return np.asarray(a, dtype=float)


def shape_error(what: str, want: tuple[int, ...], got: tuple[int, ...], per: str) -> StructPriorError:
    hint = ""
    if got == (1, *want):
        hint = "; a batch of one? pass action[0]"
    elif len(want) == 2 and got == want[1:]:
        hint = f"; the twin steps {want[0]} arms at once: pass a ({want[0]}, {want[1]}) batch"
    return StructPriorError(f"{what} must have shape {want} ({per}), got {got}{hint}")


def numpy_action(action, n: int) -> np.ndarray:
    """One arm's action as float64 (n,), finite (not yet clipped)."""
    a = action
    if type(a) is not np.ndarray or a.dtype.kind != "f":
        a = real_array(action, "action")
    if a.shape != (n,):
        raise shape_error("action", (n,), a.shape, "one joint velocity per joint, rad/s")
    if not np.isfinite(a).all():
        raise StructPriorError(f"action holds NaN or inf: {printable(str(a))}; pass finite joint velocities")
    return np.asarray(a, dtype=float)


def torch_actions(actions, shape: tuple[int, int], device: torch.device, dtype: torch.dtype, a_max: float):
    """E arms' actions as a (E, n) tensor of ``dtype`` on ``device``, finite; differentiable when
    ``actions`` requires grad. Values are clamped to ±a_max *before* a cast to a narrower dtype, so a
    finite 1e300 (float64) is clipped like in PyBullet instead of overflowing to inf."""
    a = actions
    if type(a) is not torch.Tensor or not a.is_floating_point():
        if isinstance(a, torch.Tensor) and a.dtype != torch.bool and not a.is_complex():
            a = a.double()  # an integer tensor
        else:
            a = torch.as_tensor(real_array(actions, "actions"))  # lists, arrays; bad input refused here
    if a.shape != shape:
        raise shape_error("actions", shape, tuple(a.shape), "one row of joint velocities per env")
    if not torch.isfinite(a).all():
        raise StructPriorError("actions hold NaN or inf; pass finite joint velocities")
    if a.dtype != dtype:
        a = a.clamp(-a_max, a_max).to(dtype)
    return a.to(device)


def check_options(options, known: Mapping[str, str]) -> dict:
    """Reset options: ``None`` or a dict whose keys are in ``known`` (key → what it holds)."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise StructPriorError(f"reset options must be a dict or None, got {type(options).__name__}")
    unknown = [k for k in options if k not in known]
    if unknown:
        listed = "; ".join(f"{k}: {v}" for k, v in known.items())
        raise StructPriorError(f"unknown reset option {show(unknown[0])}; known: {listed}")
    return dict(options)


def noise_std(value) -> float:
    """``init_noise_std``: a finite number ≥ 0 (rad)."""
    if not (is_real(value) and math.isfinite(value) and value >= 0):
        raise StructPriorError(f"init_noise_std must be a finite number ≥ 0 (rad), got {show(value)}")
    return float(value)


def goal_point(value) -> np.ndarray:
    """``goal``: three finite numbers (m, base frame)."""
    g = real_array(value, "goal")
    if g.shape != (3,) or not np.isfinite(g).all():
        raise StructPriorError(f"goal must be three finite numbers (x, y, z in m, base frame), got {show(value)}")
    return g
