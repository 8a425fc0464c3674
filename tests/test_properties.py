"""Property-based tests (Hypothesis): contracts that must hold for every input, not just a few examples.

1. twin ↔ PyBullet: same start and smooth bounded actions → end-effectors within 5 mm (method §6); actions
   beyond ±a_max are clipped identically in both; the twin's q never leaves [lower, upper] and a step into
   a limit lands exactly on it with q̇ = (q′ − q)/Δt.
2. FK: the twin's (pytorch-kinematics) agrees with Pinocchio to 1e-6 m, registered and generated arms.
3. The prior's invariants (method §2): D, C, S, w, A and P = C − D + S.
4. JSON round trips: StructuralPrior, TaskConfig, RunConfig, NetConfig/TD3Config, SHACConfig.
5. ObsLayout: slices tile [0, dim), get/concatenate are inverse, observe matches observation_layout.

Example counts are small so the file runs in well under a minute on one core; ``database=None``: no example
database. The bugs these tests found (range categories of unrounded ranges, r_max² by pow, big integer
seeds) are fixed; each keeps its failing input as an explicit ``@example``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, fields, replace

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, example, given, reject, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import robots
from agents.actors import AGNOSTIC_ACTORS
from agents.config import DEPTH, TD3_RANGES, WIDTH, NetConfig, Range, TD3Config, build_dataclass
from agents.config import SHAC_RANGES, SHACConfig
from envs import TrackingEnv
from envs.kinematic_env import KinematicTrackingVectorEnv
from envs.trajectory import FAMILIES, TIMINGS
from envs.task import (
    FIELD_RULES,
    VARIANT_FIELDS,
    Snapshot,
    TaskConfig,
    make_task,
    observation_layout,
    observe,
    reference_point,
)
from robots.procedural import random_arm_urdf
from structprior import extract_chain
from structprior.errors import StructPriorError
from structprior.kinematics import PinocchioArm
from structprior.layout import ObsField, ObsLayout
from structprior.prior import (
    CATEGORY_GAP_DEG,
    SYMMETRY_VALUE,
    StructuralPrior,
    adjacency,
    build_prior,
    node_weights,
    path_distance,
    range_coupling,
    symmetry,
)
from tools.config import CHOICES, MAX_SHAC_WINDOW, RUN_RANGES, RunConfig

ROBOTS = robots.names()
TRACKING = make_task("tracking")  # its observation holds a_prev: the applied (clipped) action is visible
TMP = [HealthCheck.function_scoped_fixture]  # tmp_path is only a folder to write into; examples overwrite


def fast(n: int, **kw) -> settings:
    return settings(max_examples=n, deadline=None, database=None, **kw)


# --- 1. the twin against PyBullet ----------------------------------------------------------------------
# The twin has no dynamics: under faster or jerkier actions PyBullet's force-limited velocity motors lag
# (panda: white-noise actions of ±0.5 rad/s put the hands 1–2 cm apart within 40 steps), so the contract is
# for smooth bounded actions, as in method §6 and tests/test_kinematic_env.py.
SMOOTH_MAX = 0.25  # rad/s
SMOOTH_RATE = 0.05  # rad/s change per control step
GAP = 5e-3  # m, method §6's bound (measured over this family: ≤ 2.8 mm on the panda, < 0.5 mm iiwa/ur5)


@pytest.fixture(scope="module")
def sims():
    """robot → (PyBullet env, float64 twin, float32 twin), one arm each, built once for all examples."""
    out = {
        r: (
            TrackingEnv(r, config=TRACKING),
            KinematicTrackingVectorEnv(r, 1, config=TRACKING, dtype=torch.float64),
            KinematicTrackingVectorEnv(r, 1, config=TRACKING, dtype=torch.float32),
        )
        for r in ROBOTS
    }
    yield out
    for pb, *_ in out.values():
        pb.close()


@st.composite
def smooth_actions(draw, n: int) -> np.ndarray:
    """20–30 steps from rest: per-step changes ≤ SMOOTH_RATE, values within ±SMOOTH_MAX."""
    steps = draw(st.integers(20, 30))
    inc = draw(arrays(np.float64, (steps, n), elements=st.floats(-SMOOTH_RATE, SMOOTH_RATE)))
    return np.clip(np.cumsum(inc, axis=0), -SMOOTH_MAX, SMOOTH_MAX)


def start_twin_at(kin: KinematicTrackingVectorEnv, pb: TrackingEnv, obs) -> None:
    """Put the twin where the PyBullet env is after its reset: same q, p_ee, p_0 and goal."""
    q = torch.as_tensor(pb.layout.get(obs, "q"), dtype=kin.dtype)[None]
    kin.q[:] = q
    kin.p[:] = kin.fk(q)
    kin.p0[:] = torch.as_tensor(pb.p0, dtype=kin.dtype)
    kin.goal[:] = torch.as_tensor(pb.goal, dtype=kin.dtype)


@fast(25)
@given(robot=st.sampled_from(ROBOTS), seed=st.integers(0, 2**32), sigma=st.floats(0.0, 0.1), data=st.data())
def test_twin_follows_pybullet_under_smooth_bounded_actions(sims, robot, seed, sigma, data):
    """Same start, same action sequence: the twin's end-effector stays within 5 mm of PyBullet's at every
    step, both apply the same action, and both observations have their layout's size."""
    pb, kin, _ = sims[robot]
    acts = data.draw(smooth_actions(pb.n), label="actions")
    obs, _ = pb.reset(seed=seed, options={"init_noise_std": sigma})
    kin.reset(seed=0)
    start_twin_at(kin, pb, obs)
    for k, a in enumerate(acts):
        o_pb, *_ = pb.step(a)
        o_kin, *_ = kin.step(torch.as_tensor(a[None]))
        assert o_pb.shape == (pb.layout.dim,) and tuple(o_kin.shape) == (1, kin.layout.dim)
        gap = np.linalg.norm(pb.layout.get(o_pb, "p_ee") - kin.p[0].numpy())
        assert gap < GAP, f"step {k}: twin is {gap * 1e3:.2f} mm from PyBullet"
        assert np.array_equal(pb.layout.get(o_pb, "a_prev"), kin.layout.get(o_kin, "a_prev")[0].numpy())


