"""The tracking task (``envs.task``) as a Gymnasium environment over real PyBullet physics.

Observation: the task variant's :class:`~structprior.layout.ObsLayout` (``env.layout``; the
``paper`` variant's, float32, 2N+6):

| index      | field  | unit  | meaning                                   |
|------------|--------|-------|-------------------------------------------|
| 0…N−1      | `q`    | rad   | joint angles, chain order                 |
| N…2N−1     | `qd`   | rad/s | measured joint velocities                 |
| 2N…2N+2    | `p_ee` | m     | end-effector position, base frame         |
| 2N+3…2N+5  | `goal` | m     | target position g, base frame             |

Action: N joint-velocity targets, clipped to ±a_max and applied with VELOCITY_CONTROL under the
URDF effort limit. One control step = 10 physics steps of 1/240 s. Every episode lasts 200 control
steps and ends *truncated* (unless ``terminate_on_success``). Reward, reference and targets are
``envs.task``'s (method §6); targets are drawn from ``self.np_random``, so ``reset(seed=…)`` fixes them.
``robot`` is a registered name, a URDF path (its spec derived by ``robots.resolve``) or a RobotSpec.
The reference is the task's ``trajectory`` (envs.trajectory): the paper's line by default, or each
episode a followable path of the named families (``trajectory="arc,figure8,spline"``), or a user's
CSV/NPY file of t, x, y, z rows (the arm starts at an IK pose of its first point; its duration is
the episode's). ``reset``'s info then carries ``path``, the whole reference (T+1, 3).

Inputs (``envs.inputs``; bad ones raise a one-line ``ValueError``): an action is N real numbers
(array, list, tuple or tensor; a tensor is detached), shape (N,) exactly; NaN/inf are refused and a
finite value beyond ±a_max is clipped to it. ``reset(seed=…)`` takes None or an integer ≥ 0 (any
size); ``options`` may hold ``goal`` (three finite numbers within the arm's reach),
``init_noise_std`` (≥ 0) and ``reference_start`` (``"start"``, the default: the reference line
starts where the arm starts; ``"home"``: it starts at the unperturbed home end-effector position,
so a perturbed start is off the line — the stability study, method §7) only. Once an episode
has ended (``terminated`` or ``truncated``), ``step()`` raises
:class:`~envs.inputs.ResetNeededError` (a ``ValueError`` and Gymnasium's ``ResetNeeded``) until
``reset()``, as it does before the first reset: Gymnasium's vector envs and wrappers reset an
ended episode, never step it. ``close()`` may be called twice; ``step``/``reset`` after it raise
:class:`~envs.inputs.EnvClosedError`.
"""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np

import robots
from envs import inputs as I
from envs import task as T
from envs.bullet import bullet_client, connect, pybullet
from envs.task import TaskConfig
from envs.trajectory import PathSource
from structprior.chain import Chain, extract_chain
from structprior.errors import StructPriorError
from structprior.kinematics import PinocchioArm
from structprior.torch_kinematics import base_pose


