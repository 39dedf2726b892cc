"""The ERG on the VLIP equivalent of single support, combined with the HZD controller.

What the ERG governs: the COM-distance reference w (m), the length l of the VLIP leg from
the stance foot to the COM. The nominal reference r(s) is the gait's COM distance at phase
s on the zero-dynamics manifold.

The VLIP model: a point mass m_v (the robot's mass) at the COM, its leg force u_v (N,
positive pushes the COM away from the foot). The standard VLIP control tracks w with the
radial dynamics the HZD gains give every output,

    u_v = m_v (g cos(phi) - l phi'^2) + m_v (-Kp (l - w) - Kd l'),   P = diag(m_v Kp, m_v),

so V = (x - x_w)^T P (x - x_w), x = [l, l'], x_w = [w, 0], does not grow while w is held.

Where the limits are enforced: at every sample the ERG keeps V <= Gamma(w) for the linear
constraints (eq. 7) vlip_force_min <= u_v <= vlip_force_max and |Upsilon(u_v)| <=
torque_limit (its joint torques mapped by Upsilon, eq. 14, u = (dl/dq_b)^T u_v) and
length_min <= l <= length_max, with the gravity and centripetal term measured at the sample.

What the other outputs do: the HZD outputs y = q_b - h(s) are shifted along the leg-length
direction so that the robot tracks w instead of r: h = h_d(s) + b(s) (w - r),
b = (dl/dq_b)^T / |dl/dq_b|^2 on the orbit (the least joint motion that changes l by
w - r). The I/O linearisation tracks those outputs; its joint torques are what the robot
applies (saturated at the torque limit and reported). With the ERG off ("standard"),
w = r and the controller is the plain HZD controller; u_v and Upsilon(u_v) are then the
VLIP-equivalent quantities the standard control asks for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harpy.control.bezier import Bezier
from harpy.control.erg import ErgStep, ExplicitReferenceGovernor, LinearConstraints
from harpy.control.gait import CANONICAL_STANCE, Gait
from harpy.control.hzd import ControlOutput, Gains, HzdController
from harpy.dynamics.vlip import vlip_terms

_FIT_SAMPLES = 60
_FIT_DEGREE = 9


@dataclass(frozen=True)
class VlipSample:
    """The VLIP quantities of one controller sample."""

    length: float          # l, m
    length_rate: float     # l', m/s
    reference: float       # r, m
    governed: float        # w, m
    force: float           # u_v, N
    standard_force: float  # u_v the standard control (w = r) asks at this state, N
    mapped_torques: np.ndarray  # Upsilon(u_v), N m (B_e column order)
    mapped_standard_torques: np.ndarray  # Upsilon(standard u_v), N m
    force_bounds: tuple[float, float]  # the effective (lowest, highest) u_v this sample, N
    erg: ErgStep | None

    @property
    def active(self) -> bool:
        """The governor held w away from r at this sample."""
        return self.erg is not None and self.erg.active


class GovernedOutputs:
    """h(s, t) = h_d(s) + b(s) e(t), e = w - r the governor's offset of the COM distance,
    held over a sample and moving at e'; e = 0 (the ERG inactive) gives the gait's h_d."""

    def __init__(self, h_d: Bezier, b: Bezier):
        self.h_d, self.b = h_d, b
        self.offset, self.offset_rate = 0.0, 0.0

    def at(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        e = self.offset
        return (self.h_d.value(s) + self.b.value(s) * e, self.h_d.first(s) + self.b.first(s) * e,
                self.h_d.second(s) + self.b.second(s) * e)

    def time_terms(self, s: float, ds: float) -> tuple[np.ndarray, np.ndarray]:
        # y' gains -b e'; y'' gains -2 b' s' e' (e'' = 0 within a sample).
        return -self.b.value(s) * self.offset_rate, -2.0 * self.b.first(s) * ds * self.offset_rate


class VlipErgController:
    """The SS controller of the walk: HZD I/O linearisation with the ERG on the VLIP.

    ``use_erg=False`` is the standard control (w = r). ``control`` has the interface of
    ``HzdController.control``; ``start_single_support`` resets w to the measured length.
    """

    def __init__(self, robot, gait: Gait, gains: Gains | None = None, use_erg: bool = True,
                 control_period: float = 1e-3):
        self.robot, self.gait, self.use_erg = robot, gait, use_erg
        limits, erg = robot.params.limits, robot.params.erg
        self.settings = erg
        self.torque_limit = limits.torque_limit
        self.mass = robot.total_mass()
        self.gravity = robot.params.body.gravity
        self.hzd = HzdController(robot, gait, gains)
        self.gains = self.hzd.gains
        self.reference, b = self._fit_orbit()
        self.outputs = GovernedOutputs(gait.bezier, b)
        if use_erg:
            self.hzd.desired = self.outputs
        P = np.diag([self.mass * self.gains.kp, self.mass])
        self.erg = ExplicitReferenceGovernor(P, kappa=erg.kappa, eta=erg.eta, dt=control_period)
        self.control_period = control_period
        self.last: VlipSample | None = None
        self.ss = self.hzd.ss

    def _fit_orbit(self) -> tuple[Bezier, Bezier]:
        """r(s) and b(s) on the zero-dynamics manifold, as Bezier fits over s in [0, 1]."""
        gait = self.gait
        phases = np.linspace(0.0, 1.0, _FIT_SAMPLES)
        lengths, directions = [], []
        for s in phases:
            q_s, v_s = self.hzd.lift(gait.theta_start + s * gait.theta_range, 0.0)
            q_e, v_e = self.hzd.ss.embed(q_s, v_s)
            terms = vlip_terms(self.robot, q_e, v_e, CANONICAL_STANCE)
            lengths.append(terms.length)
            directions.append(terms.dl_dq_b / (terms.dl_dq_b @ terms.dl_dq_b))
        reference = Bezier.fit(phases, np.array(lengths)[None, :], _FIT_DEGREE)
        return reference, Bezier.fit(phases, np.array(directions).T, _FIT_DEGREE)

    def measure(self, q_s: np.ndarray, v_s: np.ndarray):
        q_e, v_e = self.ss.embed(q_s, v_s)
        return vlip_terms(self.robot, q_e, v_e, CANONICAL_STANCE)

    def start_single_support(self, q_s: np.ndarray, v_s: np.ndarray) -> None:
        """w starts on the nominal reference r(0): the outputs start as the gait's h_d."""
        self.erg.reset(float(self.reference.value(0.0)[0]))
        self.outputs.offset, self.outputs.offset_rate = 0.0, 0.0

    def constraints(self, gravity_term: float, dl_dq_b: np.ndarray
                    ) -> tuple[LinearConstraints, tuple[float, float]]:
        """Eq. (7) rows on x = [l, l'] and w, with this sample's gravity term and mapping:
        u_v within the VLIP force range and within the torque limit once mapped."""
        m, kp, kd = self.mass, self.gains.kp, self.gains.kd
        settings = self.settings
        mapped = self.torque_limit / max(float(np.abs(dl_dq_b).max()), 1e-9)
        low, high = max(settings.vlip_force_min, -mapped), min(settings.vlip_force_max, mapped)
        # u_v = gravity_term + m (-kp (l - w) - kd l')
        c_x = np.array([[m * kp, m * kd], [-m * kp, -m * kd], [-1.0, 0.0], [1.0, 0.0]])
        c_w = np.array([-m * kp, m * kp, 0.0, 0.0])
        c_lim = np.array([high - gravity_term, gravity_term - low, settings.length_max,
                          -settings.length_min])
        names = ("u_v <= highest", "u_v >= lowest", "l <= length_max", "l >= length_min")
        return LinearConstraints(c_x, c_w, c_lim, names), (low, high)

    def control(self, q_s: np.ndarray, v_s: np.ndarray) -> ControlOutput:
        terms = self.measure(q_s, v_s)
        s = self.gait.phase(self.hzd.phase(q_s))
        r = float(self.reference.value(s)[0])
        m = self.mass
        gravity_term = m * (self.gravity * np.cos(terms.angle)
                            - terms.length * terms.angle_rate**2)
        constraints, bounds = self.constraints(gravity_term, terms.dl_dq_b)
        x = np.array([terms.length, terms.length_rate])
        step = None
        if self.use_erg:
            if self.erg.w is None:
                self.start_single_support(q_s, v_s)
            step = self.erg.update(x, r, constraints)
            w = step.w
            offset = w - r
            self.outputs.offset_rate = (offset - self.outputs.offset) / self.control_period
            self.outputs.offset = offset
        else:
            w = r  # standard control: the HZD outputs h_d themselves
        force = gravity_term + m * (-self.gains.kp * (terms.length - w)
                                    - self.gains.kd * terms.length_rate)
        standard = force + m * self.gains.kp * (r - w)
        self.last = VlipSample(length=terms.length, length_rate=terms.length_rate, reference=r,
                               governed=w, force=float(force), standard_force=float(standard),
                               mapped_torques=terms.dl_dq_b * force,
                               mapped_standard_torques=terms.dl_dq_b * standard,
                               force_bounds=bounds, erg=step)
        return self.hzd.control(q_s, v_s)

    def output_terms(self, q_s: np.ndarray, v_s: np.ndarray):
        return self.hzd.output_terms(q_s, v_s)