# finite values that are mostly far outside ±a_max = 1.5 rad/s, with float64 extremes a float32 cast overflows
WILD = st.one_of(st.floats(-1e3, 1e3), st.sampled_from([1e300, -1e300, 1.5000001, -1.5000001, 0.0]))


@fast(20)
@given(robot=st.sampled_from(ROBOTS), seed=st.integers(0, 2**32), data=st.data())
def test_out_of_range_actions_are_clipped_identically_in_both(sims, robot, seed, data):
    """Any finite action acts exactly as clip(a, ±a_max) in PyBullet and in both twins (float64/float32), and
    all three report the same applied action; PyBullet's soft joint limits hold to one step's travel."""
    pb, kin64, kin32 = sims[robot]
    acts = data.draw(arrays(np.float64, (data.draw(st.integers(1, 5)), pb.n), elements=WILD), label="actions")
    clipped = np.clip(acts, -pb.a_max, pb.a_max)
    runs = {}
    for name, env in (("pb", pb), ("kin64", kin64), ("kin32", kin32)):
        for kind, seq in (("raw", acts), ("clipped", clipped)):
            env.reset(seed=seed)
            if name == "pb":
                out = [env.step(a)[0] for a in seq]
            else:
                out = [env.step(a[None])[0][0].numpy() for a in seq]
            runs[name, kind] = np.array(out)
        assert np.array_equal(runs[name, "raw"], runs[name, "clipped"]), name
        applied = env.layout.get(runs[name, "raw"], "a_prev")
        assert np.array_equal(applied, clipped.astype(np.float32)), name
    travel = pb.a_max * pb.cfg.control_dt
    q = pb.layout.get(runs["pb", "raw"], "q")
    assert np.all(q >= pb.lower - travel) and np.all(q <= pb.upper + travel)


def expected_twin_step(kin, q, a) -> torch.Tensor:
    """method §6: q′ = clip(q + clip(a, ±a_max)·Δt, lower, upper), in the twin's dtype."""
    a = torch.as_tensor(a, dtype=torch.float64).clamp(-kin.a_max, kin.a_max).to(kin.dtype)
    return torch.clamp(q + a * kin.cfg.control_dt, kin.lower, kin.upper)


@fast(20)
@given(
    robot=st.sampled_from(ROBOTS),
    precision=st.sampled_from([1, 2]),
    sigma=st.floats(0.0, 1.5),
    blocks=st.lists(st.tuples(st.integers(1, 25), st.integers(0, 2**32)), min_size=1, max_size=6),
    scale=st.floats(0.5, 20.0),
)
def test_twin_never_leaves_the_joint_limits(sims, robot, precision, sigma, blocks, scale):
    """Held pushes of up to 20·a_max drive joints into their limits: every step is exactly the clamped
    integration, q stays in [lower, upper] and q̇ is exactly (q′ − q)/Δt, also as observed."""
    kin = sims[robot][precision]
    kin.reset(seed=0, options={"init_noise_std": sigma})  # a wide start noise is clipped to the limits
    dt = kin.cfg.control_dt
    for hold, block_seed in blocks:
        a = scale * kin.a_max * np.random.default_rng(block_seed).uniform(-1, 1, (1, kin.n))
        for _ in range(hold):
            q_old = kin.q.clone()
            obs, *_ = kin.step(a)
            assert torch.equal(kin.q, expected_twin_step(kin, q_old, a))
            assert bool((kin.q >= kin.lower).all() and (kin.q <= kin.upper).all())
            assert torch.equal(kin.qd, (kin.q - q_old) / dt)
            assert torch.equal(kin.layout.get(obs, "q"), kin.q.float())
            assert torch.equal(kin.layout.get(obs, "qd"), kin.qd.float())


