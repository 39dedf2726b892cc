"""Virtual constraints, their Lie derivatives and the input-output linearising controller
(paper section II-D/E), and the zero dynamics.

In single support, canonical labels (stance = right), q_s = [torso_pitch, left_hip,
left_knee, right_hip, right_knee] and the actuated q_b = q_s[1:]. The phase variable is the
hip's horizontal position relative to the stance foot, theta = p_hip,x - p_stance,x (m), as
in the paper's phase portrait: it grows monotonically while the robot walks forward, is
defined by the stance leg and torso alone, and its rate is the walking speed.

    y = q_b - h_d(s),   s = (theta - theta_start) / (theta_end - theta_start),
    y'' = LgLf h u + Lf^2 h,
    u = (LgLf h)^-1 (-Lf^2 h + v),   v = -Kp y - Kd y'.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from harpy.control.gait import Gait
from harpy.dynamics.kernel import Kernel, KernelSymbols
from harpy.dynamics.robot import CANONICAL_STANCE
from harpy.dynamics.single_support import SingleSupportTerms
from harpy.dynamics.symbolic import solve_spd


class OutputTerms(NamedTuple):
    """The virtual constraints and their Lie derivatives at one SS state (numpy arrays and
    floats; CasADi symbols while a kernel of them is built)."""

    y: np.ndarray          # (4,) rad
    dy: np.ndarray         # (4,) rad/s
    s: float               # phase
    theta: float           # m
    dtheta: float          # m/s
    LgLfh: np.ndarray      # (4, 4) decoupling matrix
    Lf2h: np.ndarray       # (4,)
    inverse_d: np.ndarray  # (5, 5): D_s^-1 [B_s, H_s]
    theta_row: np.ndarray  # (5,): d theta / d q_s, the first row of Phi
    theta_drift: float     # m/s^2, (dJ v)_x of the stance foot

    def acceleration(self, u: np.ndarray) -> np.ndarray:
        """q_s'' of eq. (1) under torques u: D_s^-1 (B_s u - H_s)."""
        return self.inverse_d[:, :4] @ u - self.inverse_d[:, 4]

    def theta_acceleration(self, a_s: np.ndarray) -> float:
        """theta'' (m/s^2) for q_s'' = a_s: Phi[0] a_s - (dJ v)_x."""
        return float(self.theta_row @ a_s - self.theta_drift)


OUTPUT_FIELDS = OutputTerms._fields


class ControlOutput(NamedTuple):
    """What the controller asked for, what it applied, and whether it hit the limits."""

    u: np.ndarray            # (4,) N m applied (saturated when ``saturate``)
    u_requested: np.ndarray  # (4,) N m from the I/O linearisation
    saturated: bool          # the request exceeded the torque limit
    terms: OutputTerms


@dataclass(frozen=True)
class Gains:
    """PD gains of v = -Kp y - Kd y': critically damped at ``bandwidth`` rad/s."""

    kp: float
    kd: float

    @classmethod
    def critically_damped(cls, bandwidth: float = 40.0) -> Gains:
        """Default 40 rad/s: errors decay with a 25 ms time constant, twenty times faster
        than the 0.5 s step, while the torques stay near the limits after a nominal impact."""
        return cls(kp=bandwidth**2, kd=2.0 * bandwidth)


