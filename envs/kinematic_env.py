"""A batched kinematic twin of the tracking task: E copies at once in torch, on CPU or CUDA.

Each control step integrates q ← clip(q + a·Δt, limits) with Δt = 10/240 s (the PyBullet env's
control period) and computes the end-effector with pytorch-kinematics' forward kinematics. The
reference, reward, targets, observation (``env.layout``; q̇ = the realised velocity) and episode
end are ``envs.task``'s — the same functions the PyBullet env calls.
There are no dynamics: no gravity, inertia or motor force limits (hence a gap to PyBullet, which
``tests/test_kinematic_env.py`` measures and bounds).

The API is Gymnasium's ``VectorEnv`` with next-step autoreset: an env whose episode ended is
reset by the following ``step``, which returns its first observation with reward 0 and both flags
false. It is registered: ``gym.make_vec("structprior/Tracking-v0", num_envs=E,
vectorization_mode="vector_entry_point", robot=…)``. Observations, rewards and flags are torch
tensors on the env's device; actions may be tensors or arrays. The whole state is a dict of
tensors (:meth:`state_dict`), so training can checkpoint mid-episode and resume exactly.

Inputs follow the PyBullet env's rules (``envs.inputs``): actions (E, N) of real numbers, NaN/inf
refused, finite values beyond ±a_max clipped (a float64 1e300 included: it is clamped before the
cast to the env's dtype); seeds None or integers ≥ 0 (one ≥ 2³² is folded to 32 bits by numpy's
``SeedSequence``: torch's CPU generator keeps 32); ``num_envs`` an integer in [1, 2²⁰]; reset ``options`` only ``init_noise_std``.
``step()`` before the first ``reset()`` (or ``load_state_dict``) or after ``close()`` is refused.

Autograd: ``step`` is differentiable w.r.t. actions that require grad (reward, observation and the
next state depend on them through the integration and FK), across steps, so a differentiable
trainer (SHAC) can backpropagate a horizon's return to its actions. ``reset()`` and the autoreset of
ended envs write new episodes out of place, so they work while the state is part of a graph;
``detach()`` cuts the graph (call it at each horizon's start). Actions that need no grad cost
nothing extra.

``compile=True`` runs the per-step transition (integration, FK, reward) through ``torch.compile``
(one graph per E; ~10 s to build). It gives the same numbers (tested); on the 2-core CPU it fuses
the elementwise work around pytorch-kinematics' 4×4 products and took E = 1024 from 200k to 309k
env steps/s (``benchmarks/bench_sim.py`` prints both).
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv

import robots
from envs import inputs as I
from envs import task as T
from envs.trajectory import PathSource, plain_line
from envs.task import TaskConfig
from structprior.chain import extract_chain
from structprior.errors import StructPriorError
from structprior.torch_kinematics import TorchArm


class KinematicTrackingVectorEnv(VectorEnv):
    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}
    checkpoint_anytime = True  # the whole state is tensors (state_dict): save mid-episode
    torch_native = True  # actions, observations, rewards and flags are torch tensors on self.device

    def __init__(
        self,
        robot: str | robots.RobotSpec = "iiwa",
        num_envs: int = 64,
        device: str | torch.device = "cpu",
        config: TaskConfig | None = None,
        dtype: torch.dtype = torch.float32,
        compile: bool = False,
        task: str | None = None,
        **overrides,
    ):
        self.num_envs = I.check_count("num_envs", num_envs, I.MAX_TWIN_ENVS)
        if dtype not in (torch.float32, torch.float64):
            raise StructPriorError(f"dtype must be torch.float32 or torch.float64, got {I.show(dtype)}")
        try:
            self.device = torch.device(device)
        except (RuntimeError, TypeError):
            raise StructPriorError(f"unknown device {I.show(device)}; use e.g. 'cpu' or 'cuda'") from None
        self.dtype = dtype
        self.spec_robot = I.robot_spec(robot)
        s = self.spec_robot
        self.cfg = T.configure(config, overrides, task)
        chain = extract_chain(s.urdf, ee=s.ee, base=s.base, q=s.home)
        self.n = chain.n
        self.arm = TorchArm(s.urdf, s.base, s.ee, self.device, dtype)
        if self.arm.names != list(chain.names):
            raise ValueError(f"pytorch-kinematics joint order differs from the chain's for {s.name}")
        t = dict(device=self.device, dtype=dtype)
        self.lower, self.upper = torch.tensor(chain.lower, **t), torch.tensor(chain.upper, **t)
        self.home = torch.tensor(s.home, **t)
        self.box_low, self.box_high = torch.tensor(s.target_low, **t), torch.tensor(s.target_high, **t)
        self.home_ee = self.fk(self.home[None])[0]
        self.a_max = float(s.velocity_bound)
        self.paths, self.path = None, None  # the line p_0 → goal; else a PathSource and (E, T+1, 3) paths
        if not plain_line(self.cfg):
            from envs.tracking_env import _reach, first_joint
            from structprior.kinematics import PinocchioArm

            self.paths = PathSource(self.cfg, PinocchioArm(str(s.urdf), chain), chain.lower, chain.upper, self.a_max,
                                    _reach(chain), first_joint(s, chain), np.asarray(s.home, dtype=float))  # fmt: skip
            self.cfg = replace(self.cfg, **self.paths.horizon())
            self.home = torch.tensor(self.paths.start, **t)
        self.single_action_space = gym.spaces.Box(-self.a_max, self.a_max, (self.n,), dtype=np.float32)
        self.layout = T.observation_layout(self.cfg, self.n)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (self.layout.dim,), dtype=np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        E = self.num_envs
        self.q, self.qd = torch.zeros(E, self.n, **t), torch.zeros(E, self.n, **t)
        self.p, self.goal, self.p0 = torch.zeros(E, 3, **t), torch.zeros(E, 3, **t), torch.zeros(E, 3, **t)
        self.t = torch.zeros(E, dtype=torch.long, device=self.device)
        self.a_prev = torch.zeros(E, self.n, **t)
        self.needs_reset = torch.zeros(E, dtype=torch.bool, device=self.device)
        if self.paths is not None:
            self.path = torch.zeros(E, self.cfg.reference_horizon + 1, 3, **t)
        self.ready = False  # an episode is running: reset() or load_state_dict() happened
        self.gen = torch.Generator(device=self.device)
        self.gen.manual_seed(0)
        self._transition = (
            torch.compile(self._transition_eager, fullgraph=True, dynamic=False) if compile else self._transition_eager
        )

    # --- kinematics ---------------------------------------------------------------------------
    def fk(self, q: torch.Tensor) -> torch.Tensor:
        """End-effector positions (B, 3) in the URDF root frame: pytorch-kinematics' batched FK (all
        frames, then ours) is in the base frame; ``base_pose`` moves it to the root's."""
        return self.arm.fk(q)

    def sample_targets(self, k: int) -> torch.Tensor:
        """k reachable targets (``envs.task.sample_targets`` with batched torch FK)."""

        def draw(m):
            u = torch.rand(m, self.n, generator=self.gen, device=self.device, dtype=self.dtype)
            return self.lower + u * (self.upper - self.lower)

        try:
            return T.sample_targets(self.cfg, k, draw, self.fk, self.box_low, self.box_high, self.home_ee)
        except ValueError as exc:
            raise ValueError(f"robot '{self.spec_robot.name}': {exc}") from None

    # --- Gymnasium VectorEnv API --------------------------------------------------------------
    def _reset_idx(self, idx: torch.Tensor, sigma: float) -> None:
        k = len(idx)
        if k == 0:
            return
        q0 = self.home.expand(k, -1).clone()
        if sigma > 0:
            q0 += sigma * torch.randn(k, self.n, generator=self.gen, device=self.device, dtype=self.dtype)
        q0 = torch.maximum(torch.minimum(q0, self.upper), self.lower)
        goal, p = self.sample_targets(k), self.fk(q0)
        if any(getattr(self, key).requires_grad for key in _GRAPH_KEYS):
            # the state is part of an autograd graph: write the new episodes into copies, not in place
            for key in _GRAPH_KEYS:
                setattr(self, key, getattr(self, key).clone())
        if self.paths is not None:
            goal = self._sample_paths(idx, p, q0)
        self.q[idx] = q0
        self.qd[idx] = 0.0
        self.goal[idx] = goal
        self.p[idx] = p
        self.p0[idx] = p
        self.t[idx] = 0
        self.a_prev[idx] = 0.0
        self.needs_reset[idx] = False

    def _sample_paths(self, idx: torch.Tensor, p: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
        """Each reset env's followable path (envs.trajectory, numpy, seeded from this env's generator);
        its goal is the path's end."""
        self.path = self.path.clone() if self.path.requires_grad else self.path
        goals = []
        for j, i in enumerate(idx.tolist()):
            seed = int(torch.randint(0, 2**62, (1,), generator=self.gen, device=self.device))
            rng = np.random.default_rng(seed)
            path = self.paths.sample(rng, p[j].detach().cpu().double().numpy(), q0[j].detach().cpu().double().numpy(),
                                     lambda m: self.sample_targets(m).cpu().double().numpy())  # fmt: skip
            self.path[i] = torch.as_tensor(path, device=self.device, dtype=self.dtype)
            goals.append(self.path[i, -1])
        return torch.stack(goals)

    def obs(self) -> torch.Tensor:
        return T.observe(self.cfg, T.Snapshot(self.q, self.qd, self.p, self.goal, self.p0, self.t, self.a_prev,
                                              self.path))  # fmt: skip

    def _check_open(self) -> None:
        if self.closed:
            raise I.EnvClosedError("this env is closed; make a new KinematicTrackingVectorEnv")

    def detach(self) -> None:
        """Cut the autograd graph: the state keeps its values but no longer depends on past actions."""
        for key in _GRAPH_KEYS:
            setattr(self, key, getattr(self, key).detach().clone())

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._check_open()
        seed = I.check_seed(seed)
        options = I.check_options(options, {"init_noise_std": "a number ≥ 0 (rad)"})
        sigma = I.noise_std(options.get("init_noise_std", self.cfg.init_noise_std))
        if seed is not None:
            # torch's CPU generator (mt19937) keeps only a seed's low 32 bits, so seeds s and s + 2³² would
            # share one stream: fold every seed past 32 bits through numpy's SeedSequence instead
            if seed >= 2**32:
                seed = int(np.random.SeedSequence(seed).generate_state(1, np.uint32)[0])
            self.gen.manual_seed(seed)
        self.detach()  # a new episode for every env: no gradient reaches back into the last ones
        self._reset_idx(torch.arange(self.num_envs, device=self.device), sigma)
        self.ready = True
        info = {"p_ref": self.reference(), "distance": (self.p - self.goal).norm(dim=-1)}
        return self.obs(), info | ({} if self.path is None else {"path": self.path.clone()})

    def reference(self, t: torch.Tensor | None = None) -> torch.Tensor:
        t = self.t if t is None else t
        if self.path is not None:
            return T.path_point(self.path, t)
        return T.reference_point(self.p0, self.goal, t.to(self.dtype)[:, None], self.cfg.reference_horizon)

    def _transition_eager(self, q: torch.Tensor, a: torch.Tensor, t: torch.Tensor, a_prev: torch.Tensor):
        """One control step of every env, a pure function of tensors (what ``compile`` compiles)."""
        a = a.clamp(-self.a_max, self.a_max)
        dt = self.cfg.control_dt
        q_new = torch.maximum(torch.minimum(q + a * dt, self.upper), self.lower)
        p, t = self.fk(q_new), t + 1
        p_ref = self.reference(t)
        reward, parts = T.reward(self.cfg, p, p_ref, self.goal, a, a_prev, self.a_max)
        return q_new, (q_new - q) / dt, p, t, p_ref, reward, parts["distance"], a

    def step(self, actions):
        if not self.ready or self.closed:
            self._check_open()
            raise I.ResetNeededError("no episode is running: call reset() before step()")
        a = I.torch_actions(actions, (self.num_envs, self.n), self.device, self.dtype, self.a_max)
        done_before = self.needs_reset.clone()
        out = self._transition(self.q, a, self.t, self.a_prev)
        self.q, self.qd, self.p, self.t, p_ref, reward, d, self.a_prev = out
        success, terminated, truncated = T.episode_end(self.cfg, d, self.t)
        info = {"p_ref": p_ref, "distance": d, "is_success": success}
        # next-step autoreset: envs that ended on the previous step start over now
        idx = done_before.nonzero().flatten()
        if len(idx):
            self._reset_idx(idx, self.cfg.init_noise_std)
            reward = reward.masked_fill(done_before, 0.0)  # out of place: reward may carry a graph
            terminated[idx], truncated[idx] = False, False
        self.needs_reset = terminated | truncated
        return self.obs(), reward.float(), terminated, truncated, info

    def state_dict(self) -> dict:
        keys = ("q", "qd", "p", "goal", "p0", "t", "a_prev", "needs_reset") + (() if self.path is None else ("path",))
        return {k: getattr(self, k).detach().cpu().clone() for k in keys} | {"gen": self.gen.get_state()}

    def load_state_dict(self, d: dict) -> None:
        """Continue from :meth:`state_dict`'s output; every entry is checked (keys, shapes, dtypes,
        finite values) before anything changes, so a bad saved state is one ValueError."""
        self._check_open()
        if not isinstance(d, dict):
            raise StructPriorError(f"saved env state must be a dict, got {type(d).__name__}")
        E, n = self.num_envs, self.n
        want = {"q": (E, n), "qd": (E, n), "a_prev": (E, n), "p": (E, 3), "goal": (E, 3), "p0": (E, 3)}
        want |= {"t": (E,), "needs_reset": (E,)}
        if self.path is not None:
            want["path"] = tuple(self.path.shape)
        missing = [k for k in (*want, "gen") if k not in d]
        if missing:
            raise StructPriorError(f"saved env state lacks {', '.join(missing)}; it is not a twin's state_dict()")
        new = {}
        for k, shape in want.items():
            v = d[k]
            if not isinstance(v, torch.Tensor) or tuple(v.shape) != shape:
                got = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
                raise StructPriorError(
                    f"saved env state {k} has shape {got}, this env needs {shape} ({E} envs of a {n}-joint arm)"
                )
            if k == "needs_reset":
                ok = v.dtype == torch.bool
            elif k == "t":
                ok = not v.is_floating_point() and v.dtype != torch.bool and bool(((v >= 0) & (v <= 2**62)).all())
            else:
                ok = v.is_floating_point() and bool(torch.isfinite(v).all())
            if not ok:
                raise StructPriorError(f"saved env state {k} holds values of the wrong type or NaN/inf ({v.dtype})")
            dtype = self.dtype if v.is_floating_point() else (torch.long if k == "t" else torch.bool)
            new[k] = v.detach().to(device=self.device, dtype=dtype).clone()
        gen = torch.Generator(device=self.device)
        try:
            gen.set_state(d["gen"])
        except (RuntimeError, TypeError, ValueError):
            raise StructPriorError("saved env state gen is not a torch generator state") from None
        for k, v in new.items():
            setattr(self, k, v)
        self.gen = gen
        self.ready = True


_GRAPH_KEYS = ("q", "qd", "p", "goal", "p0", "a_prev")  # state tensors an action's gradient can reach
