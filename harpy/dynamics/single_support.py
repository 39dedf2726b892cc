"""The single-support (SS) model, eq. (1): the stance foot pinned, 5 DOF, 4 actuated.

Derived exactly from the 7-DOF model rather than from a second URDF. With the stance foot
held at a point, the hip position is a function of q_s = q_e[2:], and

    q_e' = Phi(q_s) q_s',   Phi = [-J_r; I_5],   J_r = d(foot - hip)/dq_s,
    q_e'' = Phi q_s'' + [-dJ_r q_s'; 0],

so projecting eq. (2) on Phi (which annihilates the stance-foot force, J_f Phi = 0) gives

    D_s = Phi^T D_e Phi,   H_s = Phi^T (H_e - D_e[:, :2] dJ_f v_e),   B_s = Phi^T B_e.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from harpy.dynamics.integration import rk4_step
from harpy.dynamics.kernel import Kernel, KernelSymbols
from harpy.dynamics.symbolic import solve_spd
from harpy.dynamics.validation import vector


@dataclass(frozen=True)
class SingleSupportTerms:
    """D_s, H_s, B_s of eq. (1) at one state, with the embedding used to get them."""

    D_s: np.ndarray   # (5, 5)
    H_s: np.ndarray   # (5,)
    B_s: np.ndarray   # (5, 4)
    q_e: np.ndarray   # (7,)
    v_e: np.ndarray   # (7,)
    Phi: np.ndarray   # (7, 5)
    D_e: np.ndarray   # (7, 7)
    H_e: np.ndarray   # (7,)
    drift: np.ndarray  # (2,) stance-foot dJ v_e


class SingleSupportModel:
    """Harpy pinned at its ``stance`` foot; coordinates ``coordinate_names`` (q_e without
    the hip position)."""

    nq = 5

    def __init__(self, robot, stance: str):
        self.robot = robot
        self.stance = stance
        self.swing = next(f for f in robot.feet if f != stance)
        self.coordinate_names = robot.coordinate_names[2:]
        self._contact = robot.contacts((stance,))
        self._stance_id = robot.model.getFrameId(robot.foot_frames[stance])
        self._basis = np.vstack([np.zeros((2, self.nq)), np.eye(self.nq)])

    def embed(self, q_s: np.ndarray, v_s: np.ndarray | None = None,
              stance_position: tuple[float, float] = (0.0, 0.0)
              ) -> tuple[np.ndarray, np.ndarray]:
        """The 7-DOF state with the stance foot at ``stance_position`` (x, z) and at rest."""
        q_e = self._configuration(vector(q_s, self.nq, "q_s"),
                                  np.asarray(stance_position, dtype=float))
        if v_s is None:
            return q_e, np.zeros(7)
        return q_e, self._basis_at(q_e) @ vector(v_s, self.nq, "v_s")

    def _configuration(self, q_s: np.ndarray, stance_position: np.ndarray) -> np.ndarray:
        """q_e of ``embed``, unchecked."""
        q_e = np.empty(7)
        q_e[:2], q_e[2:] = 0.0, q_s
        q_e[:2] = stance_position - self.robot._foot_position(q_e, self._stance_id)
        return q_e

    def basis(self, q_e: np.ndarray) -> np.ndarray:
        """Phi = d q_e / d q_s, (7, 5), at a 7-DOF configuration with the stance foot down."""
        return self._basis_at(vector(q_e, 7, "q_e"))

    def _basis_at(self, q_e: np.ndarray) -> np.ndarray:
        basis = self._basis.copy()
        basis[:2] = -self.robot._foot_jacobian(q_e, self._stance_id)[:, 2:]
        return basis

    def terms(self, q_s: np.ndarray, v_s: np.ndarray) -> SingleSupportTerms:
        q_e, _ = self.embed(q_s)
        Phi = self.basis(q_e)
        v_e = Phi @ vector(v_s, self.nq, "v_s")
        D_e = self.robot.mass_matrix(q_e)
        H_e = self.robot.bias(q_e, v_e)
        drift = self.robot.foot_drift(q_e, v_e, self.stance)
        return SingleSupportTerms(
            D_s=Phi.T @ D_e @ Phi, H_s=Phi.T @ (H_e - D_e[:, :2] @ drift),
            B_s=Phi.T @ self.robot.actuation_matrix(), q_e=q_e, v_e=v_e, Phi=Phi,
            D_e=D_e, H_e=H_e, drift=drift)

    def mass_matrix(self, q_s: np.ndarray) -> np.ndarray:
        """D_s(q_s), (5, 5)."""
        return self.terms(q_s, np.zeros(self.nq)).D_s

    def bias(self, q_s: np.ndarray, v_s: np.ndarray) -> np.ndarray:
        """H_s(q_s, v_s), (5,)."""
        return self.terms(q_s, v_s).H_s

    def actuation_matrix(self) -> np.ndarray:
        """B_s, (5, 4): constant, since the hip rows of B_e are zero."""
        return self.robot.actuation_matrix()[2:]

    def forward_dynamics(self, q_s: np.ndarray, v_s: np.ndarray, u: np.ndarray,
                         torso_force: np.ndarray | None = None,
                         stance_position: tuple[float, float] = (0.0, 0.0),
                         thrust: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """q_s'' of eq. (1) and the stance force (tangential, normal) in N; ``torso_force``
        is an optional world force (x, z) in N at the torso COM (a push), ``thrust`` (N)
        along the torso axis.

        Computed as the 7-DOF dynamics with the stance foot held (one Pinocchio call),
        which equals D_s^-1 (B_s u - H_s) (a test checks it) at a fraction of the cost.
        """
        q_e, v_e = self.embed(q_s, v_s, stance_position)
        tau = np.zeros(7)
        tau[self.robot.actuated_indices] = vector(u, 4, "u")
        if torso_force is not None:
            tau += self.robot.torso_force_map(q_e) @ vector(torso_force, 2, "torso_force")
        if thrust != 0.0:
            tau += self.robot.thrust_map(q_e) * thrust
        result = self._contact.dynamics(q_e, v_e, tau)
        return result.a[2:], result.forces[self.stance]

    def torso_impulse(self, q_s: np.ndarray, v_s: np.ndarray, impulse: np.ndarray
                      ) -> np.ndarray:
        """v_s after an impulse (x, z) in N s at the torso COM, the stance foot held:
        D_s (v+ - v-) = Phi^T J_torso^T impulse."""
        q_e, _ = self.embed(q_s)
        D_s = self.mass_matrix(q_s)
        generalized = self.basis(q_e).T @ self.robot.torso_force_map(q_e) @ vector(
            impulse, 2, "impulse")
        return vector(v_s, self.nq, "v_s") + np.linalg.solve(D_s, generalized)

    def stance_force(self, q_s: np.ndarray, v_s: np.ndarray, u: np.ndarray,
                     a_s: np.ndarray | None = None) -> np.ndarray:
        """Ground force on the stance foot (tangential, normal), N: the hip rows of eq. (2),
        where the foot Jacobian's hip block is the identity."""
        terms = self.terms(q_s, v_s)
        u = vector(u, 4, "u")
        if a_s is None:
            a_s = np.linalg.solve(terms.D_s, terms.B_s @ u - terms.H_s)
        a_e = terms.Phi @ a_s
        a_e[:2] -= terms.drift
        return (terms.D_e @ a_e + terms.H_e)[:2]

    def energy(self, q_s: np.ndarray, v_s: np.ndarray):
        """Kinetic and potential energy (J) of the pinned robot, stance foot at z = 0."""
        return self.robot.energy(*self.embed(q_s, v_s))

    def swing_foot_position(self, q_s: np.ndarray) -> np.ndarray:
        """(x, z) of the swing foot relative to the stance foot (m)."""
        q_e, _ = self.embed(q_s)
        return self.robot.foot_position(q_e, self.swing)

    def symbolic_terms(self, q_s: ca.SX, v_s: ca.SX) -> SingleSupportTerms:
        """``terms`` in CasADi symbols, the stance foot at the origin, from the transcription
        of the same ``pin.Model`` (``robot.symbolic()``)."""
        sym = self.robot.symbolic()
        q_e = self._symbolic_configuration(q_s)
        Phi = self._symbolic_basis(q_e)
        v_e = Phi @ v_s
        D_e, H_e = sym.mass_matrix(q_e), sym.bias(q_e, v_e)
        drift = sym.foot_drift[self.stance](q_e, v_e)
        return SingleSupportTerms(
            D_s=Phi.T @ D_e @ Phi, H_s=Phi.T @ (H_e - D_e[:, :2] @ drift),
            B_s=Phi.T @ ca.DM(self.robot.actuation_matrix()), q_e=q_e, v_e=v_e, Phi=Phi,
            D_e=D_e, H_e=H_e, drift=drift)

    def _symbolic_configuration(self, q_s: ca.SX) -> ca.SX:
        """q_e with the stance foot at the origin."""
        foot = self.robot.symbolic().foot_position[self.stance]
        return ca.vertcat(-foot(ca.vertcat(0.0, 0.0, q_s)), q_s)

    def _symbolic_basis(self, q_e: ca.SX) -> ca.SX:
        """Phi = d q_e / d q_s = [-J_r; I_5]."""
        jacobian = self.robot.symbolic().foot_jacobian[self.stance](q_e)
        return ca.vertcat(-jacobian[:, 2:], ca.SX.eye(self.nq))

    def steps_kernel(self, steps: int) -> Kernel:
        """``steps`` RK4 steps of eq. (1) with the inputs held, as one CasADi evaluation:
        ``(q_s, v_s, u, push, thrust, h, inertia) -> (q_s, v_s after each step of h s
        (steps, 5), the stance force at each step's start (steps, 2; N, tangential and
        normal), the swing-foot
        height above the stance foot at the start and after each step (steps + 1,; m),
        q_e and v_e after the last step with the stance foot at the origin)``; ``push`` is
        a world force (x, z) in N at the torso COM, ``thrust`` (N) along the torso axis.
        Made once per robot."""
        return self.robot.kernel(("pinned_steps", self.stance, steps),
                                 lambda: self.steps_symbols(steps))

    def steps_symbols(self, steps: int) -> KernelSymbols:
        """The symbols of ``steps_kernel`` (a rollout composes them with a controller's)."""
        sym = self.robot.symbolic()
        q_s, v_s = ca.SX.sym("q_s", self.nq), ca.SX.sym("v_s", self.nq)
        u, push, h = ca.SX.sym("u", 4), ca.SX.sym("push", 2), ca.SX.sym("h")
        thrust = ca.SX.sym("thrust")
        B_e = ca.DM(self.robot.actuation_matrix())

        def dynamics(q_s, v_s):
            terms = self.symbolic_terms(q_s, v_s)
            tau = (B_e @ u + sym.torso_force_map(terms.q_e) @ push
                   + sym.thrust_map(terms.q_e) * thrust)
            a_s = solve_spd(terms.D_s, terms.Phi.T @ tau - terms.H_s)
            a_e = terms.Phi @ a_s - ca.vertcat(terms.drift, ca.SX.zeros(self.nq))
            # The hip rows of eq. (2), where the foot Jacobian's hip block is the identity.
            return a_s, (terms.D_e @ a_e + terms.H_e - tau)[:2]

        def swing_height(q_s):
            return sym.foot_position[self.swing](self._symbolic_configuration(q_s))[1]

        q, v, forces, heights = q_s, v_s, [], [swing_height(q_s)]
        positions, velocities = [], []
        for _ in range(steps):
            a0, force = dynamics(q, v)
            q, v = rk4_step(q, v, h, lambda q, v: dynamics(q, v)[0], a0=a0)
            forces.append(force)
            heights.append(swing_height(q))
            positions.append(q)
            velocities.append(v)
        q_e = self._symbolic_configuration(q)
        # Steps along the rows: a matrix even for one step.
        return KernelSymbols([q_s, v_s, u, push, thrust, h, sym.inertia],
                             [ca.horzcat(*positions).T, ca.horzcat(*velocities).T,
                              ca.horzcat(*forces).T, ca.vertcat(*heights), q_e,
                              self._symbolic_basis(q_e) @ v],
                             ["q_s", "v_s", "u", "push", "thrust", "h", "inertia"],
                             ["q_s", "v_s", "force", "swing_height", "q_e", "v_e"])
