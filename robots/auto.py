"""Any serial-arm URDF becomes a robot: derive a :class:`~robots.RobotSpec` from the file alone.

The registry (``robots.get``) hand-tunes three arms; :func:`derive_spec` computes the same fields for
any URDF so that a new arm needs no code. :func:`resolve` is the one entry point for a "robot"
argument: a registered name, a registered robot's URDF, or any other URDF path. Every rule below is
deterministic (fixed seeds), so the same file always gives the same spec.

Kinematics use pinocchio on the *sanitised* URDF text (the safe parser of :mod:`structprior.urdf`),
through :class:`structprior.kinematics.PinocchioArm` (the model the envs use), so positions are in
the URDF root frame, as in PyBullet with a fixed base.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import robots
from robots import RobotSpec, check_box_order, coerce_field
from structprior.chain import Chain, extract_chain
from structprior.errors import StructPriorError
from structprior.prior import chain_reach
from structprior.urdf import check_urdf_xml, read_urdf_bytes

if TYPE_CHECKING:
    from structprior.kinematics import PinocchioArm

SEED = 0
HOME_SIGMA_MIN = 0.10  # σ_d(J_pos) ≥ 10 % of the chain reach (the registered homes give 19–22 %)
NUDGE_SCALES = (0.05, 0.1, 0.2, 0.35, 0.5)  # fractions of each joint's half range, tried in order
NUDGE_TRIES = 64  # seeded candidates per scale
RANK_SAMPLES = 32  # seeded poses that measure how many directions the end-effector can move in
RANK_TOL = 1e-6  # m/rad; smaller singular values count as zero
VELOCITY_CAP = 1.5  # rad/s, the registry's (and the paper's) a_max
BOX_SAMPLES = 4096  # uniform in-limits configurations whose FK defines the workspace
BOX_PERCENTILES = ((25, 75), (20, 80), (15, 85), (10, 90))  # per-axis, widened until the share holds
BOX_MIN_SHARE = 0.05  # of all samples must land in the box and ≥ MIN_TARGET_DISTANCE from home
MIN_TARGET_DISTANCE = 0.10  # m, the task's TaskConfig.min_target_distance
BOX_MIN_THICKNESS = 0.01  # m; a planar arm's flat axis is padded to this so low < high
BOX_DECIMALS = 4  # box corners rounded outward to 0.1 mm, for a readable config.json
MIN_EXTENT = 1e-3  # m; an end-effector that moves less than this is a zero-length chain
OVERRIDABLE = ("home", "velocity_bound", "target_low", "target_high", "workspace_scale", "package_dirs")


def derive_spec(
    urdf: str | Path, /, *, ee: str | None = None, base: str | None = None, name: str | None = None, **overrides
) -> RobotSpec:
    """A task-ready spec for a serial-arm URDF; ``overrides`` (any RobotSpec field) replace derived values.

    Rules: see the module constants and :func:`derive_home`, :func:`derive_box`,
    :func:`derive_velocity_bound`, :func:`find_package_dirs`. A URDF that cannot become a tracking task
    raises a one-line :class:`StructPriorError` saying why.
    """
    path = Path(urdf).absolute()
    given = _coerce_overrides(overrides)
    chain = extract_chain(path, ee=ee, base=base)
    from structprior.kinematics import PinocchioArm  # lazy: `import robots` should not pay for pinocchio

    kin = PinocchioArm(path, chain)
    points = sample_workspace(kin, chain)
    home = given.get("home") or derive_home(kin, chain)
    _check_home(home, chain)
    low, high = _box(given, points, kin.fk(np.asarray(home)))
    spec = RobotSpec(
        name=coerce_field("name", name) if name is not None else path.stem,
        urdf=path,
        base=chain.base,
        ee=chain.ee,
        home=home,
        velocity_bound=given.get("velocity_bound", derive_velocity_bound(chain)),
        target_low=low,
        target_high=high,
        workspace_scale=given.get("workspace_scale"),
        package_dirs=given["package_dirs"] if "package_dirs" in given else find_package_dirs(path),
    )
    check_box_order(spec.target_low, spec.target_high)
    return spec


def _coerce_overrides(overrides: dict) -> dict:
    """Normalise override values; fields that derive_spec takes elsewhere, or no field at all, are refused."""
    for key in overrides:
        if key == "urdf":
            raise StructPriorError("override 'urdf' is not allowed; pass the URDF path itself instead")
        if key not in OVERRIDABLE:
            raise StructPriorError(f"unknown robot override '{key}'; allowed: name, ee, base, {', '.join(OVERRIDABLE)}")
    return {k: coerce_field(k, v) for k, v in overrides.items()}


def _box(given: dict, points: np.ndarray, home_ee: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The given corners, a derived box where one or both are missing."""
    if "target_low" in given and "target_high" in given:
        return given["target_low"], given["target_high"]
    low, high = derive_box(points, home_ee)
    return given.get("target_low", low), given.get("target_high", high)


