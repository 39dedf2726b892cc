"""Thrust in single support for push recovery: beyond the paper, whose thrusters are off in
SS (``WalkOptions.ss_thrust``).

With the stance foot on the ground, the angular momentum sigma of the whole robot about it
is the zero dynamics' momentum: the joint torques cannot change it, gravity and the thrust
do,

    sigma' = m g (x_com - x_foot) + arm(q) F,   arm = (p_hip - p_foot) x e_torso,

(the thrust F acts along the torso axis, whose line passes through the hip). A push that
takes momentum away is what stalls a point-footed walker before mid-stance. The recovery
thrust holds sigma on the gait's at the same phase theta,

    F = rate (sigma_gait(theta) - sigma) arm / (arm^2 + arm_floor^2),

while the I/O linearisation adds to its torques what keeps the outputs' second derivatives
as they were without thrust. F stays where the pinned model puts the stance force inside a
cone of ``friction_fraction`` of mu_s with at least ``min_normal_force``, and where those
torques stay inside their limit, so that the outputs are still tracked exactly: a thrust
that pushed the body down harder than the stance leg can carry would buy momentum with
posture.
"""

from __future__ import annotations

from typing import NamedTuple

import casadi as ca
import numpy as np

from harpy.control.gait import Gait
from harpy.dynamics.robot import CANONICAL_STANCE
from harpy.dynamics.single_support import SingleSupportTerms
from harpy.dynamics.symbolic import interp, solve_spd, solve_square


class RecoveryTerms(NamedTuple):
    """What the recovery thrust needs at one SS state (numpy; CasADi while built)."""

    momentum: float                # sigma, kg m^2/s, about the stance foot
    arm: float                     # d sigma' / d F, m
    thrust_torques: np.ndarray     # (4,) N m per N: keeps y'' of the outputs under thrust
    force_offset: np.ndarray       # (2,) N, stance force (tangential, normal) at u = F = 0
    force_per_torque: np.ndarray   # (2, 4) N per N m
    force_per_thrust: np.ndarray   # (2,) N per N


RECOVERY_FIELDS = RecoveryTerms._fields


def symbolic_recovery_terms(robot, q: ca.SX, v: ca.SX, ss: SingleSupportTerms,
                            output_rows: ca.SX, decoupling: ca.SX) -> RecoveryTerms:
    """``RecoveryTerms`` at the canonical state (q, v) (stance foot at the origin), for
    outputs whose second derivatives are ``output_rows`` q_s'' + ... and whose decoupling
    matrix is ``decoupling`` (LgLf h), on the pinned model's ``ss`` terms."""
    sym = robot.symbolic()
    thrust_map = sym.thrust_map(ss.q_e)
    # q_s'' per newton of thrust, and the stance force of eq. (2)'s hip rows.
    thrust_acceleration = solve_spd(ss.D_s, ss.Phi.T @ thrust_map)
    inverse_d = solve_spd(ss.D_s, ca.horzcat(ss.B_s, ss.H_s))
    torques, _ = solve_square(decoupling, -output_rows @ thrust_acceleration)
    drift = ca.vertcat(ss.drift, ca.SX.zeros(ss.Phi.shape[1]))
    hip = slice(0, 2)
    force_offset = (ss.D_e @ (-ss.Phi @ inverse_d[:, 4] - drift) + ss.H_e)[hip]
    force_per_torque = (ss.D_e @ ss.Phi @ inverse_d[:, :4])[hip, :]
    force_per_thrust = (ss.D_e @ ss.Phi @ thrust_acceleration - thrust_map)[hip]
    foot = sym.foot_position[CANONICAL_STANCE](q)
    pitch = q[robot.index("torso_pitch")]
    arm_x, arm_z = q[0] - foot[0], q[1] - foot[1]
    return RecoveryTerms(
        momentum=sym.foot_momentum(q, v, CANONICAL_STANCE),
        arm=arm_z * ca.sin(pitch) - arm_x * ca.cos(pitch), thrust_torques=torques,
        force_offset=force_offset, force_per_torque=force_per_torque,
        force_per_thrust=force_per_thrust)


