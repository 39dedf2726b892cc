"""The 2-D hybrid zero dynamics (HZD) of a gait: SS on Z, impact, relabel, nominal DS.

On Z the SS state is (theta, dtheta); theta'' = f_z(theta, dtheta) under u* (eq. of the
restricted dynamics in section II-D). The restricted Poincare map rho takes the touchdown
rate dtheta^- through impact, relabelling and the nominal DS (whose end state is read back
on Z by its rate dtheta) and along the zero dynamics to the next touchdown. Its slope at the
fixed point is the HZD's stability multiplier: |rho'| < 1 means a stable gait when the
virtual constraints are enforced fast enough.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from harpy.control.hzd import HzdController
from harpy.dynamics.touchdown import touchdown_reset


@dataclass(frozen=True)
class ZeroDynamicsFixedPoint:
    dtheta_minus: float   # m/s, touchdown rate of the periodic orbit on Z
    multiplier: float     # d rho / d dtheta^- there


class HybridZeroDynamics:
    def __init__(self, controller: HzdController):
        self.controller = controller
        self.robot = controller.robot
        self.gait = controller.gait

    def single_support(self, dtheta_start: float) -> float:
        """dtheta at theta_end from dtheta at theta_start, along Z (integrated in theta)."""
        gait = self.gait

        def slope(theta, kinetic):
            # d(dtheta^2 / 2)/d theta = theta''
            rate = np.sqrt(max(2.0 * kinetic[0], 1e-12))
            return [self.controller.zero_dynamics(theta, rate)]

        solution = solve_ivp(slope, (gait.theta_start, gait.theta_end), [0.5 * dtheta_start**2],
                             rtol=1e-10, atol=1e-12)
        return float(np.sqrt(2.0 * solution.y[0, -1]))

    def reset(self, dtheta_minus: float) -> float:
        """dtheta at the next SS start from the touchdown rate: impact, relabel, nominal DS."""
        robot, gait = self.robot, self.gait
        touchdown = touchdown_reset(robot, *self.controller.lift(gait.theta_end, dtheta_minus))
        q, v = touchdown.q, touchdown.v
        anchors = robot.double_support_contacts.positions(q)
        dt = gait.ds_times[1] - gait.ds_times[0] if len(gait.ds_times) > 1 else gait.ds_duration
        for t in gait.ds_times:
            u, thrust = gait.nominal_ds_input(t)
            q, v = robot.double_support_step(q, v, u, thrust, dt, anchors)
        return float(v[0])

    def map(self, dtheta_minus: float) -> float:
        """rho(dtheta^-): the next touchdown rate."""
        return self.single_support(self.reset(dtheta_minus))

    def fixed_point(self) -> ZeroDynamicsFixedPoint:
        nominal = float(self.gait.ss_v[-1][0])
        root = brentq(lambda rate: self.map(rate) - rate, 0.5 * nominal, 1.5 * nominal,
                      xtol=1e-12)
        eps = 1e-5
        slope = (self.map(root + eps) - self.map(root - eps)) / (2 * eps)
        return ZeroDynamicsFixedPoint(dtheta_minus=root, multiplier=slope)
