"""The ERG on the VLIP equivalent of single support, combined with the HZD controller.

The VLIP (section II-E): a point mass m_v (the robot's mass) at the COM on a leg of length
l from the stance foot, at the angle phi from the vertical, pushed along its length by the
force u_v (N, positive pushes the COM away from the foot). For the whole robot, Newton's law
along the leg gives exactly

    u_v = m_v (l'' - l phi'^2 + g cos phi):                                       (VLIP)

u_v is the component along the leg of the ground force on the stance foot.

What the ERG governs: the reference w = r(s) + e (m) of the COM distance l, through its
offset e from the gait's COM distance r(s) on the zero-dynamics manifold (desired offset 0).
The SS controller is the HZD I/O linearisation of the gait's virtual constraints with the
stance knee's (the joint that sets the leg length) replaced by the COM distance,

    y = [q_b - h_d(s) without the stance knee;  l - r(s) - e],

e held over a sample. With e = 0 (the "standard" control) these outputs vanish on the gait's
own orbit. The linearised l-loop, with the gains of every output, is the VLIP loop about the
gait: in x = [l - r(s), l' - r'] (r' = r_s s', r'' = r_ss s'^2 + r_s s'' along the measured
phase),

    x_1'' = -Kp (x_1 - e) - Kd x_2,   u_v = f_0 + m_v (-Kp (x_1 - e) - Kd x_2),
    f_0 = m_v (r'' - l phi'^2 + g cos phi),

f_0 the force of a leg that follows r(s) exactly. V = (x - x_e)^T P (x - x_e), x_e = [e, 0],
P = diag(m_v Kp, m_v), does not grow while e is held.

What the other outputs do: the three other joints track the gait's h_d(s), unchanged.

Where the limits are enforced: at every sample the ERG keeps V <= Gamma(e) for the linear
constraints (eq. 7) vlip_force_min <= u_v <= vlip_force_max, |Upsilon(u_v)| <= torque_limit
(the VLIP force's joint torques by virtual work, eq. 14, u = (dl/dq_b)^T u_v) and
length_min <= l <= length_max (l = r(s) + x_1, with this sample's r(s)). f_0 moves along
the step, so the force rows take it at its worst from here to touchdown: the measured f_0
(with the last sample's s'', since s'' depends on the torques about to be chosen) plus the
nominal gait's largest rise (or fall) of f_0 ahead. Each SS phase starts with w = l, the
measured COM distance, so that only the velocity error counts in V; a landing whose velocity
error alone puts V above Gamma leaves w where it is until V <= Gamma again, and the limits
are not guaranteed meanwhile. The torques the robot applies are those of the I/O
linearisation, saturated at the torque limit and reported; ``VlipSample.force`` is the u_v
they produce.
"""

from __future__ import annotations

import bisect
import operator
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import reduce
from itertools import accumulate
from typing import NamedTuple, TypeVar

import casadi as ca
import numpy as np

from harpy.control.bezier import Bezier, bezier_value, derivative_coefficients
from harpy.control.erg import (
    ErgStep,
    ExplicitReferenceGovernor,
    LinearConstraints,
    governed_step,
)
from harpy.control.gait import Gait
from harpy.control.hzd import (
    OUTPUT_FIELDS,
    ConstraintSymbols,
    Gains,
    HzdController,
    OutputTerms,
    SsSample,
    constraint_values,
)
from harpy.control.interface import Command, Measurement
from harpy.control.recovery import (
    RECOVERY_FIELDS,
    RecoveryTerms,
    ThrustRecovery,
    symbolic_recovery_terms,
)
from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, CANONICAL_STANCE, FEET
from harpy.dynamics.single_support import SingleSupportTerms
from harpy.dynamics.symbolic import pick, solve_square
from harpy.dynamics.vlip import symbolic_vlip_terms, vlip_terms
from harpy.params import ControlSettings

# A decoupling matrix whose QR pivots span more than this (condition about 1e12) is singular
# to working precision.
SINGULAR_PIVOTS = 1e-12
_FIT_SAMPLES = 80
_FIT_DEGREE = 12
_Value = TypeVar("_Value")


class _PerGait:
    """Values that follow from a robot, a gait and the settings given (hashable), kept by the
    robot's and the gait's identity for the most recent ``size`` of them: a campaign walks
    the same few gaits thousands of times, a library walk changes gait at every step, and
    each value takes tens of ms. An entry keeps its robot and gait, so that their ids stay
    theirs. Every controller of the pair shares a value: its arrays are read-only."""

    def __init__(self, size: int):
        self.size = size
        self._entries: OrderedDict[tuple, tuple[object, Gait, object]] = OrderedDict()

    def get(self, robot, gait: Gait, settings: tuple, make: Callable[[], _Value]) -> _Value:
        key = (id(robot), id(gait), settings)
        if key in self._entries:
            self._entries.move_to_end(key)
            return self._entries[key][2]
        value = make()
        self._entries[key] = (robot, gait, value)
        if len(self._entries) > self.size:
            self._entries.popitem(last=False)
        return value


