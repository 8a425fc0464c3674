"""Pinocchio kinematics of a registered arm's chain: FK and the positional Jacobian.

The full URDF model is reduced to the chain's joints (others locked at 0: grippers, mimics), so
``q`` is always the chain's N joint angles in chain order.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from structprior.chain import Chain


class PinocchioArm:
    """Model (immutable) and Data (scratch) of the chain; not thread-safe."""

    def __init__(self, urdf: str, chain: Chain):
        full = pin.buildModelFromUrdf(str(urdf))
        keep = set(chain.names)
        lock = [full.getJointId(n) for n in full.names[1:] if n not in keep]
        self.model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        order = [self.model.names[i] for i in range(1, self.model.njoints)]
        if order != list(chain.names):
            raise ValueError(f"Pinocchio joint order {order} differs from the chain's {list(chain.names)}")
        self.data = self.model.createData()
        self.ee_frame = self.model.getFrameId(chain.ee)
        self.n = chain.n

    def fk(self, q: np.ndarray) -> np.ndarray:
        """End-effector position (m) in the URDF root frame."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.ee_frame].translation.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """3×N positional Jacobian of the end-effector, world-aligned."""
        J = pin.computeFrameJacobian(
            self.model, self.data, np.asarray(q, dtype=float), self.ee_frame, pin.LOCAL_WORLD_ALIGNED
        )
        return J[:3].copy()
