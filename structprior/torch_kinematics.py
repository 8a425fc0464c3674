"""Batched, differentiable kinematics of a chain in torch (pytorch-kinematics), in the URDF root frame.

pytorch-kinematics computes in the chain's base frame; PyBullet, pinocchio (:mod:`structprior.kinematics`)
and the robot specs use the URDF root frame. :class:`TorchArm` applies the base's pose in the root
frame (every joint between root and base at 0, as PyBullet holds them), so all agree. Used by the
kinematic twin (``envs.kinematic_env``) and the robot-agnostic observation (:mod:`structprior.universal`).
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytorch_kinematics as pk
import torch
from lxml import etree

from structprior.urdf import check_urdf_xml, read_urdf_bytes


def kinematic_urdf(path: str | Path) -> bytes:
    """The URDF's links and joints only: pytorch-kinematics' parser fails on some ``<transmission>``
    blocks (PR2's), and transmissions, Gazebo tags and the like carry no kinematics."""
    root = check_urdf_xml(read_urdf_bytes(path), str(path))
    for el in [el for el in root if el.tag not in ("link", "joint", "material")]:
        root.remove(el)
    return etree.tostring(root)


def base_pose(urdf: str | Path, base: str, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """(R, t) of link ``base`` in the URDF's root frame with every joint at 0 (identity at the root)."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        tree = pk.build_chain_from_urdf(kinematic_urdf(urdf)).to(dtype=dtype)
        frames = tree.forward_kinematics(torch.zeros(1, len(tree.get_joint_parameter_names()), dtype=dtype))
    m = frames[base].get_matrix()[0] if base in frames else torch.eye(4, dtype=dtype)
    return m[:3, :3], m[:3, 3]


class TorchArm:
    """``TorchArm(urdf, base, ee)``: ``fk(q)`` (B, 3) and ``jacobian(q)`` (B, 3, N), root frame."""

    def __init__(self, urdf: str | Path, base: str, ee: str, device="cpu", dtype=torch.float32):
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            chain = pk.build_serial_chain_from_urdf(kinematic_urdf(urdf), end_link_name=ee, root_link_name=base)
        self.chain = chain.to(dtype=dtype, device=device)
        self.names = list(self.chain.get_joint_parameter_names())
        self.ee_frame = int(self.chain.get_frame_indices(ee)[0])
        R, t = base_pose(urdf, base)
        self.R, self.t = R.to(device=device, dtype=dtype), t.to(device=device, dtype=dtype)

    def fk(self, q: torch.Tensor) -> torch.Tensor:
        return self.chain.forward_kinematics_tensor(q)[self.ee_frame, :, :3, 3] @ self.R.T + self.t

    def jacobian(self, q: torch.Tensor) -> torch.Tensor:
        """∂p_ee/∂q (B, 3, N): the positional rows of the geometric Jacobian, rotated to the root frame."""
        return self.R @ self.chain.jacobian(q)[:, :3]