@fast(25)
@given(
    robot=st.sampled_from(ROBOTS),
    side=st.sampled_from(["lower", "upper"]),
    frac=st.floats(0.0, 0.95),
    push=st.floats(1.0, 1e6),  # × a_max
    data=st.data(),
)
def test_a_step_into_a_limit_lands_on_it_exactly(sims, robot, side, frac, push, data):
    """Joint j starts frac·a_max·Δt inside a limit and is pushed toward it at ≥ a_max: it ends exactly on the
    limit with q̇_j = (limit − q_j)/Δt; pushing on keeps it there with q̇_j = 0; other joints move freely."""
    kin = sims[robot][1]
    j = data.draw(st.integers(0, kin.n - 1), label="joint")
    others = data.draw(arrays(np.float64, (kin.n,), elements=st.floats(-0.5, 0.5)), label="other actions")
    sign = 1.0 if side == "upper" else -1.0
    limit = getattr(kin, side)[j].item()
    dt = kin.cfg.control_dt
    kin.reset(seed=0)
    kin.q[0] = kin.home
    kin.q[0, j] = limit - sign * frac * kin.a_max * dt
    a = others.copy()
    a[j] = sign * push * kin.a_max
    q0 = kin.q.clone()
    kin.step(a[None])
    assert kin.q[0, j].item() == limit
    assert kin.qd[0, j].item() == (limit - q0[0, j].item()) / dt
    free = [i for i in range(kin.n) if i != j]
    assert torch.equal(kin.q[0, free], expected_twin_step(kin, q0, a[None])[0, free])
    kin.step(a[None])
    assert kin.q[0, j].item() == limit and kin.qd[0, j].item() == 0.0


# --- 2. forward kinematics against Pinocchio -----------------------------------------------------------
@pytest.fixture(scope="module")
def pinocchio_arms():
    out = {}
    for r in ROBOTS:
        spec = robots.get(r)
        out[r] = PinocchioArm(str(spec.urdf), extract_chain(spec.urdf, ee=spec.ee, base=spec.base))
    return out


def in_limits(kin, u: np.ndarray) -> torch.Tensor:
    """u ∈ [0, 1]^{B×N} → configurations lower + u (upper − lower), every one within the limits."""
    u = torch.as_tensor(u[:, : kin.n], dtype=kin.dtype)
    return kin.lower + u * (kin.upper - kin.lower)


UNIT = arrays(np.float64, (4, 7), elements=st.floats(0.0, 1.0))  # four poses of up to 7 joints


@fast(25)
@given(robot=st.sampled_from(ROBOTS), u=UNIT)
def test_twin_fk_matches_pinocchio_on_registered_arms(sims, pinocchio_arms, robot, u):
    kin = sims[robot][1]
    q = in_limits(kin, u)
    ref = np.array([pinocchio_arms[robot].fk(x) for x in q.numpy()])
    assert np.abs(kin.fk(q).numpy() - ref).max() < 1e-6


@fast(12, suppress_health_check=TMP)
@given(
    seed=st.integers(0, 10**6),
    n=st.sampled_from([None, 6, 7]),
    planar=st.sampled_from([None, 0.5, 1.0]),
    reach=st.sampled_from([(0.3, 0.6), (0.6, 1.3), (1.3, 2.0)]),
    u=UNIT,
)
def test_twin_fk_matches_pinocchio_on_generated_arms(tmp_path, seed, n, planar, reach, u):
    """A random arm of robots.procedural, its spec derived by robots.resolve as `train --robot file` does."""
    path = tmp_path / f"rand_{seed}.urdf"
    path.write_text(random_arm_urdf(seed, n=n, planar_share=planar, reach=reach))
    try:
        spec = robots.resolve(path)
    except StructPriorError:
        reject()  # an arm that cannot become a task (robots.procedural skips those too)
    kin = KinematicTrackingVectorEnv(spec, 1, dtype=torch.float64)
    arm = PinocchioArm(spec.urdf, extract_chain(spec.urdf, ee=spec.ee, base=spec.base))
    q = in_limits(kin, u)
    ref = np.array([arm.fk(x) for x in q.numpy()])
    assert np.abs(kin.fk(q).numpy() - ref).max() < 1e-6
    assert np.abs(kin.home_ee.numpy() - arm.fk(np.array(spec.home))).max() < 1e-6


# --- 3. the prior's invariants -------------------------------------------------------------------------
LENGTH = st.one_of(st.just(0.0), st.floats(1e-6, 10.0))  # metres; zero-length links occur (coincident origins)
RANGE = st.one_of(st.floats(1e-3, 720.0), st.sampled_from([86.0, 101.0, 120.0, 166.0, 170.0, 175.0, 180.0]))
lengths = st.lists(LENGTH, min_size=2, max_size=12).map(np.array).filter(lambda l: l[:-1].sum() > 0)
ranges = st.lists(RANGE, min_size=2, max_size=12).map(np.array)
SCALE = st.floats(1e-3, 1e3)


