"""The variable-length inverted pendulum (VLIP) equivalent of single support (section II-E).

The VLIP is a point mass m_v (the robot's mass) at the COM on a massless leg of length
``l = |p_com - p_stance|`` pivoting at the stance foot, driven along its length by a force
u_v (N, positive pushes the COM away from the foot).

Upsilon maps u_v to joint torques by virtual work: the joints must do the work the leg force
does, ``u^T dq_b = u_v dl``, so ``u = (dl/dq_b)^T u_v`` with the torso angle held (its
contribution is taken as zero, as in the paper). This is the paper's mapping with the exact
gradient ``dl/dq_b = (p_x dp_x/dq_b + p_z dp_z/dq_b) / l``; the paper writes the same map
with the reaction sign convention (``u^T dq_b + u_v dl = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class VlipTerms:
    """VLIP quantities at one state of the 7-DOF model."""

    length: float        # l, m
    length_rate: float   # dl/dt, m/s
    angle: float         # leg angle from the vertical, positive with the COM ahead (+x), rad
    angle_rate: float    # rad/s
    dl_dq: np.ndarray    # (7,) gradient of l; zero on the hip position
    dl_dq_b: np.ndarray  # (4,) gradient on the actuated joints, in B_e column order
    com_from_foot: np.ndarray  # (2,) COM minus stance foot (x, z), m
    com_jacobian: np.ndarray   # (2, 7) d(COM x, z)/dq


def vlip_terms(robot, q: np.ndarray, v: np.ndarray, stance: str) -> VlipTerms:
    com_from_foot = robot.com(q) - robot.foot_position(q, stance)
    com_jacobian = robot.com_jacobian(q)
    jacobian = com_jacobian - robot.foot_jacobian(q, stance)
    length = float(np.hypot(*com_from_foot))
    dl_dq = com_from_foot @ jacobian / length
    velocity = jacobian @ v
    x, z = com_from_foot
    angle_rate = (z * velocity[0] - x * velocity[1]) / length**2
    return VlipTerms(
        length=length, length_rate=float(dl_dq @ v), angle=float(np.arctan2(x, z)),
        angle_rate=float(angle_rate), dl_dq=dl_dq,
        dl_dq_b=robot.actuation_matrix().T @ dl_dq, com_from_foot=com_from_foot,
        com_jacobian=com_jacobian)


def symbolic_vlip_terms(robot, q: ca.SX, v: ca.SX, stance: str) -> VlipTerms:
    """``vlip_terms`` in CasADi symbols, from the transcription ``robot.symbolic()``."""
    sym = robot.symbolic()
    com_from_foot = sym.com(q) - sym.foot_position[stance](q)
    com_jacobian = sym.com_jacobian(q)
    jacobian = com_jacobian - sym.foot_jacobian[stance](q)
    x, z = com_from_foot[0], com_from_foot[1]
    length = ca.sqrt(x**2 + z**2)
    dl_dq = (com_from_foot.T @ jacobian / length).T
    velocity = jacobian @ v
    return VlipTerms(
        length=length, length_rate=dl_dq.T @ v, angle=ca.atan2(x, z),
        angle_rate=(z * velocity[0] - x * velocity[1]) / length**2, dl_dq=dl_dq,
        dl_dq_b=ca.DM(robot.actuation_matrix()).T @ dl_dq, com_from_foot=com_from_foot,
        com_jacobian=com_jacobian)


def vlip_joint_torques(robot, q: np.ndarray, stance: str, u_v: float) -> np.ndarray:
    """Upsilon(u_v, q): joint torques (N m, B_e column order) equivalent to the VLIP force."""
    return vlip_terms(robot, q, np.zeros(robot.nq), stance).dl_dq_b * float(u_v)