@dataclass(frozen=True)
class VlipRun:
    """A simulation of the VLIP model itself (radial dynamics), standard or with the ERG."""

    t: np.ndarray          # s
    length: np.ndarray     # l, m
    reference: np.ndarray  # r, m
    governed: np.ndarray   # w, m
    force: np.ndarray      # u_v, N
    bounds: tuple[float, float]


def simulate_vlip(mass: float, gains: Gains, settings, reference, gravity_term, duration: float,
                  x0: np.ndarray, use_erg: bool, dt: float = 1e-3,
                  force_bounds: tuple[float, float] | None = None) -> VlipRun:
    """The VLIP radial model m l'' = u_v - u_g(t) under the standard control (w = r) or the
    ERG, with ``reference(t)`` and ``gravity_term(t)`` (N) given, integrated exactly between
    samples (the closed loop is linear with the inputs held)."""
    low, high = force_bounds or (settings.vlip_force_min, settings.vlip_force_max)
    kp, kd = gains.kp, gains.kd
    P = np.diag([mass * kp, mass])
    erg = ExplicitReferenceGovernor(P, kappa=settings.kappa, eta=settings.eta, dt=dt)
    times = np.arange(0.0, duration, dt)
    x = np.array(x0, dtype=float)
    erg.reset(float(reference(0.0)))
    # Closed loop with w held: x' = A x + B w, discretised exactly.
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0], [-kp, -kd]])
    augmented = np.zeros((3, 3))
    augmented[:2, :2], augmented[1, 2] = A, kp
    transition = expm(augmented * dt)
    record = {key: [] for key in ("length", "reference", "governed", "force")}
    for t in times:
        r, u_g = float(reference(t)), float(gravity_term(t))
        c_x = np.array([[mass * kp, mass * kd], [-mass * kp, -mass * kd], [-1.0, 0.0],
                        [1.0, 0.0]])
        c_w = np.array([-mass * kp, mass * kp, 0.0, 0.0])
        c_lim = np.array([high - u_g, u_g - low, settings.length_max, -settings.length_min])
        w = erg.update(x, r, LinearConstraints(c_x, c_w, c_lim)).w if use_erg else r
        force = u_g + mass * (-kp * (x[0] - w) - kd * x[1])
        for key, value in zip(record, (x[0], r, w, force), strict=True):
            record[key].append(value)
        x = (transition @ np.array([x[0], x[1], w]))[:2]
    return VlipRun(t=times, bounds=(low, high), **{k: np.array(v) for k, v in record.items()})
