"""Leg inverse kinematics and projection of a state onto its contacts."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from harpy.dynamics.contact import PointContacts
from harpy.errors import InputError
from harpy.params import BodyParameters


def leg_inverse_kinematics(body: BodyParameters, foot_from_hip: np.ndarray,
                           torso_pitch: float) -> tuple[float, float]:
    """(hip, knee) angles (rad) that put the foot at ``foot_from_hip`` = (dx, dz), m,
    relative to the hip, with the knee bent forward (knee angle >= 0).

    A link at absolute angle phi points along (-sin phi, -cos phi) (rotation about +y).
    """
    l1, l2 = body.l_1, body.tibia_length
    dx, dz = float(foot_from_hip[0]), float(foot_from_hip[1])
    distance = np.hypot(dx, dz)
    if not abs(l1 - l2) <= distance <= l1 + l2:
        raise InputError(f"foot at {distance:.3f} m from the hip is out of reach: the leg"
                         f" spans {abs(l1 - l2):.3f} to {l1 + l2:.3f} m")
    cos_knee = (distance**2 - l1**2 - l2**2) / (2.0 * l1 * l2)
    knee = float(np.arccos(np.clip(cos_knee, -1.0, 1.0)))
    foot_angle = np.arctan2(-dx, -dz)
    femur_absolute = foot_angle - np.arctan2(l2 * np.sin(knee), l1 + l2 * np.cos(knee))
    return float(femur_absolute - torso_pitch), knee


# Gauss-Newton steps of a projection onto the contacts: from a step's drift the first
# leaves ~1e-16 m, so the others change round-off only.
PROJECTION_STEPS = 3


def project_on_contacts(model: pin.Model, contacts: PointContacts, q: np.ndarray,
                        v: np.ndarray, anchors: dict[str, np.ndarray],
                        iterations: int = PROJECTION_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """The state closest to (q, v) with every contact point at its anchor (keyed by the
    contact labels) and at rest.

    Positions: Gauss-Newton steps of least norm. Velocities: the inelastic impact map,
    which is the kinetic-energy-metric projection onto ``J v = 0``.
    """
    target = np.hstack([anchors[label] for label in contacts.labels])
    for _ in range(iterations):
        residual = np.hstack(list(contacts.positions(q).values())) - target
        if np.max(np.abs(residual)) < 1e-14:
            break
        # The least-norm step, J^T (J J^T)^-1 r: J has full row rank with both legs bent.
        jacobian = contacts.jacobian(q)
        step = jacobian.T @ np.linalg.solve(jacobian @ jacobian.T, -residual)
        q = pin.integrate(model, q, step)
    return q, contacts.impact(q, v).v_plus
