"""Several arms in one vector env: the kinematic twins of K robots (E_k envs each) stepped together,
seen through the robot-agnostic observation of ``structprior.universal`` (method §11).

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
from structprior.prior import StructuralPrior
from structprior.universal import MAX_JOINTS, RobotTable, universal_layout

SHARED = ("t", "p", "goal", "p0", "needs_reset")  # per-env state concatenated over the robots


def split(num_envs: int, k: int) -> list[int]:
    if num_envs < k:
        raise I.StructPriorError(f"--num-envs {num_envs} is fewer than the {k} robots; give at least one env each")
    return [num_envs // k + (i < num_envs % k) for i in range(k)]


class MultiRobotTwinEnv:
    checkpoint_anytime = True
    torch_native = True

    def __init__(self, specs: list[robots.RobotSpec], priors: list[StructuralPrior], num_envs: int,
                 config: TaskConfig | None = None, device: str = "cpu"):  # fmt: skip
        self.sizes = split(num_envs, len(specs))
        self.envs = [KinematicTrackingVectorEnv(s, e, device, config) for s, e in zip(specs, self.sizes)]
        self.names = [s.name for s in specs]
        self.tables = [RobotTable(p, env.layout, env.a_max, env.arm) for p, env in zip(priors, self.envs)]
        self.num_envs, self.cfg, self.device = num_envs, self.envs[0].cfg, self.envs[0].device
        self.robot_index = torch.repeat_interleave(torch.arange(len(specs)), torch.tensor(self.sizes))
        self.bounds = np.cumsum([0, *self.sizes])
        self.layout = universal_layout()
        self.a_max, self.n = 1.0, MAX_JOINTS
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (MAX_JOINTS,), dtype=np.float32)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (self.layout.dim,), dtype=np.float32)

    def _rows(self, k: int) -> slice:
        return slice(int(self.bounds[k]), int(self.bounds[k + 1]))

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

    def state_dict(self) -> dict:
        subs = [env.state_dict() for env in self.envs]
        out = {k: torch.cat([d[k] for d in subs]) for k in SHARED}
        return out | {"robots": [{k: v for k, v in d.items() if k not in SHARED} for d in subs]}

    def load_state_dict(self, d: dict) -> None:
        """Continue from :meth:`state_dict`'s output; each robot's twin checks its part first."""
        if not isinstance(d, dict) or not isinstance(d.get("robots"), list) or len(d["robots"]) != len(self.envs):
            raise I.StructPriorError(f"saved env state is not a {len(self.envs)}-robot env's state_dict()")
        missing = [k for k in SHARED if not isinstance(d.get(k), torch.Tensor) or d[k].shape[:1] != (self.num_envs,)]
        if missing:
            raise I.StructPriorError(f"saved env state {missing[0]} is missing or not {self.num_envs} envs long")
        parts = [{k: d[k][self._rows(i)] for k in SHARED} | dict(sub) for i, sub in enumerate(d["robots"])]
        backups = [env.state_dict() for env in self.envs]
        try:
            for env, part in zip(self.envs, parts):
                env.load_state_dict(part)
        except I.StructPriorError:
            for env, b in zip(self.envs, backups):  # all or nothing
                env.load_state_dict(b)
            raise

    def close(self) -> None:
        for env in self.envs:
            env.close()