# r(s) of a robot and a gait, and f_0 ahead on its nominal step under the gains given.
_fits, _aheads = _PerGait(16), _PerGait(16)


def vlip_constraints(mass: float, gains: Gains, control_force: tuple[float, float],
                     position: tuple[float, float]) -> LinearConstraints:
    """Eq. (7) rows on x = [x_1, x_2] and w for the VLIP loop's control force
    m (-Kp (x_1 - w) - Kd x_2) within ``control_force`` (N) and x_1 within ``position`` (m)."""
    c_x, c_w, c_lim = _vlip_rows(mass, gains, control_force, position)
    return LinearConstraints(c_x=np.array(c_x), c_w=np.array(c_w), c_lim=np.array(c_lim),
                             names=_VLIP_ROW_NAMES)


_VLIP_ROW_NAMES = ("u_v <= highest", "u_v >= lowest", "l <= length_max", "l >= length_min")


def _vlip_rows(m, gains: Gains, control_force: tuple, position: tuple) -> tuple[list, list, list]:
    """c_x, c_w and c_lim of ``vlip_constraints`` as lists of numbers, or of CasADi symbols
    where the mass or the bounds are."""
    kp, kd = gains.kp, gains.kd
    low, high = control_force
    return ([[m * kp, m * kd], [-m * kp, -m * kd], [-1.0, 0.0], [1.0, 0.0]],
            [-m * kp, m * kp, 0.0, 0.0], [high, -low, position[1], -position[0]])


def lyapunov_weights(mass, gains: Gains) -> list:
    """The diagonal of the VLIP loop's P = diag(m Kp, m), numbers or CasADi symbols."""
    return [mass * gains.kp, mass]


@dataclass(frozen=True)
class _Ahead:
    """f_0 along the nominal step and, at each phase, its extremes from there to touchdown."""

    phases: np.ndarray
    force: np.ndarray       # f_0 of the gait, N
    force_max: np.ndarray   # max of f_0 over [s, 1], N
    force_min: np.ndarray
    # The three curves on one grid, as Python floats: one interpolation weight serves them
    # all, and a sample reads six numbers.
    _grid: list[float] = field(init=False, repr=False)
    _table: list[tuple[float, float, float]] = field(init=False, repr=False)
    # The four curves as a kernel input (``_symbolic_rise_and_fall``), column by column.
    table: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        curves = (self.phases, self.force, self.force_max, self.force_min)
        for curve in curves:
            curve.flags.writeable = False  # shared (_PerGait)
        object.__setattr__(self, "_grid", self.phases.tolist())
        object.__setattr__(self, "_table", list(zip(self.force.tolist(),
                                                    self.force_max.tolist(),
                                                    self.force_min.tolist(), strict=True)))
        table = np.array(curves).ravel(order="F")
        table.flags.writeable = False
        object.__setattr__(self, "table", table)

    def rise_and_fall(self, s: float) -> tuple[float, float]:
        """How far f_0 rises and falls ahead of phase s on the nominal step (N), the curves
        interpolated linearly (held beyond the first and last phases, as ``np.interp``)."""
        grid = self._grid
        k = min(max(bisect.bisect_left(grid, s), 1), len(grid) - 1)
        width = grid[k] - grid[k - 1]
        weight = min(max((s - grid[k - 1]) / width, 0.0), 1.0) if width > 0.0 else 1.0
        (now_0, high_0, low_0), (now_1, high_1, low_1) = self._table[k - 1], self._table[k]
        now = now_0 + (now_1 - now_0) * weight
        return high_0 + (high_1 - high_0) * weight - now, now - (low_0 + (low_1 - low_0) * weight)