def _check_home(home: tuple[float, ...], chain: Chain) -> None:
    if len(home) != chain.n:
        raise StructPriorError(
            f"home has {len(home)} values but the chain {chain.base} → {chain.ee} has {chain.n} joints; "
            f"give {chain.n} angles in chain order ({', '.join(chain.names)})"
        )
    bad = [
        f"{j.name}={v:g} not in [{j.lower:g}, {j.upper:g}]"
        for j, v in zip(chain.joints, home)
        if not j.lower - 1e-9 <= v <= j.upper + 1e-9
    ]
    if bad:
        raise StructPriorError(f"home is outside the joint limits ({'; '.join(bad)}); give an in-limits pose")


def check_spec(spec: RobotSpec) -> RobotSpec:
    """Validate every field of ``spec`` against its URDF's chain; returns the spec with normalised types."""
    spec = replace(spec, **{k: coerce_field(k, getattr(spec, k)) for k in spec.to_dict()})
    check_box_order(spec.target_low, spec.target_high)
    _check_home(spec.home, extract_chain(spec.urdf, ee=spec.ee, base=spec.base))
    return spec


def derive_home(kin: PinocchioArm, chain: Chain) -> tuple[float, ...]:
    """Mid-range pose, nudged (seeded, smallest perturbation scale first) until the arm is non-singular.

    Why: the midpoint of the limits is often a stretched-out singularity (iiwa: straight up, σ = 0),
    where a velocity policy has no authority along some direction. Conditioning is σ_d, the d-th
    singular value of J_pos, d = the rank the arm reaches anywhere (3 for a spatial arm, 2 for a planar
    one), so planar arms are not "always singular". At the first scale with a candidate whose
    σ_d ≥ HOME_SIGMA_MIN·reach, the best-conditioned candidate wins; if none ever does, the
    best-conditioned of all is kept.
    """
    d = task_dim(kin, chain)
    mid = np.array([0.0 if j.type == "continuous" else (j.lower + j.upper) / 2 for j in chain.joints])
    half = (chain.upper - chain.lower) / 2
    need = HOME_SIGMA_MIN * chain_reach(chain)
    best, best_s = mid, kin.singular_values(mid)[d - 1]
    noise = np.random.default_rng(SEED).uniform(-1.0, 1.0, (len(NUDGE_SCALES), NUDGE_TRIES, chain.n))
    for scale, block in zip(NUDGE_SCALES, noise):
        if best_s >= need:
            break
        cands = np.clip(mid + scale * half * block, chain.lower, chain.upper)
        s = [kin.singular_values(c)[d - 1] for c in cands]
        if max(s) > best_s:
            best, best_s = cands[int(np.argmax(s))], max(s)
    return tuple(float(v) for v in best)


def task_dim(kin: PinocchioArm, chain: Chain) -> int:
    """How many independent directions the end-effector can move in (max rank of J_pos over seeded poses)."""
    qs = np.random.default_rng(SEED).uniform(chain.lower, chain.upper, (RANK_SAMPLES, chain.n))
    d = max(int(np.sum(kin.singular_values(q) > RANK_TOL)) for q in qs)
    if d == 0:
        raise StructPriorError(f"no joint moves end-effector '{chain.ee}' (zero-length chain); pick another --ee")
    return d


def derive_velocity_bound(chain: Chain) -> float:
    """min(URDF velocity limits, 1.5 rad/s) when every chain joint has a positive finite one, else 1.5.

    Why: 1.5 rad/s is the registry's a_max, tuned for the task's 1/24 s control step; a slower arm's own
    limit wins so the policy never asks for more than the hardware allows. A missing or zero limit is
    "unspecified" in URDF practice, so it does not lower the bound.
    """
    v = [j.velocity for j in chain.joints]
    if all(x is not None and math.isfinite(x) and x > 0 for x in v):
        return float(min(min(v), VELOCITY_CAP))
    return VELOCITY_CAP


def sample_workspace(kin: PinocchioArm, chain: Chain) -> np.ndarray:
    """End-effector positions (BOX_SAMPLES×3, root frame) of seeded uniform in-limits configurations.

    The task draws its targets the same way, so a box holding a share s of these points accepts a
    fraction s of the task's target draws. A workspace under 1 mm across is a zero-length chain.
    """
    qs = np.random.default_rng(SEED).uniform(chain.lower, chain.upper, (BOX_SAMPLES, chain.n))
    points = np.array([kin.fk(q) for q in qs])
    if np.ptp(points, axis=0).max() < MIN_EXTENT:
        raise StructPriorError(
            f"end-effector '{chain.ee}' moves less than {MIN_EXTENT * 1000:g} mm over the joint range "
            "(zero-length chain); pick a link farther from the base with --ee"
        )
    return points


