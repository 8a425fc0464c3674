"""Several arms in one vector env, seen through the robot-agnostic observation of
``structprior.universal`` (method §11): the kinematic twins of K robots (E_k envs each) stepped
together (:class:`MultiRobotTwinEnv`), or their PyBullet envs stepped round-robin
(:class:`MultiRobotPyBulletEnv`).

``MultiRobotTwinEnv(specs, num_envs, task, device)`` splits ``num_envs`` as evenly as it can over
the robots (env e belongs to robot ``robot_index[e]``). Observations are (E, D_u) torch tensors,
actions normalised (E, M) in [−1, 1]: each robot takes the first N_k columns of its rows, times
its a_max. Everything else is the twin's (next-step autoreset, differentiable in the actions,
checkpoint at any step): ``obs()``, ``needs_reset``, ``detach()`` and ``state_dict()``, whose
t, p, goal, p0 and needs_reset are the robots' concatenated (what SHAC's episode staggering edits),
the rest kept per robot.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

import robots
from envs import inputs as I
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.task import TaskConfig
from envs.vector import PyBulletVectorEnv
from structprior.prior import StructuralPrior
from structprior.torch_kinematics import TorchArm
from structprior.universal import MAX_JOINTS, RobotTable, universal_layout

SHARED = ("t", "p", "goal", "p0", "needs_reset")  # per-env state concatenated over the robots


def split(num_envs: int, k: int) -> list[int]:
    if num_envs < k:
        raise I.StructPriorError(f"--num-envs {num_envs} is fewer than the {k} robots; give at least one env each")
    return [num_envs // k + (i < num_envs % k) for i in range(k)]


class _MultiRobotEnv:
    """What both multi-robot vector envs share: ``sizes`` envs per robot in row blocks ``bounds``, the
    robot-agnostic spaces, an all-or-nothing restore and close. A subclass builds ``self.envs`` (one
    vector env per robot, ``sizes`` long) and then calls :meth:`_share`."""

    def _share(self, specs: list[robots.RobotSpec], num_envs: int) -> None:
        self.names = [s.name for s in specs]
        self.num_envs, self.cfg = num_envs, self.envs[0].cfg
        self.bounds = np.cumsum([0, *self.sizes])
        self.layout = universal_layout()
        self.a_max, self.n = 1.0, MAX_JOINTS
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (MAX_JOINTS,), dtype=np.float32)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (self.layout.dim,), dtype=np.float32)

    def _rows(self, k: int) -> slice:
        return slice(int(self.bounds[k]), int(self.bounds[k + 1]))

    def _load_parts(self, parts: list[dict]) -> None:
        """Each robot's env loads its part; when one refuses, every robot goes back to where it was."""
        backups = [env.state_dict() for env in self.envs]
        try:
            for env, part in zip(self.envs, parts):
                env.load_state_dict(part)
        except I.StructPriorError:
            for env, b in zip(self.envs, backups):
                env.load_state_dict(b)
            raise

    def close(self) -> None:
        for env in self.envs:
            env.close()