class ThrustRecovery:
    """The recovery thrust of ``robot``'s SS controller for the gait it tracks."""

    def __init__(self, robot):
        self.robot = robot
        self.settings = robot.params.recovery
        limits = robot.params.limits
        self.thrust_bounds = (limits.thrust_min, limits.thrust_max)
        self.mu = limits.mu_s * self.settings.friction_fraction
        self.torque_limit = limits.torque_limit
        self._theta = self._momentum = self.momentum_table = np.zeros(0)

    def use_gait(self, gait: Gait) -> None:
        """sigma along the gait's own SS samples, by phase theta."""
        self._theta = gait.ss_q[:, 0].copy()
        self._momentum = np.array([self.robot.foot_momentum(q, v, CANONICAL_STANCE)
                                   for q, v in zip(gait.ss_q, gait.ss_v, strict=True)])
        # The two curves as a kernel input (``symbolic_thrust``), column by column.
        self.momentum_table = np.array([self._theta, self._momentum]).ravel(order="F")
        self.momentum_table.flags.writeable = False

    def key(self) -> tuple:
        """What ``symbolic_thrust`` holds as constants."""
        return (self.settings, self.thrust_bounds, self.mu, self.torque_limit)

    def gait_momentum(self, theta: float) -> float:
        """sigma of the gait at phase ``theta`` (held beyond its SS)."""
        return float(np.interp(theta, self._theta, self._momentum))

    def thrust(self, terms: RecoveryTerms, theta: float, u: np.ndarray) -> float:
        """The thrust (N) for torques ``u`` (before the thrust's correction)."""
        settings = self.settings
        error = self.gait_momentum(theta) - terms.momentum
        arm = terms.arm
        wanted = settings.rate * error * arm / (arm**2 + settings.arm_floor**2)
        low, high = self._feasible(terms, u)
        return float(min(max(wanted, low), high))

    def symbolic_thrust(self, terms: RecoveryTerms, theta: ca.SX, u: ca.SX,
                        momentum: ca.SX) -> ca.SX:
        """``thrust`` in CasADi symbols, the same formulas (its products summed in CasADi's
        order), the gait's sigma from ``momentum`` (2 x n, ``momentum_table``)."""
        settings = self.settings
        error = interp(theta, momentum[0, :], momentum[1, :]) - terms.momentum
        arm = terms.arm
        wanted = settings.rate * error * arm / (arm**2 + settings.arm_floor**2)
        per_thrust = terms.force_per_torque @ terms.thrust_torques + terms.force_per_thrust
        force = terms.force_offset + terms.force_per_torque @ u
        (t0, n0), (t1, n1) = ca.vertsplit(force), ca.vertsplit(per_thrust)
        limit = self.torque_limit
        rows = [(n0 - settings.min_normal_force, n1), (self.mu * n0 - t0, self.mu * n1 - t1),
                (self.mu * n0 + t0, self.mu * n1 + t1)]
        for j in range(u.numel()):
            torque, per = u[j], terms.thrust_torques[j]
            rows += [(limit - torque, -per), (limit + torque, per)]
        low, high = self.thrust_bounds
        blocked = 0.0  # a row no thrust satisfies: none is given
        for a, b in rows:
            low = ca.if_else(b > 0.0, ca.fmax(low, -a / b), low)
            high = ca.if_else(b < 0.0, ca.fmin(high, -a / b), high)
            blocked = ca.logic_or(blocked, ca.logic_and(b == 0.0, a < 0.0))
        none = ca.logic_or(blocked, low > high)
        low, high = ca.if_else(none, 0.0, low), ca.if_else(none, 0.0, high)
        return ca.fmin(ca.fmax(wanted, low), high)

    def _feasible(self, terms: RecoveryTerms, u: np.ndarray) -> tuple[float, float]:
        """The thrusts whose stance force lies in the planned cone and whose corrected
        torques u + F thrust_torques within their limit, within the thrust bounds: each
        row a + b F >= 0, linear in F."""
        per_thrust = terms.force_per_torque @ terms.thrust_torques + terms.force_per_thrust
        force = terms.force_offset + terms.force_per_torque @ u
        (t0, n0), (t1, n1) = force, per_thrust
        limit = self.torque_limit
        # |u_j + F per_j| <= limit: two rows a joint.
        torque_rows = (row for torque, per in zip(u.tolist(), terms.thrust_torques.tolist(),
                                                  strict=True)
                       for row in ((limit - torque, -per), (limit + torque, per)))
        rows = ((n0 - self.settings.min_normal_force, n1),
                (self.mu * n0 - t0, self.mu * n1 - t1), (self.mu * n0 + t0, self.mu * n1 + t1),
                *torque_rows)
        low, high = self.thrust_bounds
        for a, b in rows:
            if b > 0.0:
                low = max(low, -a / b)
            elif b < 0.0:
                high = min(high, -a / b)
            elif a < 0.0:
                return 0.0, 0.0  # no thrust helps; the foot's cone is for the torques
        return (low, high) if low <= high else (0.0, 0.0)