@fast(60)
@given(l=lengths, scale=SCALE, l_last=LENGTH, ijk=st.lists(st.integers(0, 11), min_size=3, max_size=3))
def test_path_distance_invariants(l, scale, l_last, ijk):
    """D symmetric, zero diagonal, in [0, 1], D_1N = 1, additive along the chain, scale-free, blind to l_N."""
    n = len(l)
    D = path_distance(l)
    assert D.shape == (n, n)
    assert np.array_equal(D, D.T) and np.all(np.diag(D) == 0)
    assert D.min() >= 0 and D.max() <= 1 and D[0, -1] == 1 and D[-1, 0] == 1
    i, j, k = sorted(x % n for x in ijk)
    assert D[i, k] == pytest.approx(D[i, j] + D[j, k], abs=1e-12)  # a path distance along the chain
    assert np.allclose(np.diff(D[0]), l[: n - 1] / l[: n - 1].sum(), rtol=0, atol=1e-12)
    assert np.allclose(path_distance(scale * l), D, rtol=0, atol=1e-12)
    assert np.array_equal(path_distance(np.append(l[:-1], l_last)), D)  # l_N (last joint → ee) never enters


@fast(40)
@given(l=lengths, l_last=LENGTH)
def test_path_distance_of_the_reversed_chain_is_d_reversed(l, l_last):
    """Reversing the joint order reverses the joint-to-joint gaps l_1..l_{N−1} (l_N, joint N → ee, has no
    counterpart): D of (l_{N−1}, …, l_1, anything) is D with both axes reversed."""
    reversed_gaps = np.append(l[:-1][::-1], l_last)
    assert np.allclose(path_distance(reversed_gaps), path_distance(l)[::-1, ::-1], rtol=0, atol=1e-12)


@fast(60)
@given(r=ranges, scale=SCALE, perm_seed=st.integers(0, 2**32))
def test_range_coupling_invariants(r, scale, perm_seed):
    """C_ij = r_i r_j / r_max² off the diagonal, C_ii = 0: symmetric, max off-diagonal ≤ 1, scale-free,
    permutation-equivariant; the largest entry is r_(2)/r_(1) (the two largest ranges)."""
    n = len(r)
    C = range_coupling(r)
    off = ~np.eye(n, dtype=bool)
    assert np.array_equal(C, C.T) and np.all(np.diag(C) == 0)
    assert C[off].max() <= 1 and C[off].min() > 0
    assert np.allclose(C[off], (np.outer(r, r) / r.max() ** 2)[off], rtol=1e-12, atol=0)
    top2 = np.sort(r)[-2:]
    assert C[off].max() == pytest.approx(top2[0] / top2[1], rel=1e-12)
    assert np.allclose(range_coupling(scale * r), C, rtol=1e-12, atol=1e-15)
    p = np.random.default_rng(perm_seed).permutation(n)
    assert np.array_equal(range_coupling(r[p]), C[np.ix_(p, p)])


@example(r=np.array([52.966218275149735, 52.966218275149735]))
@fast(20)
@given(r=ranges)
def test_range_coupling_never_exceeds_one(r):
    """method §2: r_max² = max_{u,v} r_u r_v, so r_i r_j / r_max² ≤ 1 exactly (it is 1 where r_i = r_j = r_max)."""
    assert range_coupling(r).max() <= 1


@fast(60)
@given(r=ranges, perm_seed=st.integers(0, 2**32))
def test_symmetry_structure(r, perm_seed):
    """S symmetric, zero diagonal, values in {0, 0.1}; S = 0 when the ranges span < 10° (no gap can reach
    CATEGORY_GAP_DEG); permutation-equivariant (categories depend on the values, not the joint order)."""
    n = len(r)
    S = symmetry(r)
    assert np.array_equal(S, S.T) and np.all(np.diag(S) == 0)
    assert set(np.unique(S)) <= {0.0, SYMMETRY_VALUE}
    if r.max() - r.min() < CATEGORY_GAP_DEG - 1e-6:
        assert np.all(S == 0)
    p = np.random.default_rng(perm_seed).permutation(n)
    assert np.array_equal(symmetry(r[p]), S[np.ix_(p, p)])


# The panda's half ranges (°) from its URDF: method §2 says {166°} vs {86°, 101°, 108°}. Until a15c40c,
# range_categories compared the unrounded r with the rounded cut and put joint 6 (108.0025°) with the 166° ones.
PANDA_R = [166.00306198325342, 101.00100012566152, 166.00306198325342, 86.00096504913657, 166.00306198325342]
PANDA_R += [108.00254438216018, 166.00306198325342]


@example(r=np.array(PANDA_R))
@fast(60)
@given(r=ranges)
def test_symmetry_categories_are_split_by_a_gap_of_ten_degrees(r):
    """When S pairs joints, 'same category' is a partition into at most two classes and every range of the
    large class exceeds every range of the small one by at least CATEGORY_GAP_DEG (method §2)."""
    n = len(r)
    S = symmetry(r)
    if not np.any(S):  # no categories, or each of the two holds a single joint
        return
    same = (S == SYMMETRY_VALUE) | np.eye(n, dtype=bool)
    classes = {tuple(row) for row in same}
    assert len(classes) <= 2 and sum(map(sum, classes)) == n  # a partition of the joints into ≤ 2 classes
    if len(classes) == 2:
        a, b = (np.array(c) for c in classes)
        lo, hi = sorted([r[a], r[b]], key=np.max)
        assert hi.min() - lo.max() >= CATEGORY_GAP_DEG - 1e-6