class MultiRobotTwinEnv(_MultiRobotEnv):
    checkpoint_anytime = True
    torch_native = True

    def __init__(self, specs: list[robots.RobotSpec], priors: list[StructuralPrior], num_envs: int,
                 config: TaskConfig | None = None, device: str = "cpu"):  # fmt: skip
        self.sizes = split(num_envs, len(specs))
        self.envs = [KinematicTrackingVectorEnv(s, e, device, config) for s, e in zip(specs, self.sizes)]
        self._share(specs, num_envs)
        self.tables = [RobotTable(p, env.layout, env.a_max, env.arm) for p, env in zip(priors, self.envs)]
        self.device = self.envs[0].device
        self.robot_index = torch.repeat_interleave(torch.arange(len(specs)), torch.tensor(self.sizes))

    def _universal(self, parts: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat([tab.encode(o) for tab, o in zip(self.tables, parts)])

    def obs(self) -> torch.Tensor:
        return self._universal([env.obs() for env in self.envs])

    @property
    def needs_reset(self) -> torch.Tensor:
        return torch.cat([env.needs_reset for env in self.envs])

    def detach(self) -> None:
        for env in self.envs:
            env.detach()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        outs = [env.reset(seed=None if seed is None else seed + 7919 * k, options=options)
                for k, env in enumerate(self.envs)]  # fmt: skip
        info = {key: torch.cat([o[1][key] for o in outs]) for key in outs[0][1]}
        return self._universal([o[0] for o in outs]), info

    def step(self, actions):
        a = I.torch_actions(actions, (self.num_envs, MAX_JOINTS), self.device, torch.float32, 1.0)
        outs = [env.step(tab.decode(a[self._rows(k)])) for k, (env, tab) in enumerate(zip(self.envs, self.tables))]
        obs = self._universal([o[0] for o in outs])
        r, term, trunc = (torch.cat([o[i] for o in outs]) for i in (1, 2, 3))
        info = {key: torch.cat([o[4][key] for o in outs]) for key in outs[0][4]}
        return obs, r, term, trunc, info

    def _shared(self) -> tuple[str, ...]:
        """SHARED, and ``path`` when the task follows sampled trajectories (every robot's (E_k, T+1, 3))."""
        return SHARED + (("path",) if getattr(self.envs[0], "path", None) is not None else ())

    def state_dict(self) -> dict:
        subs, shared = [env.state_dict() for env in self.envs], self._shared()
        out = {k: torch.cat([d[k] for d in subs]) for k in shared}
        return out | {"robots": [{k: v for k, v in d.items() if k not in shared} for d in subs]}

    def load_state_dict(self, d: dict) -> None:
        """Continue from :meth:`state_dict`'s output; each robot's twin checks its part first."""
        if not isinstance(d, dict) or not isinstance(d.get("robots"), list) or len(d["robots"]) != len(self.envs):
            raise I.StructPriorError(f"saved env state is not a {len(self.envs)}-robot env's state_dict()")
        shared = self._shared()
        missing = [k for k in shared if not isinstance(d.get(k), torch.Tensor) or d[k].shape[:1] != (self.num_envs,)]
        if missing:
            raise I.StructPriorError(f"saved env state {missing[0]} is missing or not {self.num_envs} envs long")
        self._load_parts([{k: d[k][self._rows(i)] for k in shared} | dict(sub) for i, sub in enumerate(d["robots"])])


class MultiRobotPyBulletEnv(_MultiRobotEnv):
    """K robots' PyBullet envs in one vector env, for TD3 on real dynamics (``train --robot a,b,c
    --actor ugt --sim pybullet``).

    ``MultiRobotPyBulletEnv(specs, priors, num_envs, task)`` splits ``num_envs`` over the robots as
    :class:`MultiRobotTwinEnv` does (robot k owns rows ``bounds[k]:bounds[k+1]``); each vector step
    steps robot 0's E_0 PyBullet envs, then robot 1's, … in turn (round-robin, all in this process),
    so every batch of transitions holds every robot. Observations come back as (E, D_u) float32
    numpy arrays of the robot-agnostic layout, actions go in as (E, M) in [−1, 1]; each robot takes
    the first N_k columns of its rows, times its a_max. Next-step autoreset, like
    :class:`~envs.vector.PyBulletVectorEnv`, whose checkpoint rule it keeps (``checkpoint_anytime``
    is False: saved when every sub-env's episode has just ended, as the random states of the next
    resets). ``info`` holds the keys every robot's envs report, concatenated over the robots.
    """

    checkpoint_anytime = False
    torch_native = False

    def __init__(self, specs: list[robots.RobotSpec], priors: list[StructuralPrior], num_envs: int,
                 config: TaskConfig | None = None):  # fmt: skip
        self.sizes = split(num_envs, len(specs))
        if self.sizes[0] > I.MAX_PYBULLET_ENVS:
            raise I.StructPriorError(
                f"--num-envs {num_envs} gives {self.sizes[0]} PyBullet envs per arm, more than {I.MAX_PYBULLET_ENVS}; "
                f"give at most {I.MAX_PYBULLET_ENVS * len(specs)}"
            )
        self.envs: list[PyBulletVectorEnv] = []
        try:
            for spec, e in zip(specs, self.sizes):
                self.envs.append(PyBulletVectorEnv(spec, e, config))
            self.tables = [RobotTable(p, env.layout, env.a_max, TorchArm(s.urdf, s.base, s.ee))
                           for p, env, s in zip(priors, self.envs, specs)]  # fmt: skip
        except BaseException:
            self.close()  # the robots already connected to PyBullet
            raise
        self._share(specs, num_envs)
        self.robot_index = np.repeat(np.arange(len(specs)), self.sizes)

    def _universal(self, parts: list[np.ndarray]) -> np.ndarray:
        with torch.no_grad():
            out = [tab.encode(torch.as_tensor(o, dtype=torch.float32)) for tab, o in zip(self.tables, parts)]
        return torch.cat(out).numpy()

    @staticmethod
    def _infos(infos: list[dict]) -> dict:
        common = set(infos[0]).intersection(*infos[1:])
        return {key: np.concatenate([np.asarray(i[key]) for i in infos]) for key in sorted(common)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        outs = [env.reset(seed=None if seed is None else seed + 7919 * k, options=options)
                for k, env in enumerate(self.envs)]  # fmt: skip
        return self._universal([o[0] for o in outs]), self._infos([o[1] for o in outs])

    def step(self, actions):
        a = actions
        if type(a) is not np.ndarray or a.dtype.kind != "f":
            a = I.real_array(actions, "actions")
        if a.shape != (self.num_envs, MAX_JOINTS):
            raise I.shape_error(
                "actions", (self.num_envs, MAX_JOINTS), a.shape, "one row of M normalised actions per env"
            )
        outs = []
        for k, (env, tab) in enumerate(zip(self.envs, self.tables)):
            joint_v = tab.decode(torch.as_tensor(a[self._rows(k)], dtype=torch.float64)).numpy()
            outs.append(env.step(joint_v))
        obs = self._universal([o[0] for o in outs])
        r, term, trunc = (np.concatenate([o[i] for o in outs]) for i in (1, 2, 3))
        return obs, r, term, trunc, self._infos([o[4] for o in outs])

    def state_dict(self) -> dict:
        return {"robots": [env.state_dict() for env in self.envs]}

    def load_state_dict(self, d: dict) -> None:
        """Continue from :meth:`state_dict`'s output; every robot's part is checked before any changes."""
        parts = d.get("robots") if isinstance(d, dict) else None
        if not isinstance(parts, list) or len(parts) != len(self.envs):
            raise I.StructPriorError(f"saved env state is not a {len(self.envs)}-robot PyBullet env's state_dict()")
        self._load_parts(parts)
