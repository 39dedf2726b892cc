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
from typing import TYPE_CHECKING, NamedTuple

import casadi as ca
import numpy as np

from harpy.control.bezier import bezier_value, derivative_coefficients
from harpy.control.gait import Gait
from harpy.control.interface import Command, Measurement
from harpy.dynamics.integration import root
from harpy.dynamics.kernel import Kernel, KernelSymbols
from harpy.dynamics.robot import CANONICAL_STANCE
from harpy.dynamics.single_support import SingleSupportTerms
from harpy.dynamics.symbolic import solve_spd
from harpy.errors import InputError

if TYPE_CHECKING:
    from harpy.control.vlip_erg import VlipSample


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


class SsSample(NamedTuple):
    """An SS controller's record of one sample (``Command.diagnostics``)."""

    output: ControlOutput
    vlip: VlipSample | None  # the VLIP quantities, for a controller that has them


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


class ConstraintSymbols(NamedTuple):
    """The numbers of a gait's virtual constraints as the SS kernels take them (inputs, so
    that one compiled kernel serves every gait of a Bezier degree)."""

    alpha: ca.SX        # (4, M + 1) Bezier coefficients
    theta_start: ca.SX  # m
    theta_end: ca.SX    # m

    @classmethod
    def of(cls, flat: ca.SX, degree: int) -> ConstraintSymbols:
        """From the flat input that ``constraint_values`` fills."""
        size = 4 * (degree + 1)
        return cls(ca.reshape(flat[:size], 4, degree + 1), flat[size], flat[size + 1])


def constraint_values(gait: Gait) -> np.ndarray:
    """The flat kernel input of ``gait``'s virtual constraints (``ConstraintSymbols.of``)."""
    return np.concatenate([gait.bezier.coefficients.ravel(order="F"),
                           [gait.theta_start, gait.theta_end]])