class HzdController:
    """Input-output linearisation of the virtual constraints of ``gait`` on ``robot``."""

    def __init__(self, robot, gait: Gait, gains: Gains | None = None, saturate: bool = True):
        self.robot = robot
        self.gait = gait
        self.gains = gains or Gains.critically_damped()
        self.saturate = saturate
        self.ss = robot.single_support(CANONICAL_STANCE)
        self.torque_limit = robot.params.limits.torque_limit
        # Everything a sample needs in one CasADi evaluation (harpy.dynamics.kernel).
        self._kernel = self._controller_kernel(
            "ss_controller", OUTPUT_FIELDS,
            lambda q_s, v_s: tuple(self._symbolic_outputs(q_s, v_s)[0]))

    def _controller_kernel(self, name: str, names: tuple[str, ...], outputs,
                           *depends_on) -> Kernel:
        """The kernel of ``outputs(q_s, v_s)``, CasADi symbols of the quantities ``names``,
        shared by the controllers of this robot, gait, gains and ``depends_on`` (what else
        ``outputs`` reads)."""
        def symbols() -> KernelSymbols:
            q_s, v_s = ca.SX.sym("q_s", self.ss.nq), ca.SX.sym("v_s", self.ss.nq)
            return KernelSymbols([q_s, v_s], outputs(q_s, v_s), ["q_s", "v_s"], names)

        gait, kind = self.gait, type(self)
        # A class of harpy's own builds its symbols with harpy's code, which the disk cache
        # keys on; a user's subclass may build others: its kernels are compiled afresh.
        return self.robot.kernel((name, f"{kind.__module__}.{kind.__qualname__}",
                                  gait.bezier.coefficients.tobytes(), gait.theta_start,
                                  gait.theta_end, self.gains, *depends_on), symbols,
                                 cached=kind.__module__.startswith("harpy."))

    # The VLIP quantities of the last sample: None here, set by controllers that have them.
    last = None

    def start_single_support(self, q_s: np.ndarray, v_s: np.ndarray) -> None:
        """Called at the start of every SS phase; this controller keeps no state."""

    def phase(self, q_s: np.ndarray) -> float:
        """theta(q_s) (m): hip x relative to the stance foot."""
        return float(self.ss.embed(q_s)[0][0])

    def _symbolic_outputs(self, q_s: ca.SX, v_s: ca.SX
                          ) -> tuple[OutputTerms, SingleSupportTerms]:
        """``OutputTerms`` in CasADi symbols, and the SS terms they are made of."""
        ss = self.ss.symbolic_terms(q_s, v_s)
        gait = self.gait
        width = gait.theta_range
        theta, dtheta = ss.q_e[0], ss.v_e[0]
        s = gait.phase(theta)
        ds = dtheta / width
        h, dh, ddh = gait.bezier.symbolic(s)
        # theta'' = Phi[0] a_s - (dJ v)_x, so y'' = Jh a_s + dh (dJ v)_x / width - ddh s'^2.
        jh = ca.DM.eye(5)[1:, :] - dh @ ss.Phi[0, :] / width
        inverse_d = solve_spd(ss.D_s, ca.horzcat(ss.B_s, ss.H_s))
        outputs = OutputTerms(
            y=q_s[1:] - h, dy=v_s[1:] - dh * ds, s=s, theta=theta, dtheta=dtheta,
            LgLfh=jh @ inverse_d[:, :4],
            Lf2h=-jh @ inverse_d[:, 4] + dh * ss.drift[0] / width - ddh * ds**2,
            inverse_d=inverse_d, theta_row=ss.Phi[0, :].T, theta_drift=ss.drift[0])
        return outputs, ss

    def output_terms(self, q_s: np.ndarray, v_s: np.ndarray) -> OutputTerms:
        return OutputTerms(*self._kernel(q_s, v_s))

    def control(self, q_s: np.ndarray, v_s: np.ndarray,
                extra_v: np.ndarray | None = None) -> ControlOutput:
        """u = (LgLf h)^-1 (-Lf^2 h + v), v = -Kp y - Kd y' (+ ``extra_v``)."""
        return self.linearising_control(self.output_terms(q_s, v_s), extra_v)

    def linearising_control(self, terms: OutputTerms,
                            extra_v: np.ndarray | None = None) -> ControlOutput:
        """The I/O linearising torques of the outputs in ``terms``, saturated and reported."""
        v = -self.gains.kp * terms.y - self.gains.kd * terms.dy
        if extra_v is not None:
            v = v + extra_v
        return self._output(np.linalg.solve(terms.LgLfh, v - terms.Lf2h), terms)

    def _output(self, requested: np.ndarray, terms: OutputTerms) -> ControlOutput:
        """The ``requested`` torques, saturated and reported."""
        limit = self.torque_limit
        saturated = max(map(abs, requested.tolist())) > limit
        applied = (np.clip(requested, -limit, limit) if saturated and self.saturate
                   else requested.copy())
        return ControlOutput(u=applied, u_requested=requested, saturated=saturated, terms=terms)

    # ----------------------------------------------------------------- zero dynamics
    def lift(self, theta: float, dtheta: float) -> tuple[np.ndarray, np.ndarray]:
        """The SS state on the zero-dynamics manifold Z with phase ``theta`` and rate ``dtheta``:
        q_b = h_d(s), the torso angle solving theta(q_s) = theta, y' = 0."""
        gait = self.gait
        s = gait.phase(theta)
        q_b = gait.bezier.value(s)

        def mismatch(torso: float) -> float:
            return self.phase(np.concatenate([[torso], q_b])) - theta

        torso = brentq(mismatch, -1.2, 1.2, xtol=1e-14)
        q_s = np.concatenate([[torso], q_b])
        phi = self.ss.basis(self.ss.embed(q_s)[0])
        v_b = gait.bezier.first(s) * dtheta / gait.theta_range
        v_torso = (dtheta - phi[0, 1:] @ v_b) / phi[0, 0]
        return q_s, np.concatenate([[v_torso], v_b])

    def zero_dynamics(self, theta: float, dtheta: float) -> float:
        """theta'' on Z under u* (y = y' = 0): the 2-D restricted dynamics f_z."""
        q_s, v_s = self.lift(theta, dtheta)
        terms = self.output_terms(q_s, v_s)
        a_s = terms.acceleration(np.linalg.solve(terms.LgLfh, -terms.Lf2h))
        return terms.theta_acceleration(a_s)