def derive_box(points: np.ndarray, home_ee: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-axis percentile box of the sampled workspace, widened until it holds enough far targets.

    Why: the central 25–75 % of each axis is well inside the reachable set (far from its boundary, where
    targets need stretched, near-singular poses), yet the task must find targets there that are at
    least 10 cm from the home position, so the box widens toward 10–90 % until ≥ 5 % of samples qualify.
    """
    far = np.linalg.norm(points - home_ee, axis=1) >= MIN_TARGET_DISTANCE
    for lo_p, hi_p in BOX_PERCENTILES:
        low, high = _thicken(*np.percentile(points, [lo_p, hi_p], axis=0))
        inside = np.all((points >= low) & (points <= high), axis=1) & far
        if inside.mean() >= BOX_MIN_SHARE:
            return tuple(float(v) for v in low), tuple(float(v) for v in high)
    raise StructPriorError(
        f"no target box holds {BOX_MIN_SHARE:.0%} of the reachable points {MIN_TARGET_DISTANCE:g} m from home; "
        "pass target_low/target_high"
    )


def _thicken(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pad flat axes (planar arms) to BOX_MIN_THICKNESS and round the corners outward."""
    pad = np.maximum(BOX_MIN_THICKNESS - (high - low), 0.0) / 2
    scale = 10.0**BOX_DECIMALS
    return np.floor((low - pad) * scale) / scale, np.ceil((high + pad) * scale) / scale


def find_package_dirs(urdf: str | Path) -> tuple[Path, ...]:
    """Directories that make the URDF's ``package://PKG/...`` URIs resolvable, then the URDF's own folder.

    Why: ROS resolves PKG through its package index, which we do not have; a package almost always
    lies above the URDF (``PKG/urdf/x.urdf``, or a share/ tree), so each PKG is looked up in the URDF's
    folder and its ancestors, nearest first. Only a real package counts, a ``PKG`` folder holding a
    ``package.xml`` (or one inside the URDF's own folder): the URDF names PKG, so without that rule
    ``package://home/...`` would open a whole ancestor tree to the mesh loaders (issue 10, class 1).
    A PKG found nowhere is skipped: meshes are optional here.
    """
    here = Path(urdf).absolute().parent
    found = []
    for pkg in _packages(urdf):
        hit = next((d for d in (here, *here.parents) if _is_package(d, pkg, here)), None)
        if hit is not None:
            found.append(hit)
    return tuple(dict.fromkeys([*found, here]))


def _is_package(d: Path, pkg: str, here: Path) -> bool:
    folder = d / pkg
    return folder.is_dir() and (d == here or (folder / "package.xml").is_file())


def _packages(urdf: str | Path) -> list[str]:
    """The PKG names of every ``package://PKG/...`` filename attribute, in document order."""
    root = check_urdf_xml(read_urdf_bytes(urdf), str(urdf))
    pkgs = []
    for el in root.iter():
        uri = el.get("filename") if isinstance(el.tag, str) else None
        if uri and uri.startswith("package://"):
            pkg = uri[len("package://") :].split("/", 1)[0]
            if pkg not in ("", ".", ".."):
                pkgs.append(pkg)
    return list(dict.fromkeys(pkgs))


def resolve(name_or_path: str | Path, **overrides) -> RobotSpec:
    """A robot argument → spec: registered name, registered URDF (its tuned spec), or any URDF (derived).

    ``overrides`` are RobotSpec fields (plus ``ee``/``base``); an ``ee``/``base`` that differs from a
    registered spec's re-derives the spec from the same URDF, keeping its name and package_dirs.
    """
    key = str(name_or_path)
    if key in robots.names():
        return _apply(robots.get(key), overrides)
    if key in robots.EXAMPLE_ARMS and not Path(key).is_file():
        return _apply(robots.example_arm(key), overrides)
    path = Path(key)
    if path.is_file():
        spec = registered_for(path)
        return derive_spec(path, **overrides) if spec is None else _apply(spec, overrides)
    known = ", ".join((*robots.names(), *robots.EXAMPLE_ARMS))
    raise StructPriorError(f"'{key}' is neither a URDF file nor a known robot ({known})")


def registered_for(path: Path) -> RobotSpec | None:
    """The registered spec whose URDF is ``path`` (after resolving links), if any."""
    for n in robots.names():
        try:
            spec = robots.get(n)
        except FileNotFoundError:  # example-robot-data missing: its arms cannot match
            continue
        if spec.urdf.resolve() == path.resolve():
            return spec
    return None


def _apply(spec: RobotSpec, overrides: dict) -> RobotSpec:
    """Overrides on a registered spec, validated; a different ee/base means a different chain → re-derive."""
    rest = dict(overrides)
    ee, base = rest.pop("ee", None) or spec.ee, rest.pop("base", None) or spec.base
    if (ee, base) != (spec.ee, spec.base):
        rest.setdefault("name", spec.name)
        rest.setdefault("package_dirs", spec.package_dirs)
        return derive_spec(spec.urdf, ee=ee, base=base, **rest)
    if not rest:
        return spec
    if "urdf" in rest:
        raise StructPriorError("override 'urdf' is not allowed; pass the URDF path itself instead")
    return check_spec(replace(spec, **{k: coerce_field(k, v) for k, v in rest.items()}))