def _symbolic_rise_and_fall(s: ca.SX, table: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``_Ahead.rise_and_fall`` at a CasADi symbol, of the curves ``table`` (4 x n: the
    phases, f_0, its max and min ahead) by the same arithmetic: bisect_left as the count of
    the phases below s."""
    size = table.size2()
    k = ca.fmin(ca.fmax(ca.sum2(ca.SX(table[0, :] < s)), 1), size - 1)
    (phase_0, now_0, high_0, low_0), (phase_1, now_1, high_1, low_1) = (
        [pick(table[row, :], place) for row in range(4)] for place in (k - 1, k))
    width = phase_1 - phase_0
    weight = ca.if_else(width > 0.0, ca.fmin(ca.fmax((s - phase_0) / width, 0.0), 1.0), 1.0)
    now = now_0 + (now_1 - now_0) * weight
    return high_0 + (high_1 - high_0) * weight - now, now - (low_0 + (low_1 - low_0) * weight)


# A rolled-out SS sample's record (``VlipErgController.rollout_function``): its fields and
# sizes, and where each lies in the record.
_JOINTS = len(ACTUATED_JOINT_NAMES)
ROLLOUT_RECORD = (("u_requested", _JOINTS), ("saturated", 1), ("s", 1),
                  ("decoupling_pivots", 1), ("force", 1), ("standard_force", 1), ("length", 1),
                  ("length_rate", 1), ("reference", 1), ("governed", 1),
                  ("dl_dq_b", _JOINTS), ("force_low", 1),
                  ("force_high", 1), ("w", 1), ("gamma", 1), ("lyapunov", 1), ("active", 1),
                  ("halvings", 1))
ROLLOUT_COLUMNS = {name: slice(end - size, end) for (name, size), end in zip(
    ROLLOUT_RECORD, accumulate(size for _, size in ROLLOUT_RECORD), strict=True)}


class VlipSample(NamedTuple):
    """The VLIP quantities of one controller sample."""

    length: float          # l, m
    length_rate: float     # l', m/s
    reference: float       # r = r(s), the gait's COM distance, m
    governed: float        # w = r + e, m
    force: float           # u_v the applied torques produce, N
    standard_force: float  # u_v the standard control (w = r) asks at this state, N
    dl_dq_b: np.ndarray    # (4,) m/rad, Upsilon's map: u = (dl/dq_b)^T u_v (eq. 14)
    force_bounds: tuple[float, float]  # the effective (lowest, highest) u_v this sample, N
    erg: ErgStep | None

    @property
    def active(self) -> bool:
        """The governor held w away from r at this sample."""
        return self.erg is not None and self.erg.active

    @property
    def mapped_torques(self) -> np.ndarray:
        """Upsilon(u_v), N m (B_e column order)."""
        return self.dl_dq_b * self.force

    @property
    def mapped_standard_torques(self) -> np.ndarray:
        """Upsilon(standard u_v), N m."""
        return self.dl_dq_b * self.standard_force


class _Governed(NamedTuple):
    """The ERG's sample after the VLIP terms, in the controller's kernel (numpy; CasADi
    symbols while it is built): ``ErgStep``'s fields between the force bounds and the
    torques."""

    f_0: float         # N, the leg force of a COM distance that follows r(s) (the last s'')
    force_low: float   # N, the lowest u_v this sample (the VLIP force range and the torques)
    force_high: float  # N
    w: float           # m, the governed offset e after the update
    gamma: float
    lyapunov: float
    active: float      # 1 where w is held away from 0
    halvings: float
    u_governed: np.ndarray  # (4,) N m, the I/O linearisation's torques for the new w


class _VlipTerms(NamedTuple):
    """The VLIP quantities at one SS state, and the standard control's outputs (numpy;
    CasADi symbols while a kernel of them is built)."""

    outputs: OutputTerms    # the HZD outputs with the stance-knee row l - r(s)
    x: np.ndarray           # [l - r(s), l' - r'], m and m/s
    nominal_length: float   # r(s), m
    length: float           # l, m
    length_rate: float      # l', m/s
    gravity_force: float    # m (g cos phi - l phi'^2), N
    known_force: float      # gravity_force + m r_ss s'^2: f_0 without m r_s s'', N
    r_s: float              # dr/ds, m
    effect_rows: np.ndarray     # (2, 4): [u_v (N), s'' (1/s^2)] = rows u + offsets
    effect_offsets: np.ndarray  # (2,)
    dl_dq_b: np.ndarray     # (4,) m/rad
    u_standard: np.ndarray  # (4,) N m, the I/O linearisation's torques for e = 0
    u_per_offset: np.ndarray  # (4,) N m/m, their change per metre of e
    decoupling_pivots: float  # min over max |R_ii| of LgLfh's QR: 0 where it is singular

    def flat(self) -> tuple:
        """The outputs' fields, then the others, in order (a kernel's outputs)."""
        return tuple(self.outputs) + self[1:]


_VLIP_FIELDS = _VlipTerms._fields[1:]  # those after ``outputs``


class _GovernorInput(NamedTuple):
    """The controller's kernel's sample input: the ERG's state and f_0's look-ahead."""

    w: float                   # m, the governed offset e before the update
    phase_acceleration: float  # s'' at the last sample, 1/s^2
    rise: float                # N, how far f_0 rises ahead of this phase on the nominal step
    fall: float                # N


_NO_GOVERNOR = _GovernorInput(0.0, 0.0, 0.0, 0.0)  # for the VLIP terms alone


class _GovernorNumbers(NamedTuple):
    """The ERG's settings as the controller's kernel takes them (an input, so that one
    compiled kernel serves every setting)."""

    force_min: float     # N, the VLIP force range
    force_max: float
    length_min: float    # m, the COM distance's range
    length_max: float
    torque_limit: float  # N m
    kappa: float         # eq. (12)'s gain
    eta: float           # m, the navigation field's smoothing radius
    dt: float            # s, the control period


class VlipErgController(HzdController):
    """The SS controller of the walk: the HZD I/O linearisation with the stance knee's
    virtual constraint replaced by the COM distance l - r(s) - e, e governed by the ERG.

    ``use_erg=False`` is the standard control (w = r). ``control`` has the interface of
    ``HzdController.control``; ``output_terms`` stays the gait's four virtual constraints
    (the zero-dynamics manifold, on which hybrid invariance is measured).
    """

    def __init__(self, robot, gait: Gait, gains: Gains | None = None, use_erg: bool = True,
                 control_period: float | None = None, phase_from_legs: bool = False,
                 recovery: bool = False):
        self.use_erg = use_erg
        # Thrust in SS to hold the zero dynamics' momentum (beyond the paper), or none.
        self.recovery = ThrustRecovery(robot) if recovery else None
        self.settings = robot.params.erg
        self.mass = robot.total_mass()
        self.gravity = robot.params.body.gravity
        self.length_row = robot.actuated_joint_names.index(f"{CANONICAL_STANCE}_knee")
        self._phase_acceleration = 0.0  # s'' at the last sample, 1/s^2
        gains = gains or Gains.critically_damped()
        # Before the kernels are built: their ERG update is this governor's.
        self.erg = ExplicitReferenceGovernor(np.diag(lyapunov_weights(self.mass, gains)),
                                             kappa=self.settings.kappa, eta=self.settings.eta,
                                             dt=control_period or robot.params.control.period)
        erg, settings = self.erg, self.settings
        self._governor_numbers = np.array(_GovernorNumbers(
            settings.vlip_force_min, settings.vlip_force_max, settings.length_min,
            settings.length_max, robot.params.limits.torque_limit, erg.kappa, erg.eta,
            erg.dt), dtype=float)
        self._governor_numbers.flags.writeable = False  # the kernel copies it in once
        super().__init__(robot, gait, gains, phase_from_legs=phase_from_legs)

    def _build_kernels(self) -> None:
        super()._build_kernels()
        # Its outputs: OutputTerms' fields, the others of _VlipTerms, then _Governed's; its
        # gait input the virtual constraints' numbers, then r(s)'s coefficients.
        self._vlip_kernel = self._controller_kernel(
            "vlip_controller", OUTPUT_FIELDS + _VLIP_FIELDS + _Governed._fields,
            self._symbolic_sample, self.length_row, self.gravity, extra=_FIT_DEGREE + 1,
            inputs=(("sample", len(_GovernorInput._fields)),
                    ("governor", len(_GovernorNumbers._fields))))
        if self.recovery is not None:
            self._recovery_kernel = self._controller_kernel(
                "ss_recovery", RECOVERY_FIELDS,
                lambda q, v, constraints, r: tuple(self._symbolic_recovery(q, v, constraints,
                                                                           r)),
                self.length_row, self.gravity, extra=_FIT_DEGREE + 1)

    def use_gait(self, gait: Gait) -> None:
        super().use_gait(gait)
        self.nominal_length = self._fit_nominal_length()
        self._vlip_values = np.concatenate([constraint_values(gait),
                                            self.nominal_length.coefficients[0]])
        self._vlip_values.flags.writeable = False  # the kernels copy it in once
        # f_0 of the standard control: of the gains, saturation and phase of this controller.
        self.ahead = _aheads.get(self.robot, gait, (self.gains, self.saturate,
                                                    self.phase_from_legs),
                                 self._free_force_ahead)
        if self.recovery is not None:
            self.recovery.use_gait(gait)
            self._momentum_values = self.recovery.momentum_table
        else:  # the rollout's momentum input, which it does not read
            self._momentum_values = np.zeros(2 * self.ahead.phases.size)
            self._momentum_values.flags.writeable = False

    def _fit_nominal_length(self) -> Bezier:
        """r(s), the COM distance on the zero-dynamics manifold, fitted over s in [0, 1]
        (a function of the robot and the gait alone: fitted once for both)."""
        return _fits.get(self.robot, self.gait, (), self._fit_nominal_length_anew)

    def _fit_nominal_length_anew(self) -> Bezier:
        gait = self.gait
        phases = np.linspace(0.0, 1.0, _FIT_SAMPLES)
        lengths = []
        for s in phases:
            q_e, v_e = self.lift(gait.theta_start + s * gait.theta_range, 0.0)
            lengths.append(vlip_terms(self.robot, q_e, v_e, CANONICAL_STANCE).length)
        fit = Bezier.fit(phases, np.array(lengths)[None, :], _FIT_DEGREE)
        fit.coefficients.flags.writeable = False  # shared (_PerGait)
        return fit

    def _free_force_ahead(self) -> _Ahead:
        """f_0 along the gait's own SS samples (the u_v of the standard control there), and
        its extremes ahead."""
        phases, forces = [], []
        for q_e, v_e in zip(self.gait.ss_q, self.gait.ss_v, strict=True):
            terms = self.vlip_terms(q_e, v_e)
            phases.append(terms.outputs.s)
            forces.append(self._effect(terms, self.linearising_control(terms.outputs).u)[0])
        forces = np.array(forces)
        return _Ahead(phases=np.array(phases), force=forces,
                      force_max=np.maximum.accumulate(forces[::-1])[::-1],
                      force_min=np.minimum.accumulate(forces[::-1])[::-1])

    def start(self, t: float, measurement: Measurement) -> None:
        """w starts at the measured COM distance: e = l - r(s)."""
        self.erg.reset(float(self.vlip_terms(measurement.q, measurement.v).x[0]))
        self._phase_acceleration = 0.0

    def nominal(self, s: float) -> tuple[float, float, float]:
        """r(s), r_s, r_ss; outside [0, 1] the fit is continued by its tangent (a
        high-degree fit diverges quickly outside the samples)."""
        curve = self.nominal_length
        if 0.0 <= s <= 1.0:
            return float(curve.value(s)[0]), float(curve.first(s)[0]), float(curve.second(s)[0])
        end = min(max(s, 0.0), 1.0)
        slope = float(curve.first(end)[0])
        return float(curve.value(end)[0]) + slope * (s - end), slope, 0.0

    @staticmethod
    def _symbolic_nominal(s: ca.SX, coefficients: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``nominal`` at a CasADi symbol, r(s)'s ``coefficients`` (a row) symbols too."""
        end = ca.fmin(ca.fmax(s, 0.0), 1.0)
        first = derivative_coefficients(coefficients)
        value, slope, curvature = (bezier_value(c, end)[0] for c in (
            coefficients, first, derivative_coefficients(first)))
        return value + slope * (s - end), slope, ca.if_else(s == end, curvature, 0.0)

    def _symbolic_sample(self, q: ca.SX, v: ca.SX, constraints: ConstraintSymbols,
                         nominal_length: ca.SX, sample: ca.SX, numbers: ca.SX) -> tuple:
        """The kernel's outputs: ``_VlipTerms`` and the ERG's update of the sample
        (``_Governed``) from ``sample`` (``_GovernorInput``) with the settings ``numbers``
        (``_GovernorNumbers``): eq. (7)'s rows for u_v within this sample's bounds, f_0 at
        its worst over the rest of the step, l = r(s) + x_1."""
        terms = self._symbolic_vlip_terms(q, v, constraints, nominal_length)
        governor = _GovernorInput(*(sample[k] for k in range(sample.numel())))
        limits = _GovernorNumbers(*(numbers[k] for k in range(numbers.numel())))
        mass = self.robot.symbolic().total_mass
        f_0 = terms.known_force + mass * terms.r_s * governor.phase_acceleration
        # The VLIP force range, and |Upsilon(u_v)| <= torque_limit.
        mapped = limits.torque_limit / ca.fmax(ca.mmax(ca.fabs(terms.dl_dq_b)), 1e-9)
        low = ca.fmax(limits.force_min, -mapped)
        high = ca.fmin(limits.force_max, mapped)
        r = terms.nominal_length
        c_x, c_w, c_lim = _vlip_rows(
            mass, self.gains, (low - f_0 + governor.fall, high - f_0 - governor.rise),
            (limits.length_min - r, limits.length_max - r))
        constraints = LinearConstraints(ca.vertcat(*(ca.horzcat(*row) for row in c_x)),
                                        ca.vertcat(*c_w), ca.vertcat(*c_lim))
        step = governed_step(ca.diag(ca.vertcat(*lyapunov_weights(mass, self.gains))),
                             self.erg.G, limits.kappa, limits.eta, limits.dt, terms.x, 0.0,
                             governor.w, constraints)
        governed = _Governed(f_0, low, high, *step,
                             u_governed=terms.u_standard + step.w * terms.u_per_offset)
        return terms.flat() + tuple(governed)

    def _symbolic_vlip_terms(self, q: ca.SX, v: ca.SX, constraints: ConstraintSymbols,
                             nominal_length: ca.SX) -> _VlipTerms:
        """``_VlipTerms`` in CasADi symbols, its ``outputs`` with the stance-knee row replaced
        by l - r(s) (r's coefficients ``nominal_length``)."""
        return self._symbolic_vlip(q, v, constraints, nominal_length)[0]

    def _symbolic_vlip(self, q: ca.SX, v: ca.SX, constraints: ConstraintSymbols,
                       nominal_length: ca.SX) -> tuple[_VlipTerms, ca.SX, SingleSupportTerms]:
        """``_VlipTerms``, the rows (4, 5) of its outputs' second derivatives in q_s'', and
        the SS terms they are made of."""
        terms, ss, jh = self._symbolic_outputs(q, v, constraints)
        q_e, v_e, Phi, drift = ss.q_e, ss.v_e, ss.Phi, ss.drift
        vlip = symbolic_vlip_terms(self.robot, q_e, v_e, CANONICAL_STANCE)
        # The body's mass from the kernel's inertia input: the kernel is shared by every body
        # of these kinematics, so it must not hold one body's mass as a constant.
        mass = self.robot.symbolic().total_mass
        # l'' = (p . p'' + |p'|^2 - l'^2) / l, p = COM - foot, p'' = J_com a_e + dJ_com v_e,
        # a_e = Phi a_s + [-stance drift; 0]: l'' = row a_s + drift.
        p, jacobian = vlip.com_from_foot, vlip.com_jacobian
        velocity = jacobian @ v_e
        com_drift = self.robot.symbolic().com_drift(q_e, v_e) - jacobian[:, :2] @ drift
        length_row = (p.T @ jacobian @ Phi).T / vlip.length
        length_drift = (p.T @ com_drift + velocity.T @ velocity
                        - vlip.length_rate**2) / vlip.length
        # y = l - r(s) - e: y'' = l'' - r_ss s'^2 - r_s s'', s'' = (Phi[0] a_s - (dJ v)_x) / width.
        width = constraints.theta_end - constraints.theta_start
        ds = terms.dtheta / width
        r, r_s, r_ss = self._symbolic_nominal(terms.s, nominal_length.T)
        row = length_row.T - r_s * Phi[0, :] / width
        inverse_d = terms.inverse_d
        i = self.length_row
        x = ca.vertcat(vlip.length - r, vlip.length_rate - r_s * ds)
        y, dy, LgLfh, Lf2h = (ca.SX(value) for value in (terms.y, terms.dy, terms.LgLfh,
                                                          terms.Lf2h))
        y[i], dy[i] = x[0], x[1]
        output_rows = ca.SX(jh)
        output_rows[i, :] = row
        LgLfh[i, :] = row @ inverse_d[:, :4]
        Lf2h[i] = (-row @ inverse_d[:, 4] + length_drift + r_s * drift[0] / width
                   - r_ss * ds**2)
        gravity_force = mass * (self.gravity * ca.cos(vlip.angle)
                                - vlip.length * vlip.angle_rate**2)
        # The torques are linear in the ERG's offset e of the COM-distance output.
        kp, kd = self.gains.kp, self.gains.kd
        per_offset = ca.DM.zeros(4)
        per_offset[i] = kp
        torques, pivots = solve_square(LgLfh, ca.horzcat(-kp * y - kd * dy - Lf2h, per_offset))
        # What torques u do, linear in u through a_s = D_s^-1 (B_s u - H_s): the VLIP force
        # u_v = gravity_force + m l'' and s'' = (Phi[0] a_s - (dJ v)_x) / width.
        rows = ca.vertcat(length_row.T, Phi[0, :] / width)
        effect_rows = rows @ inverse_d[:, :4]
        effect_offsets = -rows @ inverse_d[:, 4] + ca.vertcat(length_drift, -drift[0] / width)
        effect_rows[0, :] *= mass
        effect_offsets[0] = gravity_force + mass * effect_offsets[0]
        vlip_terms = _VlipTerms(
            terms._replace(y=y, dy=dy, LgLfh=LgLfh, Lf2h=Lf2h), x=x,
            nominal_length=r, length=vlip.length, length_rate=vlip.length_rate,
            gravity_force=gravity_force,
            known_force=gravity_force + mass * r_ss * ds**2, r_s=r_s,
            dl_dq_b=vlip.dl_dq_b, u_standard=torques[:, 0], u_per_offset=torques[:, 1],
            effect_rows=effect_rows, effect_offsets=effect_offsets, decoupling_pivots=pivots)
        return vlip_terms, output_rows, ss

    def _symbolic_recovery(self, q: ca.SX, v: ca.SX, constraints: ConstraintSymbols,
                           nominal_length: ca.SX) -> RecoveryTerms:
        terms, output_rows, ss = self._symbolic_vlip(q, v, constraints, nominal_length)
        return symbolic_recovery_terms(self.robot, q, v, ss, output_rows,
                                       terms.outputs.LgLfh)

    def vlip_terms(self, q: np.ndarray, v: np.ndarray) -> _VlipTerms:
        """The VLIP quantities at a canonical state (q, v) and the standard control's
        outputs: the stance-knee row replaced by l - r(s)."""
        return self._sample(q, v, _NO_GOVERNOR)[0]

    def _sample(self, q: np.ndarray, v: np.ndarray, governor: _GovernorInput
                ) -> tuple[_VlipTerms, _Governed]:
        """The kernel at a canonical state (q, v): the VLIP terms, and the ERG's step from
        ``governor``."""
        values = self._vlip_kernel(q, v, self._vlip_values, governor,
                                   self._governor_numbers, self.robot.inertia)
        outputs, terms = len(OUTPUT_FIELDS), len(OUTPUT_FIELDS) + len(_VLIP_FIELDS)
        return (_VlipTerms(OutputTerms(*values[:outputs]), *values[outputs:terms]),
                _Governed(*values[terms:]))

    def _effect(self, terms: _VlipTerms, u: np.ndarray) -> tuple[float, float]:
        """What torques u do at the state of ``terms``: u_v (VLIP) and s'' (1/s^2)."""
        # Summed term by term from the first, as the rollout's CasADi product does (BLAS may
        # fuse or reorder them, and Python 3.12's sum compensates): the same numbers.
        u = u.tolist()
        force, phase_acceleration = (
            reduce(operator.add, map(operator.mul, row, u)) + offset
            for row, offset in zip(terms.effect_rows.tolist(), terms.effect_offsets.tolist(),
                                   strict=True))
        return force, phase_acceleration

    def control(self, t: float, measurement: Measurement) -> Command:
        if self.use_erg and self.erg.w is None:
            self.start(t, measurement)
        # f_0 with r'' = r_ss s'^2 + r_s s'', s'' from the last sample (it depends on the
        # torques about to be chosen), and its rise and fall ahead on the nominal step.
        rise, fall = self.ahead.rise_and_fall(self.gait.phase(self.phase(measurement.q)))
        terms, governed = self._sample(measurement.q, measurement.v, _GovernorInput(
            self.erg.w if self.use_erg else 0.0, self._phase_acceleration, rise, fall))
        if terms.decoupling_pivots < SINGULAR_PIVOTS:
            # What np.linalg.solve raises for the HZD controller, a walk's controller failure.
            raise np.linalg.LinAlgError(
                f"singular decoupling matrix LgLf h (pivot ratio {terms.decoupling_pivots:.1e})")
        step, requested = None, terms.u_standard
        if self.use_erg:
            step = ErgStep.of_numbers(governed.w, governed.gamma, governed.lyapunov,
                                      governed.active, governed.halvings)
            self.erg.w, requested = step.w, governed.u_governed
        output = self._output(requested, terms.outputs)
        thrust = 0.0
        # The recovery's model is of a stance foot on the ground: no thrust while its
        # switch is open (a push that lifted it).
        if self.recovery is not None and measurement.contact[FEET.index(CANONICAL_STANCE)]:
            recovery = RecoveryTerms(*self._recovery_kernel(
                measurement.q, measurement.v, self._vlip_values, self.robot.inertia))
            requested = output.u_requested
            thrust = self.recovery.thrust(recovery, terms.outputs.theta, requested)
            output = self._output(requested + thrust * recovery.thrust_torques,
                                  terms.outputs)
        force, self._phase_acceleration = self._effect(terms, output.u)
        kp, kd = self.gains.kp, self.gains.kd
        f_0 = float(governed.f_0)
        standard = f_0 + self.mass * (-kp * terms.x[0] - kd * terms.x[1])
        vlip = VlipSample(
            length=terms.length, length_rate=terms.length_rate,
            reference=terms.nominal_length, governed=terms.nominal_length + (
                step.w if step is not None else 0.0),
            force=float(force), standard_force=float(standard),
            dl_dq_b=terms.dl_dq_b,
            force_bounds=(float(governed.force_low), float(governed.force_high)), erg=step)
        return Command(output.u, thrust, SsSample(output, vlip))

    # ----------------------------------------------------------------- rollouts
    def rollout_key(self) -> tuple:
        """What ``rollout_function`` depends on besides harpy's code and the kinematics."""
        kind = type(self)
        return (f"{kind.__module__}.{kind.__qualname__}", self.degree, self.gains,
                self.saturate, self.use_erg, self.phase_from_legs, self.length_row,
                self.gravity, tuple(self.erg.G.tolist()), self.ahead.phases.size,
                self.recovery.key() if self.recovery is not None else None)

    def rollout_function(self) -> ca.Function:
        """``control`` as a CasADi function, for a simulator that rolls many SS samples out
        in one evaluation (``harpy.sim.rollout``): (q, v, state, gait, ahead, momentum,
        governor, inertia) -> (u, thrust, next_state, record), at a canonical state (q, v)
        with the stance foot on the ground and the controller's ``state`` [w, s'']
        (``rollout_state``), the inputs after it ``rollout_inputs()``; u the applied torques
        (canonical), thrust the recovery's (N, 0 without), record the sample's
        ``ROLLOUT_RECORD``. The same arithmetic as ``control``."""
        symbolic = self.robot.symbolic()
        size = self._gait_values.size  # the virtual constraints' numbers, then r(s)'s
        q, v, state = ca.SX.sym("q", self.robot.nq), ca.SX.sym("v", self.robot.nq), ca.SX.sym(
            "state", 2)
        gait = ca.SX.sym("gait", size + _FIT_DEGREE + 1)
        ahead = ca.SX.sym("ahead", 4, self.ahead.phases.size)
        momentum = ca.SX.sym("momentum", 2, self.ahead.phases.size)  # the recovery's sigma
        numbers = ca.SX.sym("governor", len(_GovernorNumbers._fields))
        constraints = ConstraintSymbols.of(gait, self.degree)
        theta = (q[0] - symbolic.foot_position[CANONICAL_STANCE](q)[0] if self.phase_from_legs
                 else q[0])
        rise, fall = _symbolic_rise_and_fall(
            (theta - constraints.theta_start) / (constraints.theta_end - constraints.theta_start),
            ahead)
        w = state[0] if self.use_erg else 0.0
        values = dict(zip(OUTPUT_FIELDS + _VLIP_FIELDS + _Governed._fields,
                          self._symbolic_sample(q, v, constraints, gait[size:],
                                                ca.vertcat(w, state[1], rise, fall), numbers),
                          strict=True))
        w = values["w"] if self.use_erg else w
        requested = values["u_governed"] if self.use_erg else values["u_standard"]
        thrust = 0.0
        if self.recovery is not None:
            recovery = self._symbolic_recovery(q, v, constraints, gait[size:])
            thrust = self.recovery.symbolic_thrust(recovery, values["theta"], requested,
                                                   momentum)
            requested = requested + thrust * recovery.thrust_torques
        limit = numbers[_GovernorNumbers._fields.index("torque_limit")]
        saturated = ca.mmax(ca.fabs(requested)) > limit
        applied = (ca.if_else(saturated, ca.fmin(ca.fmax(requested, -limit), limit), requested)
                   if self.saturate else requested)
        force, phase_acceleration = ca.vertsplit(
            values["effect_rows"] @ applied + values["effect_offsets"])
        x = values["x"]
        standard = values["f_0"] + symbolic.total_mass * (-self.gains.kp * x[0]
                                                          - self.gains.kd * x[1])
        governed = values["nominal_length"] + (w if self.use_erg else 0.0)
        record = dict(u_requested=requested, saturated=saturated, force=force,
                      standard_force=standard, reference=values["nominal_length"],
                      governed=governed, w=w, **{name: values[name] for name in (
                          "s", "decoupling_pivots", "length", "length_rate", "dl_dq_b",
                          "force_low", "force_high", "gamma", "lyapunov", "active",
                          "halvings")})
        return ca.Function("vlip_erg_sample",
                           [q, v, state, gait, ahead, momentum, numbers, symbolic.inertia],
                           [applied, thrust, ca.vertcat(w, phase_acceleration),
                            ca.vertcat(*(record[name] for name, _ in ROLLOUT_RECORD))],
                           ["q", "v", "state", "gait", "ahead", "momentum", "governor",
                            "inertia"], ["u", "thrust", "next_state", "record"])

    def rollout_inputs(self) -> tuple[np.ndarray, ...]:
        """``rollout_function``'s inputs after the state, for the gait now (read-only)."""
        return (self._vlip_values, self.ahead.table, self._momentum_values,
                self._governor_numbers, self.robot.inertia)

    def rollout_state(self) -> np.ndarray:
        """[w, s'']: what the next sample starts from."""
        return np.array([self.erg.w if self.use_erg else 0.0, self._phase_acceleration])

    def resume(self, state: np.ndarray) -> None:
        """Go on from ``state`` ([w, s'']) after samples rolled out."""
        w, self._phase_acceleration = state.tolist()
        if self.use_erg:
            self.erg.w = w

    def rolled_out_samples(self, records: np.ndarray) -> list[VlipSample]:
        """The ``VlipSample`` of each rolled-out record (rows of ``ROLLOUT_RECORD``)."""
        samples, use_erg = [], self.use_erg
        for (length, rate, reference, governed, force, standard, low, high, *erg), dl_dq_b in zip(
                records[:, _SAMPLE_COLUMNS].tolist(), records[:, ROLLOUT_COLUMNS["dl_dq_b"]],
                strict=True):
            samples.append(VlipSample(length, rate, reference, governed, force, standard,
                                      dl_dq_b, (low, high),
                                      ErgStep.of_numbers(*erg) if use_erg else None))
        return samples