@example(small=[80.48828125], large=[105.0], perm_seed=0)  # 80.48828125 rounds down to 80.488281
@fast(40)
@given(
    small=st.lists(st.floats(80.0, 90.0), min_size=1, max_size=5),
    large=st.lists(st.floats(105.0, 115.0), min_size=1, max_size=5),
    perm_seed=st.integers(0, 2**32),
)
def test_symmetry_joins_exactly_the_two_range_clusters(small, large, perm_seed):
    """Two clusters of ranges, each spanning ≤ 10°, 15° or more apart: the widest gap is the one between
    them, so the categories are the clusters and S_ij = 0.1 exactly for i ≠ j of the same cluster."""
    r = np.array(small + large)[np.random.default_rng(perm_seed).permutation(len(small) + len(large))]
    in_small = r <= 90.0
    want = SYMMETRY_VALUE * (in_small[:, None] == in_small[None, :])
    np.fill_diagonal(want, 0.0)
    assert np.array_equal(symmetry(r), want)


@fast(60)
@given(r=ranges, scale=SCALE, shift=st.floats(0.0, 100.0))
def test_node_weights_invariants(r, scale, shift):
    """w ∈ [0.6, 1.2], min 0.6 and max 1.2 once the ranges differ (> 1e-9), else all 1; monotone in r;
    unchanged by scaling or shifting r (an affine map of r onto [0.6, 1.2])."""
    w = node_weights(r)
    if r.max() - r.min() <= 1e-9:
        assert np.all(w == 1.0)
        return
    assert w.min() == pytest.approx(0.6, abs=1e-12) and w.max() == pytest.approx(1.2, abs=1e-12)
    assert np.all((w >= 0.6 - 1e-12) & (w <= 1.2 + 1e-12))
    order = np.argsort(r, kind="stable")
    assert np.all(np.diff(w[order]) >= 0)  # r_i ≤ r_j ⇒ w_i ≤ w_j
    assert np.array_equal(w[r == r.max()], np.full(np.sum(r == r.max()), w.max()))
    if r.max() - r.min() > 1e-3 * (r.max() + shift):  # well conditioned: (r − r_min)/span loses < 1e-12
        assert np.allclose(node_weights(scale * r), w, rtol=0, atol=1e-9)
        assert np.allclose(node_weights(r + shift), w, rtol=0, atol=1e-9)


