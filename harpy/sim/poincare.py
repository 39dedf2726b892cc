"""Poincare analysis of the closed-loop walk on the section "end of double support".

At the end of DS both feet are on the ground and at rest, so a section state is fixed by
seven numbers z = (hip x, hip z, torso pitch, their three rates, rear-foot x), canonical
labels with the stance foot at the origin; the legs follow by inverse kinematics and from
J v = 0. P(z) is one step of the hybrid simulator (SS, impact, relabel, DS). Its fixed point
is found by Newton's method and its Jacobian by central differences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harpy.dynamics.robot import CANONICAL_STANCE, CANONICAL_SWING
from harpy.errors import SolverError

SECTION_COORDINATES = ("hip_x", "hip_z", "torso_pitch", "hip_x_rate", "hip_z_rate",
                       "torso_pitch_rate", "rear_foot_x")


def section_coordinates(robot, q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of a canonical DS-end state."""
    rear = robot.foot_position(q, CANONICAL_SWING)[0]
    return np.concatenate([q[:3], v[:3], [rear]])


def section_state(robot, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The canonical state (q, v) of section coordinates z: feet down and at rest."""
    q = robot.configuration_from_feet(
        hip=(z[0], z[1]), torso_pitch=z[2],
        feet={CANONICAL_STANCE: (0.0, 0.0), CANONICAL_SWING: (z[6], 0.0)})
    return q, robot.velocity_with_feet_at_rest(q, z[3:6])


@dataclass(frozen=True)
class PoincareResult:
    fixed_point: np.ndarray      # z*
    jacobian: np.ndarray         # dP/dz at z*
    eigenvalues: np.ndarray      # sorted by decreasing magnitude
    newton_iterations: int
    residual: float              # |P(z*) - z*|
    distance_to_gait: float      # |z* - z(x_s0)|

    @property
    def spectral_radius(self) -> float:
        return float(np.abs(self.eigenvalues).max())

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0


class PoincareMap:
    """P: z -> z' through one step of ``simulator`` (a HybridSimulator)."""

    # Perturbation sizes for the central differences: m, m, rad, m/s, m/s, rad/s, m.
    STEPS = np.array([1e-5, 1e-5, 1e-5, 1e-4, 1e-4, 1e-4, 1e-5])

    def __init__(self, simulator):
        self.simulator = simulator
        self.robot = simulator.robot

    def __call__(self, z: np.ndarray) -> np.ndarray:
        q, v = section_state(self.robot, z)
        log = self.simulator.run(1, q, v)
        if log.fell:
            raise SolverError(f"the walk fell during the Poincare map: {log.fall_reason}")
        return section_coordinates(self.robot, *log.section_states[-1])

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        columns = []
        for i, step in enumerate(self.STEPS):
            dz = np.zeros(7)
            dz[i] = step
            columns.append((self(z + dz) - self(z - dz)) / (2 * step))
        return np.column_stack(columns)

    # |P(z) - z| at which Newton stops. With the DS MPC, P is a staircase at the scale of
    # its commands' resolution (mpc.input_resolution, 1e-8 N m and N): measured on the
    # default gait, P moves by up to 2e-9 to 5e-9 off its smooth part, so a tighter
    # tolerance is met only by chance.
    TOLERANCE = 1e-7

    def analyse(self, z0: np.ndarray | None = None, tolerance: float = TOLERANCE,
                max_iterations: int = 8) -> PoincareResult:
        """Fixed point by Newton from ``z0`` (default: the gait's x_s0), and the spectrum."""
        gait = self.simulator.gait
        z_gait = section_coordinates(self.robot, gait.q0, gait.v0)
        z = z_gait.copy() if z0 is None else np.asarray(z0, dtype=float)
        jacobian = self.jacobian(z)
        residual = self(z) - z
        iterations = 0
        while np.linalg.norm(residual) >= tolerance:
            if iterations == max_iterations:
                raise SolverError(f"Newton's method found no fixed point in {max_iterations}"
                                  f" iterations (|P(z) - z| = {np.linalg.norm(residual):.2e})")
            z = z - np.linalg.solve(jacobian - np.eye(7), residual)
            jacobian = self.jacobian(z)
            residual = self(z) - z
            iterations += 1
        eigenvalues = np.linalg.eigvals(jacobian)
        order = np.argsort(-np.abs(eigenvalues))
        return PoincareResult(fixed_point=z, jacobian=jacobian, eigenvalues=eigenvalues[order],
                              newton_iterations=iterations,
                              residual=float(np.linalg.norm(residual)),
                              distance_to_gait=float(np.linalg.norm(z - z_gait)))