# The record's columns of a VlipSample's numbers, then of its ErgStep.
_SAMPLE_COLUMNS = [ROLLOUT_COLUMNS[name].start for name in (
    "length", "length_rate", "reference", "governed", "force", "standard_force", "force_low",
    "force_high", *ErgStep._fields)]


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
                  x0: np.ndarray, use_erg: bool, dt: float = ControlSettings().period,
                  force_bounds: tuple[float, float] | None = None) -> VlipRun:
    """The VLIP radial model m l'' = u_v - u_g(t) under the standard control (w = r) or the
    ERG, with ``reference(t)`` and ``gravity_term(t)`` (N) given, integrated exactly between
    samples (the closed loop is linear with the inputs held)."""
    from scipy.linalg import expm  # here: scipy.linalg takes a third of a second to import

    low, high = force_bounds or (settings.vlip_force_min, settings.vlip_force_max)
    kp, kd = gains.kp, gains.kd
    P = np.diag([mass * kp, mass])
    erg = ExplicitReferenceGovernor(P, kappa=settings.kappa, eta=settings.eta, dt=dt)
    times = np.arange(0.0, duration, dt)
    x = np.array(x0, dtype=float)
    erg.reset(float(reference(0.0)))
    # Closed loop with w held: x' = A x + B w, discretised exactly.
    A = np.array([[0.0, 1.0], [-kp, -kd]])
    augmented = np.zeros((3, 3))
    augmented[:2, :2], augmented[1, 2] = A, kp
    transition = expm(augmented * dt)
    record = {key: [] for key in ("length", "reference", "governed", "force")}
    for t in times:
        r, u_g = float(reference(t)), float(gravity_term(t))
        constraints = vlip_constraints(mass, gains, (low - u_g, high - u_g),
                                       (settings.length_min, settings.length_max))
        w = erg.update(x, r, constraints).w if use_erg else r
        force = u_g + mass * (-kp * (x[0] - w) - kd * x[1])
        for key, value in zip(record, (x[0], r, w, force), strict=True):
            record[key].append(value)
        x = (transition @ np.array([x[0], x[1], w]))[:2]
    return VlipRun(t=times, bounds=(low, high), **{k: np.array(v) for k, v in record.items()})