@fast(20)
@given(n=st.integers(1, 40))
def test_adjacency_rows_are_distributions_over_chain_neighbours(n):
    A = adjacency(n)
    assert np.allclose(A.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    i, j = np.indices((n, n))
    assert np.all((A > 0) == (np.abs(i - j) <= 1))
    assert np.allclose(A, (A > 0) / (A > 0).sum(axis=1, keepdims=True), rtol=0, atol=1e-15)  # 1/degree


@st.composite
def chain_urdfs(draw) -> str:
    """A random serial chain: 2–9 revolute/continuous/prismatic joints with random axes, offsets and
    limits, and a fixed ee link. Every offset has a z component ≥ 1 cm, so no chain has zero length."""
    n = draw(st.integers(2, 9))
    coord = st.floats(-0.5, 0.5)
    body = [f'<link name="l{i}"/>' for i in range(n + 2)]
    for i in range(n + 1):
        xyz = f"{draw(coord)!r} {draw(coord)!r} {draw(st.floats(0.01, 0.5))!r}"
        if i == n:
            body.append(
                f'<joint name="ee_joint" type="fixed"><parent link="l{i}"/><child link="l{i + 1}"/>'
                f'<origin xyz="{xyz}" rpy="0 0 0"/></joint>'
            )
            continue
        kind = draw(st.sampled_from(["revolute", "revolute", "continuous", "prismatic"]))
        axis = draw(st.sampled_from(["1 0 0", "0 1 0", "0 0 1", "0 0 -1"]))
        lo, hi = draw(st.floats(-3.0, -0.01)), draw(st.floats(0.01, 3.0))
        limit = f'<limit lower="{lo!r}" upper="{hi!r}" effort="10" velocity="1"/>' if kind != "continuous" else ""
        body.append(
            f'<joint name="j{i}" type="{kind}"><parent link="l{i}"/><child link="l{i + 1}"/>'
            f'<origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="{axis}"/>{limit}</joint>'
        )
    return '<?xml version="1.0"?>\n<robot name="p">\n' + "\n".join(body) + "\n</robot>\n"


@fast(25, suppress_health_check=TMP)
@given(text=chain_urdfs())
def test_built_prior_is_its_parts(tmp_path, text):
    """build_prior's matrices are the §2 functions of its own l and r, and P == C − D + S exactly."""
    path = tmp_path / "chain.urdf"
    path.write_text(text)
    p = build_prior(extract_chain(path))
    assert np.array_equal(p.P, p.C - p.D + p.S)
    assert np.array_equal(p.D, path_distance(p.l)) and np.array_equal(p.C, range_coupling(p.r))
    assert np.array_equal(p.S, symmetry(p.r)) and np.array_equal(p.w, node_weights(p.r))
    assert np.array_equal(p.A, adjacency(p.n))
    assert np.allclose(p.l, np.linalg.norm(np.diff(p.origins, axis=0), axis=1), rtol=0, atol=1e-15)


# --- 4. JSON round trips -------------------------------------------------------------------------------
def assert_same_prior(a: StructuralPrior, b: StructuralPrior) -> None:
    assert a == b
    for f in fields(StructuralPrior):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes(), f.name
        else:
            assert x == y and type(x) is type(y), f.name


POSITIVE_FLOAT = st.floats(1e-300, 1e300)


def round_trip_prior(prior: StructuralPrior, path) -> None:
    assert_same_prior(StructuralPrior.from_dict(json.loads(prior.to_json())), prior)
    assert_same_prior(StructuralPrior.from_dict(json.loads(json.dumps(prior.to_dict()))), prior)
    prior.save(path)
    back = StructuralPrior.load(path)
    assert_same_prior(back, prior)
    assert back.to_json() == prior.to_json()


@fast(10, suppress_health_check=TMP)
@given(
    seed=st.integers(0, 10**6),
    u=arrays(np.float64, (7,), elements=st.floats(0.0, 1.0)),
    vb=st.none() | POSITIVE_FLOAT,
    ws=st.none() | POSITIVE_FLOAT,
)
def test_prior_json_round_trip_is_exact_for_generated_arms(tmp_path, seed, u, vb, ws):
    """A random arm's prior, origins at a random in-limits pose: to_json/from_dict and save/load give back
    the same prior, every array bit for bit."""
    path = tmp_path / "arm.urdf"
    path.write_text(random_arm_urdf(seed))
    chain = extract_chain(path, ee="tool0")
    q = chain.lower + u[: chain.n] * (chain.upper - chain.lower)
    prior = build_prior(extract_chain(path, ee="tool0", q=q), velocity_bound=vb, workspace_scale=ws)
    round_trip_prior(prior, tmp_path / "arm.prior.json")


@fast(15, suppress_health_check=TMP)
@given(text=chain_urdfs(), vb=st.none() | POSITIVE_FLOAT)
def test_prior_json_round_trip_is_exact_for_random_chains(tmp_path, text, vb):
    path = tmp_path / "chain.urdf"
    path.write_text(text)
    round_trip_prior(build_prior(extract_chain(path), velocity_bound=vb), tmp_path / "chain.prior.json")


def number(kind: type, rule: Range | None) -> st.SearchStrategy:
    """Any valid value of a config number with Range ``rule`` (bounded to what JSON writes as numbers)."""
    lo = None if rule is None else rule.lo
    hi = None if rule is None else rule.hi
    if kind is int:
        lo = -(10**15) if lo is None else int(lo) + (1 if rule.lo_open else 0)
        return st.integers(lo, 10**15 if hi is None else int(hi))
    return st.floats(
        min_value=lo, max_value=hi, exclude_min=bool(rule and rule.lo_open), allow_nan=False, allow_infinity=False
    )


def config_fields(cls, ranges: dict[str, Range], skip: tuple[str, ...] = ()) -> dict[str, st.SearchStrategy]:
    """A strategy per bool/int/float field of a config dataclass, from its range table."""
    out = {}
    for f in fields(cls):
        if f.name in skip:
            continue
        kind = type(f.default)
        out[f.name] = st.booleans() if kind is bool else number(kind, ranges.get(f.name))
    return out


def task_field(kind: str, low: float, high: float) -> st.SearchStrategy:
    if kind == "bool":
        return st.booleans()
    if kind == "trajectory":  # one or more families (files are their own tests: tests/test_trajectory.py)
        return st.lists(st.sampled_from(FAMILIES), min_size=1, max_size=4, unique=True).map(",".join)
    if kind == "timing":
        return st.sampled_from(TIMINGS)
    if kind == "int":
        return st.integers(int(low), int(high))
    return st.floats(
        min_value=None if low == -np.inf else low,
        max_value=None if high == np.inf else high,
        exclude_min=kind == "positive",
        allow_nan=False,
        allow_infinity=False,
    )


@st.composite
def task_configs(draw) -> TaskConfig:
    """Any valid task: every field in its range; the paper's variant follows the paper's line."""
    d = {name: draw(task_field(*rule)) for name, rule in FIELD_RULES.items()}
    variant = draw(st.sampled_from(list(VARIANT_FIELDS)))
    if variant == "paper":
        d |= {"trajectory": "line", "timing": "constant", "preview": 0, "followable": False}
    return TaskConfig(variant=variant, **d)


task_configs = task_configs()


@st.composite
def net_configs(draw) -> NetConfig:
    heads = draw(st.integers(1, 64))
    d_model = heads * draw(st.integers(1, 8192 // heads))  # d_model must be a multiple of heads
    depth = {"gnn_layers", "layers"}
    def value(f):
        if isinstance(f.default, bool):
            return st.booleans()
        if isinstance(f.default, float):  # net.hand_gain: its own range
            return number(float, f.metadata["allowed"])
        return number(int, DEPTH if f.name in depth else WIDTH)

    rest = {f.name: draw(value(f)) for f in fields(NetConfig) if f.name not in ("heads", "d_model")}
    return NetConfig(heads=heads, d_model=d_model, **rest)


td3_configs = st.builds(TD3Config, **config_fields(TD3Config, TD3_RANGES))
shac_configs = st.builds(
    SHACConfig,
    betas=st.tuples(st.floats(0.0, 1.0, exclude_max=True), st.floats(0.0, 1.0, exclude_max=True)),
    **config_fields(SHACConfig, SHAC_RANGES, skip=("betas",)),
)
TEXT_CHARS = st.characters(exclude_categories=("Cc", "Cs"))  # printable: a Markdown table row stays one line
TEXT = st.text(TEXT_CHARS, max_size=12)


@st.composite
def run_configs(draw) -> RunConfig:
    robot = draw(st.sampled_from(["iiwa", "panda", "ur5", "iiwa,ur5", "runs/arm.urdf,ur3", "/tmp/é x.urdf"]))
    several = "," in robot
    actor = draw(st.sampled_from(tuple(AGNOSTIC_ACTORS) if several else CHOICES["actor"]))
    algo = draw(st.sampled_from(CHOICES["algo"]))
    sim = "kinematic" if algo == "shac" else draw(st.sampled_from(CHOICES["sim"]))
    spec = robots.get("ur5").to_dict()
    robot_spec = draw(st.none() | st.just([spec, spec] if several else spec))
    init_from = draw(
        st.none()
        | st.fixed_dictionaries({"run": TEXT, "step": st.integers(0, 10**12), "sha256": TEXT})
        | st.fixed_dictionaries({"run": TEXT, "step": st.integers(0, 10**12), "sha256": TEXT, "critic": st.booleans()})
    )
    run = {k: draw(number(int, r)) for k, r in RUN_RANGES.items()}
    shac = draw(shac_configs)
    if algo == "shac":  # a SHAC window's h·E is bounded (tools.config.MAX_SHAC_WINDOW)
        run["num_envs"] = min(run["num_envs"], MAX_SHAC_WINDOW // shac.horizon) or 1
        shac = replace(shac, horizon=min(shac.horizon, MAX_SHAC_WINDOW // run["num_envs"]))
    return RunConfig(
        robot=robot,
        actor=actor,
        algo=algo,
        sim=sim,
        preset=draw(st.sampled_from(CHOICES["preset"])),
        prior=draw(st.sampled_from(CHOICES["prior"])),
        device=draw(st.sampled_from(["cpu", "cuda", "cuda:0", "cuda:12"])),
        compile=draw(st.booleans()),
        net=draw(net_configs()),
        td3=draw(td3_configs),
        task=draw(task_configs),
        shac=shac,
        init_from=init_from,
        robot_spec=robot_spec,
        **run,
    )


def through_json(d: dict) -> dict:
    return json.loads(json.dumps(d))


@fast(60)
@given(cfg=task_configs)
def test_task_config_round_trips(cfg):
    back = TaskConfig.from_dict(through_json(cfg.to_dict()))
    assert back == cfg and back.to_dict() == cfg.to_dict()
    assert all(type(getattr(back, f.name)) is type(getattr(cfg, f.name)) for f in fields(TaskConfig))


@fast(40)
@given(net=net_configs(), td3=td3_configs)
def test_net_and_td3_configs_round_trip(net, td3):
    """NetConfig/TD3Config have no to_dict: config.json holds their asdict, read back by build_dataclass."""
    assert build_dataclass(NetConfig, through_json(asdict(net))) == net
    assert build_dataclass(TD3Config, through_json(asdict(td3))) == td3


@fast(40)
@given(cfg=shac_configs)
def test_shac_config_round_trips(cfg):
    back = SHACConfig.from_dict(through_json(cfg.to_dict()))
    assert back == cfg and isinstance(back.betas, tuple) and back.to_dict() == cfg.to_dict()


@fast(40)
@given(cfg=run_configs())
def test_run_config_round_trips(cfg):
    """config.json: RunConfig.from_dict(json(to_dict())) gives the same run, every section included."""
    back = RunConfig.from_dict(through_json(cfg.to_dict()))
    assert back == cfg and back.to_dict() == cfg.to_dict()


@example(seed=2**53 + 1)
@fast(30)
@given(seed=st.integers(0, 2**63 - 1))
def test_every_integer_seed_in_range_is_kept(seed):
    """RUN_RANGES allows seeds up to 2**63 − 1; every one is accepted and kept exactly (until a15c40c, an int
    above 2**53 that no float represents was refused through a float round trip)."""
    assert RunConfig(seed=seed).seed == seed


# --- 5. observation layouts ----------------------------------------------------------------------------
layouts = st.lists(
    st.builds(
        ObsField, name=st.text(TEXT_CHARS, min_size=1, max_size=6), size=st.integers(1, 9), unit=TEXT, meaning=TEXT
    ),
    min_size=1,
    max_size=10,
    unique_by=lambda f: f.name,
).map(lambda fs: ObsLayout(tuple(fs)))


@fast(60)
@given(layout=layouts)
def test_layout_slices_tile_the_observation(layout):
    """In field order, slice k starts where slice k−1 stops (the first at 0, the last stops at dim) and
    holds size_k entries: every index of [0, dim) belongs to exactly one field."""
    sizes = [f.size for f in layout.fields]
    assert layout.dim == sum(sizes) and layout.names == tuple(f.name for f in layout.fields)
    start = 0
    cover = np.zeros(layout.dim, int)
    for f, size in zip(layout.fields, sizes):
        s = layout.slice(f.name)
        assert (s.start, s.stop, s.step) == (start, start + size, None)
        cover[s] += 1
        start += size
    assert start == layout.dim and np.all(cover == 1)
    table = layout.table().split("\n")
    assert len(table) == len(sizes) + 2
    offsets = np.cumsum([0, *sizes])
    assert all(row.startswith(f"| {a}–{b - 1} |") for row, a, b in zip(table[2:], offsets, offsets[1:]))


@fast(60)
@given(layout=layouts, batch=st.sampled_from([(), (3,), (2, 4)]), seed=st.integers(0, 2**32))
def test_layout_get_and_concatenation_are_inverse(layout, batch, seed):
    """Concatenating one block per field (in order) and reading the fields back by name gives the blocks;
    reading every field and concatenating gives the observation; get is a view (numpy) on torch too."""
    rng = np.random.default_rng(seed)
    blocks = {f.name: rng.normal(size=(*batch, f.size)) for f in layout.fields}
    obs = np.concatenate([blocks[n] for n in layout.names], axis=-1)
    assert obs.shape[-1] == layout.dim
    for name, block in blocks.items():
        got = layout.get(obs, name)
        assert np.array_equal(got, block) and np.shares_memory(got, obs)
        assert torch.equal(layout.get(torch.as_tensor(obs), name), torch.as_tensor(block))
    assert np.array_equal(np.concatenate([layout.get(obs, n) for n in layout.names], axis=-1), obs)
    layout.require(*layout.names)
    with pytest.raises(StructPriorError):
        layout.require("".join(layout.names) + "?")


@fast(40)
@given(layout=layouts)
def test_layout_dict_round_trip(layout):
    back = ObsLayout.from_dict(through_json(layout.to_dict()))
    assert back == layout and back.slices == layout.slices


@st.composite
def snapshots(draw, n: int, batch: int | None):
    """A numpy Snapshot of one arm (batch None) or a torch one of ``batch`` arms, random values."""
    shape = () if batch is None else (batch,)
    vec = lambda k: draw(arrays(np.float64, (*shape, k), elements=st.floats(-10, 10)))  # noqa: E731
    if batch is None:
        t = draw(st.integers(0, 400))
    else:
        t = draw(arrays(np.int64, shape, elements=st.integers(0, 400)))
    snap = Snapshot(vec(n), vec(n), vec(3), vec(3), vec(3), t, vec(n))
    if batch is None:
        return snap
    return Snapshot(*(None if x is None else torch.as_tensor(x) for x in snap))


@fast(40)
@given(
    variant=st.sampled_from(list(VARIANT_FIELDS)),
    n=st.integers(1, 12),
    batch=st.none() | st.integers(1, 3),
    data=st.data(),
)
def test_observe_matches_its_layout(variant, n, batch, data):
    """observation_layout(cfg, n) describes observe's output: its dim, and each field read by name is the
    quantity the docs give it (method §6), for numpy (one arm) and torch (a batch) alike."""
    cfg = make_task(variant)
    snap = data.draw(snapshots(n, batch), label="snapshot")
    layout = observation_layout(cfg, n)
    obs = observe(cfg, snap)
    assert obs.shape == ((layout.dim,) if batch is None else (batch, layout.dim))
    asnp = lambda x: np.asarray(x, dtype=np.float32)  # noqa: E731
    obs = np.asarray(obs)
    snap_np = Snapshot(*(None if x is None else np.asarray(x) for x in snap))
    want = {"q": snap_np.q, "qd": snap_np.qd, "p_ee": snap_np.p_ee, "goal": snap_np.goal, "a_prev": snap_np.a_prev}
    t = np.asarray(snap_np.t, dtype=np.float64)[..., None]
    want["phase"] = t / cfg.reference_horizon
    ref = reference_point(snap_np.p0, snap_np.goal, t + 1, cfg.reference_horizon)
    want["ref_err"] = 100.0 * (ref - snap_np.p_ee)
    assert layout.names == tuple(f for f in VARIANT_FIELDS[variant] if f != "preview")  # preview: only with K > 0
    for name in layout.names:
        got = layout.get(obs, name)
        assert got.shape[-1] == layout.slice(name).stop - layout.slice(name).start
        np.testing.assert_allclose(got, asnp(want[name]), rtol=1e-6, atol=1e-5, err_msg=name)