class TrackingEnv(gym.Env):
    """Track a straight line from the initial end-effector position to a reachable target."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 24}

    def __init__(
        self,
        robot: str | robots.RobotSpec = "iiwa",
        config: TaskConfig | None = None,
        render_mode: str | None = None,
        task: str | None = None,
        **overrides,
    ):
        self.spec_robot = I.robot_spec(robot)
        self.cfg = T.configure(config, overrides, task)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        s = self.spec_robot
        self.chain: Chain = extract_chain(s.urdf, ee=s.ee, base=s.base, q=s.home)
        self.n = self.chain.n
        self.a_max = float(s.velocity_bound)
        self.kin = PinocchioArm(str(s.urdf), self.chain)
        self.home = np.asarray(s.home, dtype=float)
        self.lower, self.upper = self.chain.lower, self.chain.upper
        self.box_low, self.box_high = _check_box(s)
        self.home_ee = self.kin.fk(self.home)
        self.reach = _reach(self.chain)
        self.first_joint = first_joint(s, self.chain)
        self.paths = PathSource(self.cfg, self.kin, self.lower, self.upper, self.a_max, self.reach,
                                self.first_joint, self.home)  # fmt: skip
        if self.paths.horizon():  # a user's file: its duration is the episode's
            self.cfg = replace(self.cfg, **self.paths.horizon())
        self.path = None  # the episode's reference p_ref(0…T), None for the paper's line p_0 → goal
        self._check_reachable()
        self.action_space = gym.spaces.Box(-self.a_max, self.a_max, (self.n,), dtype=np.float32)
        self.layout = T.observation_layout(self.cfg, self.n)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.layout.dim,), dtype=np.float32)
        self._client: bullet_client.BulletClient | None = None
        self._connect()
        self.t = 0
        self.goal = np.zeros(3)
        self.p0 = np.zeros(3)
        self.a_prev = np.zeros(self.n)
        self._ended: str | None = "no episode is running"  # why step() needs a reset first; None: running

    # --- simulator -------------------------------------------------------------------------
    def _connect(self) -> None:
        c = connect()
        for d in self.spec_robot.package_dirs:
            c.setAdditionalSearchPath(str(d))
        c.setTimeStep(self.cfg.time_step)
        c.setGravity(0, 0, self.cfg.gravity)
        from structprior.meshes import mesh_safe_urdf  # unsafe mesh files skipped with a warning (issue 10)

        with mesh_safe_urdf(self.spec_robot.urdf, self.spec_robot.package_dirs, copy_always=False) as urdf:
            self.body = c.loadURDF(str(urdf), useFixedBase=True)
        names = {c.getJointInfo(self.body, i)[1].decode(): i for i in range(c.getNumJoints(self.body))}
        links = {c.getJointInfo(self.body, i)[12].decode(): i for i in range(c.getNumJoints(self.body))}
        self.joint_ids = [names[n] for n in self.chain.names]
        self.other_ids = [i for i in names.values() if i not in self.joint_ids]
        self.ee_link = links[self.chain.ee]
        self.forces = [j.effort if j.effort else self.cfg.default_force for j in self.chain.joints]
        self._client = c

    def _read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self._client
        states = c.getJointStates(self.body, self.joint_ids)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        # index 4 is the URDF link frame; index 0 would be the link's centre of mass
        p = np.array(c.getLinkState(self.body, self.ee_link, computeForwardKinematics=True)[4])
        return q, qd, p

    def _obs(self, q, qd, p) -> np.ndarray:
        return T.observe(self.cfg, T.Snapshot(q, qd, p, self.goal, self.p0, self.t, self.a_prev, self.path))

    # --- targets ---------------------------------------------------------------------------
    def _sample_target(self, rng: np.random.Generator) -> np.ndarray:
        def draw(m):
            return rng.uniform(self.lower, self.upper, size=(m, self.n))

        def fk(qs):
            return np.array([self.kin.fk(q) for q in qs])

        return T.sample_targets(self.cfg, 1, draw, fk, self.box_low, self.box_high, self.home_ee)[0]

    def _check_reachable(self) -> None:
        try:
            self._sample_target(np.random.default_rng(0))
        except ValueError as exc:
            raise ValueError(f"robot '{self.spec_robot.name}': {exc}") from None

    # --- Gymnasium API ---------------------------------------------------------------------
    def _live_client(self) -> bullet_client.BulletClient:
        if self._client is None:
            raise I.EnvClosedError("this env is closed; make a new TrackingEnv")
        return self._client

    def _check_goal(self, value) -> np.ndarray:
        g = I.goal_point(value)
        d = float(np.linalg.norm(g - self.first_joint))
        if d > self.reach + 1e-6:
            raise StructPriorError(
                f"goal {_fmt(g)} is {d:.3g} m from the first joint of robot '{self.spec_robot.name}', beyond its "
                f"reach of {self.reach:.3g} m; pick a goal in the workspace, e.g. inside the target box "
                f"{_fmt(self.box_low)}–{_fmt(self.box_high)}"
            )
        return g

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        c = self._live_client()
        seed = I.check_seed(seed)
        options = I.check_options(options, RESET_OPTIONS)  # all checked before any state changes
        sigma = I.noise_std(options.get("init_noise_std", self.cfg.init_noise_std))
        goal = self._check_goal(options["goal"]) if "goal" in options else None
        ref_start = options.get("reference_start", "start")
        if ref_start not in ("start", "home"):
            raise StructPriorError(f"reference_start must be 'start' or 'home', got {I.show(ref_start)}")
        super().reset(seed=seed)
        rng = self.np_random
        if goal is not None and self.paths.families != ("line",):
            raise StructPriorError("the goal option sets the end of the line; this env's trajectory is "
                                   f"{self.cfg.trajectory!r} (its path sets the goal)")  # fmt: skip
        self._ended = "the last reset was refused"  # until it ends: a refused path leaves no episode running
        start = self.paths.start  # home, or the IK pose of a user's path's first point
        q0 = start + (rng.normal(0.0, sigma, self.n) if sigma > 0 else 0.0)
        q0 = np.clip(q0, self.lower, self.upper)
        self.goal = goal if goal is not None else self._sample_target(rng)
        for jid in self.other_ids:  # grippers etc.: back to 0 so episodes are reproducible
            c.resetJointState(self.body, jid, 0.0, 0.0)
        home_ee = None
        if ref_start == "home":  # the reference starts where an unperturbed reset puts the end-effector
            for jid, qi in zip(self.joint_ids, start):
                c.resetJointState(self.body, jid, qi, 0.0)
            home_ee = self._read()[2]
        for jid, qi in zip(self.joint_ids, q0):
            c.resetJointState(self.body, jid, qi, 0.0)
        c.setJointMotorControlArray(
            self.body, self.joint_ids, pybullet.VELOCITY_CONTROL, targetVelocities=[0.0] * self.n, forces=self.forces
        )
        self.t = 0
        self.a_prev = np.zeros(self.n)
        q, qd, p = self._read()
        self.p0 = p.copy() if home_ee is None else home_ee
        if goal is None:
            self.path = self.paths.sample(
                rng, self.p0, q0, lambda k: np.array([self._sample_target(rng) for _ in range(k)])
            )
        else:  # the given goal's line; checked when the task draws only followable ones
            self.path = self.paths.line(self.p0, q0, goal)
        if self.path is not None:
            self.goal = self.path[-1].copy()
        self._ended = None
        info = {"p_ref": self.p0.copy() if self.path is None else self.path[0].copy(),
                "distance": float(np.linalg.norm(p - self.goal)), "is_success": False}  # fmt: skip
        if self.path is not None:
            info["path"] = self.path.copy()
        return self._obs(q, qd, p), info

    def step(self, action):
        if self._ended is not None:
            self._live_client()
            raise I.ResetNeededError(f"{self._ended}: call reset() before step()")
        a = np.clip(I.numpy_action(action, self.n), -self.a_max, self.a_max)
        c = self._client
        c.setJointMotorControlArray(
            self.body, self.joint_ids, pybullet.VELOCITY_CONTROL, targetVelocities=a.tolist(), forces=self.forces
        )
        for _ in range(self.cfg.physics_steps):
            c.stepSimulation()
        self.t += 1
        q, qd, p = self._read()
        p_ref = (T.reference_point(self.p0, self.goal, self.t, self.cfg.reference_horizon) if self.path is None
                 else T.path_point(self.path, self.t))  # fmt: skip
        reward, parts = T.reward(self.cfg, p, p_ref, self.goal, a, self.a_prev, self.a_max)
        self.a_prev = a
        success, terminated, truncated = T.episode_end(self.cfg, parts["distance"], self.t)
        if terminated or truncated:
            how = "terminated on success" if terminated else "truncated"
            self._ended = f"the episode has ended ({how} at step {self.t})"
        info = {"p_ref": p_ref, "distance": float(parts["distance"]), "is_success": bool(success), "t": self.t}
        return self._obs(q, qd, p), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        c = self._live_client()
        view = c.computeViewMatrixFromYawPitchRoll([0.3, 0, 0.4], 1.8, 50, -25, 0, 2)
        proj = c.computeProjectionMatrixFOV(60, 4 / 3, 0.05, 10)
        w, h, rgba, _, _ = c.getCameraImage(320, 240, view, proj, renderer=pybullet.ER_TINY_RENDERER)
        return np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]

    def close(self):
        """Disconnect from PyBullet; a second call does nothing."""
        if self._client is not None:
            self._client.disconnect()
            self._client = None
            self._ended = "this env is closed"


RESET_OPTIONS = {
    "goal": "three finite numbers (m, base frame) within reach",
    "init_noise_std": "a number ≥ 0 (rad)",
    "reference_start": "'start' (the reference starts at the start pose) or 'home' (at the unperturbed home pose)",
}


def _reach(chain: Chain) -> float:
    """An upper bound on the end-effector's distance from the first joint (m): the joint-to-joint
    offsets are rigid for revolute joints (triangle inequality), and a prismatic joint adds its travel."""
    slide = sum(j.upper - j.lower for j in chain.joints if j.type == "prismatic")
    return float(chain.link_lengths.sum() + slide)


def first_joint(spec: robots.RobotSpec, chain: Chain) -> np.ndarray:
    """The first joint's origin in the URDF root frame, where p_ee, goals and paths live; chain.origins
    are in the chain's base frame, which is not the root's for an arm on a torso (TIAGo's)."""
    R, t = base_pose(spec.urdf, chain.base)
    return R.numpy() @ chain.origins[0] + t.numpy()


def _fmt(v) -> str:
    return "(" + ", ".join(f"{float(x):.3g}" for x in v) + ")"


def _check_box(spec: robots.RobotSpec) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(spec.target_low, dtype=float), np.asarray(spec.target_high, dtype=float)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"target box of robot '{spec.name}' must be two finite 3-vectors, got {lo}, {hi}")
    robots.check_box_order(lo, hi)
    return lo, hi