class HzdController:
    """Input-output linearisation of the virtual constraints of ``gait`` on ``robot``.

    It runs in the gait's canonical labels (stance = right), on a measurement whose
    origin is the stance foot's contact point (the supervisor hands it so). The phase is
    the measured hip's horizontal position and rate from there, so that a foot that slides
    or leaves moves the phase as it moves the hip; with ``phase_from_legs`` it is what the
    stance leg's joints and the torso say with the foot held (leg odometry, the estimate
    of a robot that does not measure its hip), which is the same while the foot sticks.
    The decoupling and drift terms are the pinned model's (eq. 1) at the measured joints
    and torso.
    """

    def __init__(self, robot, gait: Gait, gains: Gains | None = None, saturate: bool = True,
                 phase_from_legs: bool = False):
        self.robot = robot
        self.gains = gains or Gains.critically_damped()
        self.saturate = saturate
        self.phase_from_legs = phase_from_legs
        self.ss = robot.single_support(CANONICAL_STANCE)
        self.torque_limit = robot.params.limits.torque_limit
        self.degree = gait.bezier.degree
        self._build_kernels()
        self.use_gait(gait)

    def _build_kernels(self) -> None:
        """Everything a sample needs in one CasADi evaluation (harpy.dynamics.kernel)."""
        self._kernel = self._controller_kernel(
            "ss_controller", OUTPUT_FIELDS,
            lambda q, v, constraints: tuple(self._symbolic_outputs(q, v, constraints)[0]))

    def use_gait(self, gait: Gait) -> None:
        """Track ``gait``'s virtual constraints from now on (a gait of the same degree)."""
        if gait.bezier.degree != self.degree:
            raise InputError(f"{gait.source} has Bezier degree {gait.bezier.degree}; this"
                             f" controller's kernels are for degree {self.degree}")
        self.gait = gait
        self._gait_values = constraint_values(gait)
        self._gait_values.flags.writeable = False  # the kernel copies it in once

    def _controller_kernel(self, name: str, names: tuple[str, ...], outputs,
                           *depends_on, extra: int = 0,
                           inputs: tuple[tuple[str, int], ...] = ()) -> Kernel:
        """The kernel of ``outputs(q, v, ConstraintSymbols)``, CasADi symbols of the
        quantities ``names`` at a canonical state (q, v), with ``extra`` more gait numbers
        after the constraints' (``outputs`` gets them as ``ConstraintSymbols`` and the
        flat input's tail) and more ``inputs`` (name, size) after the gait's, passed to
        ``outputs`` last. Shared by the controllers of this robot, degree, gains and
        ``depends_on`` (what else ``outputs`` reads)."""
        degree = self.degree
        size = 4 * (degree + 1) + 2

        def symbols() -> KernelSymbols:
            q, v = ca.SX.sym("q", self.robot.nq), ca.SX.sym("v", self.robot.nq)
            flat = ca.SX.sym("gait", size + extra)
            more = [ca.SX.sym(input_name, count) for input_name, count in inputs]
            constraints = ConstraintSymbols.of(flat, degree)
            arguments = (q, v, constraints) + ((flat[size:],) if extra else ()) + tuple(more)
            return KernelSymbols([q, v, flat, *more, self.robot.symbolic().inertia],
                                 outputs(*arguments),
                                 ["q", "v", "gait", *(input_name for input_name, _ in inputs),
                                  "inertia"], names)

        kind = type(self)
        # A class of harpy's own builds its symbols with harpy's code, which the disk cache
        # keys on; a user's subclass may build others: its kernels are compiled afresh.
        return self.robot.kernel((name, f"{kind.__module__}.{kind.__qualname__}", degree,
                                  extra, inputs, self.gains, self.phase_from_legs,
                                  *depends_on),
                                 symbols,
                                 cached=kind.__module__.startswith("harpy."))

    def start(self, t: float, measurement: Measurement) -> None:
        """Called at the start of every SS phase; this controller keeps no state."""

    def phase(self, q: np.ndarray) -> float:
        """theta (m) at a canonical configuration: the hip's x from the stance foot's contact
        point, or (``phase_from_legs``) from the stance foot as the leg puts it."""
        if self.phase_from_legs:
            return float(q[0] - self.robot.foot_position(q, CANONICAL_STANCE)[0])
        return float(q[0])

    def _symbolic_outputs(self, q: ca.SX, v: ca.SX, gait: ConstraintSymbols
                          ) -> tuple[OutputTerms, SingleSupportTerms, ca.SX]:
        """``OutputTerms`` in CasADi symbols, the SS terms they are made of, and the outputs'
        rows Jh (4, 5): y'' = Jh q_s'' + (terms of the state)."""
        q_s, v_s = q[2:], v[2:]
        ss = self.ss.symbolic_terms(q_s, v_s)
        width = gait.theta_end - gait.theta_start
        theta, dtheta = (ss.q_e[0], ss.v_e[0]) if self.phase_from_legs else (q[0], v[0])
        s = (theta - gait.theta_start) / width
        ds = dtheta / width
        first = derivative_coefficients(gait.alpha)
        h, dh, ddh = (bezier_value(c, s) for c in (gait.alpha, first,
                                                    derivative_coefficients(first)))
        # theta'' = Phi[0] a_s - (dJ v)_x, so y'' = Jh a_s + dh (dJ v)_x / width - ddh s'^2.
        jh = ca.DM.eye(5)[1:, :] - dh @ ss.Phi[0, :] / width
        inverse_d = solve_spd(ss.D_s, ca.horzcat(ss.B_s, ss.H_s))
        outputs = OutputTerms(
            y=q_s[1:] - h, dy=v_s[1:] - dh * ds, s=s, theta=theta, dtheta=dtheta,
            LgLfh=jh @ inverse_d[:, :4],
            Lf2h=-jh @ inverse_d[:, 4] + dh * ss.drift[0] / width - ddh * ds**2,
            inverse_d=inverse_d, theta_row=ss.Phi[0, :].T, theta_drift=ss.drift[0])
        return outputs, ss, jh

    def output_terms(self, q: np.ndarray, v: np.ndarray) -> OutputTerms:
        """The virtual constraints and their Lie derivatives at a canonical state."""
        return OutputTerms(*self._kernel(q, v, self._gait_values, self.robot.inertia))

    def control(self, t: float, measurement: Measurement) -> Command:
        """u = (LgLf h)^-1 (-Lf^2 h + v), v = -Kp y - Kd y', no thrust (the paper's SS)."""
        output = self.linearising_control(self.output_terms(measurement.q, measurement.v))
        return Command(output.u, 0.0, SsSample(output, None))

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
        """The canonical state on the zero-dynamics manifold Z with phase ``theta`` and rate
        ``dtheta``, the stance foot at the origin and at rest: q_b = h_d(s), the torso
        angle placing the hip at theta, y' = 0."""
        gait = self.gait
        s = gait.phase(theta)
        q_b = gait.bezier.value(s)

        def mismatch(torso: float) -> float:
            return self.ss.embed(np.concatenate([[torso], q_b]))[0][0] - theta

        torso = root(mismatch, -1.2, 1.2, xtol=1e-14)
        q_s = np.concatenate([[torso], q_b])
        phi = self.ss.basis(self.ss.embed(q_s)[0])
        v_b = gait.bezier.first(s) * dtheta / gait.theta_range
        v_torso = (dtheta - phi[0, 1:] @ v_b) / phi[0, 0]
        return self.ss.embed(q_s, np.concatenate([[v_torso], v_b]))

    def zero_dynamics(self, theta: float, dtheta: float) -> float:
        """theta'' on Z under u* (y = y' = 0): the 2-D restricted dynamics f_z."""
        terms = self.output_terms(*self.lift(theta, dtheta))
        a_s = terms.acceleration(np.linalg.solve(terms.LgLfh, -terms.Lf2h))
        return terms.theta_acceleration(a_s)
