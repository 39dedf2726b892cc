"""The double-support model in minimal coordinates, symbolic (CasADi), for optimisation.

With both feet held on the ground the planar robot has 3 degrees of freedom; p = (hip x,
hip z, torso pitch) with the stance foot (canonical right) at the origin and the rear foot
at (rear_x, 0), the legs by knee-forward inverse kinematics. The DAE of eq. (6) on this
manifold is an ODE in (p, p'):

    (Phi^T D Phi) p'' = Phi^T (B u + thrust_map F_th - H - D Phi' p'),
    J^T lambda = D q'' - (B u + thrust_map F_th - H),

Phi = dq/dp. On the manifold J q' = 0 exactly, so the damping term of eq. (5) vanishes.
"""

from __future__ import annotations

import casadi as ca

from harpy.dynamics.integration import rk4_step
from harpy.dynamics.robot import CANONICAL_STANCE, CANONICAL_SWING
from harpy.dynamics.symbolic import HarpySymbolic, solve_spd


def leg_angles(l1: float, l2: float, foot_from_hip, torso):
    """Knee-forward inverse kinematics, symbolic (see harpy.dynamics.kinematics)."""
    dx, dz = foot_from_hip[0], foot_from_hip[1]
    distance2 = dx**2 + dz**2
    # Clipped so that an iterate past full extension evaluates; knee-angle constraints keep
    # solutions away from it.
    knee = ca.acos(ca.fmin(ca.fmax((distance2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0), 1.0))
    femur = ca.atan2(-dx, -dz) - ca.atan2(l2 * ca.sin(knee), l1 + l2 * ca.cos(knee))
    return femur - torso, knee


class DoubleSupportModel:
    """``dynamics(p, dp, u, thrust, rear_x) -> (ddp, forces, q, v)``, forces ordered
    [stance t, stance n, rear t, rear n] (N); ``implicit(p, dp, ddp, u, thrust, rear_x) ->
    (residual, forces)``, the residual zero at the dynamics' ddp; ``configuration(p,
    rear_x) -> q``; ``rk4`` one step with the inputs held."""

    def __init__(self, robot, symbolic: HarpySymbolic | None = None):
        sym = symbolic or HarpySymbolic(robot)
        index = {n: i for i, n in enumerate(robot.coordinate_names)}
        body = robot.params.body
        B = ca.DM(robot.actuation_matrix())
        p, dp = ca.SX.sym("p", 3), ca.SX.sym("dp", 3)
        u, thrust, rear_x = ca.SX.sym("u", 4), ca.SX.sym("thrust"), ca.SX.sym("rear_x")
        feet = {CANONICAL_STANCE: ca.vertcat(0, 0), CANONICAL_SWING: ca.vertcat(rear_x, 0)}
        entries = [None] * 7
        entries[index["hip_x"]], entries[index["hip_z"]] = p[0], p[1]
        entries[index["torso_pitch"]] = p[2]
        for leg, foot in feet.items():
            hip_angle, knee_angle = leg_angles(body.l_1, body.tibia_length, foot - p[:2], p[2])
            entries[index[f"{leg}_hip"]], entries[index[f"{leg}_knee"]] = hip_angle, knee_angle
        q = ca.vertcat(*entries)
        phi = ca.jacobian(q, p)
        v = phi @ dp
        drift = ca.jacobian(v, p) @ dp
        mass = sym.mass_matrix(q)
        load = B @ u + sym.thrust_map(q) * thrust - sym.bias(q, v) - mass @ drift
        ddp = solve_spd(phi.T @ mass @ phi, phi.T @ load)
        jacobian = ca.vertcat(sym.foot_jacobian[CANONICAL_STANCE](q),
                              sym.foot_jacobian[CANONICAL_SWING](q))
        forces = solve_spd(jacobian @ jacobian.T, jacobian @ (mass @ (phi @ ddp) - load))
        self.dynamics = ca.Function("ds", [p, dp, u, thrust, rear_x], [ddp, forces, q, v],
                                    ["p", "dp", "u", "thrust", "rear_x"],
                                    ["ddp", "forces", "q", "v"])
        self.configuration = ca.Function("ds_configuration", [p, rear_x], [q],
                                         ["p", "rear_x"], ["q"])
        # The same DAE as a residual in given accelerations (zero at the ddp above), cheaper
        # to differentiate than the solve: J^T lambda = rnea(q, v, Phi ddp + Phi' p') - B u - ...
        given = ca.SX.sym("ddp", 3)
        generalized = (sym.rnea(q, v, phi @ given + drift) - B @ u
                       - sym.thrust_map(q) * thrust)
        self.implicit = ca.Function(
            "ds_implicit", [p, dp, given, u, thrust, rear_x],
            [phi.T @ generalized, solve_spd(jacobian @ jacobian.T, jacobian @ generalized)],
            ["p", "dp", "ddp", "u", "thrust", "rear_x"], ["residual", "forces"])

    def rk4(self, p, dp, u, thrust, rear_x, h):
        """One RK4 step of the minimal dynamics with the inputs held over ``h`` seconds."""
        return rk4_step(p, dp, h, lambda p_, dp_: self.dynamics(p_, dp_, u, thrust, rear_x)[0])
