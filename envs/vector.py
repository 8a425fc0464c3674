"""Vector envs for training: E PyBullet envs in lock-step, or the kinematic twin's E copies.

Both are Gymnasium ``VectorEnv``s with next-step autoreset, so one collection loop serves both.
Two additions the trainer needs for exact resume, the same on both:

- ``state_dict()`` / ``load_state_dict(d)``: what is needed to continue the episode stream.
- ``checkpoint_anytime``: the twin's state is a handful of tensors and can be saved mid-episode;
  a PyBullet world cannot, so a PyBullet vector env is saved only when every sub-env's episode
  has just ended, and its state is the random-number state its next resets draw from.
- ``torch_native``: the twin takes and returns torch tensors on its device; PyBullet numpy arrays.
"""

from __future__ import annotations

import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import robots
from envs import inputs as I
from envs.task import TaskConfig
from envs.tracking_env import TrackingEnv


class PyBulletVectorEnv(SyncVectorEnv):
    """E :class:`TrackingEnv`s stepped in series in this process (Gymnasium's ``SyncVectorEnv``)."""

    checkpoint_anytime = False
    torch_native = False

    def __init__(self, robot: str | robots.RobotSpec, num_envs: int = 1, config: TaskConfig | None = None):
        num_envs = I.check_count("num_envs", num_envs, I.MAX_PYBULLET_ENVS)
        super().__init__(
            [lambda: TrackingEnv(robot, config) for _ in range(num_envs)], autoreset_mode=AutoresetMode.NEXT_STEP
        )
        first = self.envs[0].unwrapped
        self.layout, self.a_max, self.n, self.cfg = first.layout, first.a_max, first.n, first.cfg

    def step(self, actions):
        """Check the (E, N) batch here, so a wrong shape is one clear error, not one from a sub-env."""
        a = actions
        if type(a) is not np.ndarray or a.dtype.kind != "f":
            a = I.real_array(actions, "actions")
        if a.shape != (self.num_envs, self.n):
            raise I.shape_error("actions", (self.num_envs, self.n), a.shape, "one row of joint velocities per env")
        return super().step(a)

    def state_dict(self) -> dict:
        return {"np_random": [e.unwrapped.np_random.bit_generator.state for e in self.envs]}

    def load_state_dict(self, d: dict) -> None:
        """Continue from :meth:`state_dict`'s output; checked before any sub-env changes."""
        states = d.get("np_random") if isinstance(d, dict) else None
        if not isinstance(states, list | tuple):
            raise I.StructPriorError("saved env state lacks np_random (a list of random states, one per env)")
        if len(states) != self.num_envs:
            raise I.StructPriorError(f"saved state holds {len(states)} envs, this vector env {self.num_envs}")
        rngs = []
        for state in states:
            rng = np.random.Generator(np.random.PCG64())
            try:
                rng.bit_generator.state = state
            except (TypeError, ValueError, KeyError):
                raise I.StructPriorError("saved env state np_random holds an entry that is not a PCG64 state") from None
            rngs.append(rng)
        for env, rng in zip(self.envs, rngs):
            env.unwrapped.np_random = rng


def make_vector_env(
    sim: str,
    robot: str | robots.RobotSpec,
    num_envs: int,
    config: TaskConfig | None = None,
    device: str = "cpu",
    compile: bool = False,
):
    """The training vector env of ``sim`` ("pybullet" or "kinematic"); ``num_envs`` is checked by
    each (an integer in [1, 256] for PyBullet, [1, 2²⁰] for the twin)."""
    if sim == "pybullet":
        return PyBulletVectorEnv(robot, num_envs, config)
    if sim == "kinematic":
        from envs.kinematic_env import KinematicTrackingVectorEnv

        return KinematicTrackingVectorEnv(robot, num_envs, device, config, compile=compile)
    raise I.StructPriorError(f"unknown sim {I.show(sim)}; known: pybullet, kinematic")
