"""The robot registry: one frozen :class:`RobotSpec` per supported arm.

``robots.get("iiwa")`` → spec. The iiwa URDF and meshes live in this folder (a byte-identical
copy of pybullet_data's ``kuka_iiwa/model.urdf``, the model the paper's PyBullet runs load);
Panda and UR5 come from the installed ``example-robot-data`` package, whose mesh URIs are
``package://example-robot-data/...`` and resolve against :func:`example_robot_data_share`.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from functools import cache
from pathlib import Path

HERE = Path(__file__).resolve().parent


@dataclass(frozen=True)
class RobotSpec:
    """What the task and the prior need to know about a registered arm (SPEC §1, §6)."""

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
        workspace_scale=1.2,  # the paper's constant (SPEC §3)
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


def names() -> tuple[str, ...]:
    return tuple(_FACTORIES)


def get(name: str) -> RobotSpec:
    """The spec of a registered robot; an unknown name lists the known ones."""
    try:
        factory = _FACTORIES[name]
    except KeyError:
        raise UnknownRobotError(f"unknown robot '{name}'; known robots: {', '.join(names())}") from None
    return factory()
