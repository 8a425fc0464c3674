"""The robot registry: one frozen :class:`RobotSpec` per supported arm.

``robots.get("iiwa")`` → spec. The iiwa URDF and meshes live in this folder (a byte-identical
copy of pybullet_data's ``kuka_iiwa/model.urdf``, the model the paper's PyBullet runs load);
Panda and UR5 come from the installed ``example-robot-data`` package, whose mesh URIs are
``package://example-robot-data/...`` and resolve against :func:`example_robot_data_share`.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from functools import cache
from pathlib import Path

from structprior.errors import StructPriorError

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class RobotSpec:
    """What the task and the prior need to know about a registered arm (method §1, §6)."""

    name: str
    urdf: Path
    base: str
    ee: str
    home: tuple[float, ...]  # chain-order joint angles, a bent (non-singular) pose
    velocity_bound: float  # a_max, rad/s
    target_low: tuple[float, float, float]  # target box, metres, base frame
    target_high: tuple[float, float, float]
    workspace_scale: float | None = None  # node-feature ρ scale; None → chain reach
    package_dirs: tuple[Path, ...] = ()  # roots that package:// URIs resolve against
    urdf_sha256: str | None = None  # the URDF file's sha256, pinned when a run records the spec

    def pinned(self) -> RobotSpec:
        """This spec with its URDF file's sha256 (what a run's config.json records)."""
        return replace(self, urdf_sha256=file_sha256(self.urdf))

    def check_pin(self) -> None:
        """Refuse (one line) a URDF that changed since the spec was pinned: a run would train on, or
        be scored on, another arm than the one it recorded."""
        if self.urdf_sha256 is None:
            return
        try:
            now = file_sha256(self.urdf)
        except OSError as exc:
            raise StructPriorError(f"robot {self.name}: cannot read its URDF {self.urdf} ({exc.strerror}); "
                                   "restore the file the run trained on") from None  # fmt: skip
        if now != self.urdf_sha256:
            raise StructPriorError(f"robot {self.name}: its URDF {self.urdf} changed since the run recorded it "
                                   f"(sha256 {self.urdf_sha256[:12]}… now {now[:12]}…); "
                                   "restore it, or start a new run")  # fmt: skip

    def to_dict(self) -> dict:
        """JSON-able copy (Paths → str, tuples → lists), so a run's config.json records the exact spec."""
        return {f.name: _jsonable(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping) -> RobotSpec:
        """Rebuild a spec written by :meth:`to_dict` without re-deriving it; bad input → one-line StructPriorError.

        Types and lengths are checked here; whether ``home`` fits the URDF's chain is
        :func:`robots.auto.check_spec`'s job (it needs the URDF file).
        """
        if not isinstance(d, Mapping):
            raise StructPriorError(f"a robot spec must be a JSON object, got {type(d).__name__}")
        known = [f.name for f in fields(cls)]
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise StructPriorError(f"unknown robot spec field(s) {', '.join(unknown)}; known: {', '.join(known)}")
        required = [k for k in known if k not in _OPTIONAL]
        missing = [k for k in required if k not in d]
        if missing:
            raise StructPriorError(f"robot spec lacks field(s) {', '.join(missing)}; re-save it with to_dict()")
        kw = {k: coerce_field(k, v) for k, v in d.items()}
        check_box_order(kw["target_low"], kw["target_high"])
        spec = cls(**kw)
        spec.check_pin()  # a pinned spec (a run's) is only good with the URDF it was pinned to
        return spec


_OPTIONAL = ("workspace_scale", "package_dirs", "urdf_sha256")
def file_sha256(path: Path) -> str:
    """sha256 of a regular file's bytes (a pipe or a device is refused: reading it could block)."""
    p = Path(path)
    if not p.is_file():
        raise StructPriorError(f"{p} is not a regular file")
    h = hashlib.sha256()
    with p.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _jsonable(value):
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    return value


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _numbers(field: str, value, length: int | None) -> tuple[float, ...]:
    ok = isinstance(value, Sequence) and not isinstance(value, str) and all(_is_number(v) for v in value)
    if not ok or (length is not None and len(value) != length) or len(value) == 0:
        want = f"{length} finite numbers" if length else "a non-empty list of finite numbers"
        raise StructPriorError(f"robot spec field '{field}' must be {want}, got {value!r}")
    return tuple(float(v) for v in value)


def _positive(field: str, value) -> float:
    if not _is_number(value) or value <= 0:
        raise StructPriorError(f"robot spec field '{field}' must be a finite number > 0, got {value!r}")
    return float(value)


def _text(field: str, value) -> str:
    if not isinstance(value, str) or not value:
        raise StructPriorError(f"robot spec field '{field}' must be a non-empty string, got {value!r}")
    return value


def _paths(field: str, value) -> tuple[Path, ...]:
    if isinstance(value, str | Path) or not isinstance(value, Sequence):
        raise StructPriorError(f"robot spec field '{field}' must be a list of directory paths, got {value!r}")
    return tuple(v if isinstance(v, Path) else Path(_text(field, v)) for v in value)


def coerce_field(field: str, value):
    """One field's value normalised to RobotSpec's types (lists → tuples, str → Path), or a one-line error.

    Shared by :meth:`RobotSpec.from_dict` and the overrides of :mod:`robots.auto`, so both accept the same input.
    """
    if field in ("name", "base", "ee"):
        return _text(field, value)
    if field == "urdf":
        return value if isinstance(value, Path) else Path(_text(field, value))
    if field == "home":
        return _numbers(field, value, None)
    if field in ("target_low", "target_high"):
        return _numbers(field, value, 3)
    if field == "velocity_bound":
        return _positive(field, value)
    if field == "workspace_scale":
        return None if value is None else _positive(field, value)
    if field == "package_dirs":
        return _paths(field, value)
    if field == "urdf_sha256":
        if value is None or (isinstance(value, str) and len(value) == 64 and set(value) <= set("0123456789abcdef")):
            return value
        raise StructPriorError(f"urdf_sha256 must be 64 hex digits or null, got {type(value).__name__}")
    raise StructPriorError(f"unknown robot spec field '{field}'; known: {', '.join(f.name for f in fields(RobotSpec))}")


def check_box_order(low: Sequence[float], high: Sequence[float]) -> None:
    """The target box must have positive extent on every axis."""
    if any(lo >= hi for lo, hi in zip(low, high)):
        raise StructPriorError(
            f"target box is empty: target_low {tuple(low)} must be below target_high {tuple(high)} on every axis"
        )


class UnknownRobotError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


@cache
def example_robot_data_share() -> Path:
    """``.../cmeel.prefix/share`` of the installed example-robot-data (holds ``example-robot-data/robots``)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise FileNotFoundError("example-robot-data is not installed; `pip install example-robot-data`") from None
    share = Path(dist.locate_file("cmeel.prefix/share"))
    if not (share / "example-robot-data" / "robots").is_dir():
        raise FileNotFoundError(f"example-robot-data robots not found under {share}")
    return share


def _erd(rel: str) -> Path:
    return example_robot_data_share() / "example-robot-data" / "robots" / rel


def _iiwa() -> RobotSpec:
    return RobotSpec(
        name="iiwa",
        urdf=HERE / "iiwa7.urdf",
        base="lbr_iiwa_link_0",
        ee="lbr_iiwa_link_7",
        home=(0.0, 0.6, 0.0, -1.3, 0.0, 1.2, 0.0),
        velocity_bound=1.5,
        target_low=(0.4, -0.25, 0.2),
        target_high=(0.8, 0.25, 0.6),
        workspace_scale=1.2,  # the paper's constant (method §3)
        package_dirs=(HERE,),
    )


def _panda() -> RobotSpec:
    return RobotSpec(
        name="panda",
        urdf=_erd("panda_description/urdf/panda.urdf"),
        base="panda_link0",
        ee="panda_hand",
        home=(0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785),
        velocity_bound=1.5,
        target_low=(0.3, -0.25, 0.2),
        target_high=(0.7, 0.25, 0.6),
        package_dirs=(example_robot_data_share(),),
    )


def _ur5() -> RobotSpec:
    return RobotSpec(
        name="ur5",
        urdf=_erd("ur_description/urdf/ur5_joint_limited_robot.urdf"),
        base="base_link",
        ee="tool0",
        home=(0.0, -1.9, 1.9, -1.57, -1.57, 0.0),
        velocity_bound=1.5,
        target_low=(0.2, -0.15, 0.2),
        target_high=(0.5, 0.35, 0.5),
        package_dirs=(example_robot_data_share(),),
    )


_FACTORIES = {"iiwa": _iiwa, "panda": _panda, "ur5": _ur5}

# More serial arms of example-robot-data, by name: (URDF under its robots/ folder, base, ee; None =
# the chain extraction's own choice). Their specs are derived from the file (robots.auto), not tuned.
EXAMPLE_ARMS = {
    "ur3": ("ur_description/urdf/ur3_robot.urdf", None, "tool0"),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", None, "tool0"),
    "so101": ("so_arm_description/urdf/so101.urdf", None, None),
    "tiago_arm": ("tiago_description/robots/tiago_no_hand.urdf", "torso_lift_link", "arm_tool_link"),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None, None),
    "z1": ("z1_description/urdf/z1.urdf", None, None),
    "kinova_j2s6s200": ("kinova_description/robots/kinova.urdf", None, "j2s6s200_end_effector"),
    "so100": ("so_arm_description/urdf/so100.urdf", None, None),
    "tiago_pro_left": ("tiago_pro_description/robots/tiago_pro.urdf", "torso_lift_link", "arm_left_tool_link"),
    "baxter_left": ("baxter_description/urdf/baxter.urdf", "torso", "left_hand_link"),
    "pr2_left": ("pr2_description/urdf/pr2.urdf", "torso_lift_link", "l_wrist_roll_link"),
    "talos_left_arm": ("talos_data/robots/talos_left_arm.urdf", None, None),
    "romeo_left": ("romeo_description/urdf/romeo.urdf", "torso", "l_wrist"),
}
# The arm sets of the evidence (issue 26), disjoint, with every near-duplicate pair inside one set
# (robots.similarity.NEAR_DUPLICATE; tests/test_arm_sets.py): "train" holds the arms a learner may
# train or be tuned on — TRAIN_ARMS, which the robot-agnostic recipes train on, and their
# near-duplicates (UR3 and UR10 are UR5 at another scale, TIAGo Pro's arm is iiwa-like, xArm7
# Panda-like), which are no evidence of transfer; "validation" is what choices are made on;
# "test" is kept for the final report of a result (each use logged in results/test_log.jsonl).
TRAIN_ARMS = ("iiwa", "panda", "ur5")
ARM_SETS = {
    "train": (*TRAIN_ARMS, "ur3", "ur10", "tiago_pro_left", "xarm7"),
    "validation": ("so101", "so100", "tiago_arm", "z1"),
    "test": ("kinova_j2s6s200", "baxter_left", "pr2_left", "talos_left_arm", "romeo_left"),
}
VALIDATION_ARMS, TEST_ARMS = ARM_SETS["validation"], ARM_SETS["test"]


def arm_set(name: str) -> str | None:
    """The set ("train", "validation", "test") a registered arm belongs to; None for any other arm."""
    return next((k for k, arms in ARM_SETS.items() if name in arms), None)


def example_arm(name: str) -> RobotSpec:
    """The derived spec of an :data:`EXAMPLE_ARMS` arm."""
    from robots.auto import derive_spec  # lazy: pinocchio

    rel, base, ee = EXAMPLE_ARMS[name]
    return derive_spec(_erd(rel), base=base, ee=ee, name=name)


def names() -> tuple[str, ...]:
    return tuple(_FACTORIES)


def get(name: str) -> RobotSpec:
    """The spec of a registered robot; an unknown name lists the known ones."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise UnknownRobotError(f"unknown robot '{name}'; known robots: {', '.join(names())}") from None
    return factory()


# auto needs RobotSpec defined first
from robots.auto import check_spec, derive_spec, find_package_dirs, registered_for, resolve  # noqa: E402

__all__ = [
    "ARM_SETS",
    "HERE",
    "RobotSpec",
    "TEST_ARMS",
    "TRAIN_ARMS",
    "VALIDATION_ARMS",
    "UnknownRobotError",
    "arm_set",
    "check_box_order",
    "check_spec",
    "coerce_field",
    "derive_spec",
    "example_robot_data_share",
    "find_package_dirs",
    "get",
    "names",
    "registered_for",
    "resolve",
]
