"""Pinocchio kinematics of a chain: end-effector FK, positional Jacobian, its singular values.

The full URDF model — parsed by structprior's safe reader (no DOCTYPE, no entities) — is reduced
to the chain's joints (others locked at 0: grippers, mimics), so ``q`` is always the chain's N
joint angles in chain order; continuous joints, which Pinocchio stores as (cos, sin), take an
angle like any revolute joint. Positions are in the URDF root frame (PyBullet's with a fixed base).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
from lxml import etree

from structprior.chain import Chain
from structprior.errors import StructPriorError
from structprior.urdf import check_urdf_xml, read_urdf_bytes


class PinocchioArm:
    """Model (immutable) and Data (scratch) of the chain; not thread-safe."""

    def __init__(self, urdf: str | Path, chain: Chain):
        xml = etree.tostring(check_urdf_xml(read_urdf_bytes(Path(urdf)), str(urdf)), encoding="unicode")
        try:
            full = pin.buildModelFromXML(xml)
        except Exception as exc:  # pinocchio raises RuntimeError/ValueError on models yourdfpy accepted
            raise StructPriorError(f"pinocchio cannot build {urdf}: {exc}".splitlines()[0]) from None
        lock = [full.getJointId(n) for n in full.names[1:] if n not in set(chain.names)]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        order = list(self.model.names[1:])
        if order != list(chain.names):
            raise StructPriorError(f"pinocchio's joint order {order} differs from the chain's {list(chain.names)}")
        self.data = self.model.createData()
        self.ee_frame = self.model.getFrameId(chain.ee)
        self.n = chain.n
        self._slots = [(j.idx_q, j.nq) for j in self.model.joints[1:]]
        self._plain = all(nq == 1 for _, nq in self._slots)

    def config(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration vector of N chain angles (continuous joints → cos, sin)."""
        q = np.asarray(q, dtype=float)
        if self._plain:
            return q
        x = np.empty(self.model.nq)
        for qi, (iq, nq) in zip(q, self._slots):
            x[iq : iq + nq] = (math.cos(qi), math.sin(qi)) if nq == 2 else (qi,)
        return x

    def fk(self, q: np.ndarray) -> np.ndarray:
        """End-effector position (m) in the URDF root frame."""
        pin.framesForwardKinematics(self.model, self.data, self.config(q))
        return self.data.oMf[self.ee_frame].translation.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """3×N positional Jacobian of the end-effector, world-aligned."""
        J = pin.computeFrameJacobian(self.model, self.data, self.config(q), self.ee_frame, pin.LOCAL_WORLD_ALIGNED)
        return J[:3].copy()

    def singular_values(self, q: np.ndarray) -> np.ndarray:
        """Singular values of the positional Jacobian (m/rad), largest first."""
        return np.linalg.svd(self.jacobian(q), compute_uv=False)
