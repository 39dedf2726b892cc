"""The supervisor: the phase machine a robot runs (paper section II), from what it measures.

Single support (SS) runs until the swing foot's contact switch closes past
``touchdown_guard`` of the step's phase; from then on the switch is armed, so that the
supervisor reacts to the touchdown at once (``Command.arm``). Double support (DS) runs for
the gait's DS duration, a whole number of control periods; then SS of the next step, with
the legs relabelled (R_s^d): the leg that arrived is the stance leg.

The phase controllers work in the gait's canonical labels (stance = ``CANONICAL_STANCE``)
with the stance foot's contact point, where it touched down, as origin: the supervisor hands
them the measurement so (``canonical``) and maps their torques back to the physical joints.
In DS the canonical stance is the leg that has just arrived, as after eq. (3)'s R_s^d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from harpy.control.ds_mpc import DsSample, state_distance
from harpy.control.gait import Gait, other_leg
from harpy.control.hzd import OutputTerms, SsSample
from harpy.control.interface import Command, Measurement
from harpy.dynamics.robot import CANONICAL_STANCE, FEET
from harpy.errors import ParameterError

PHASE_SS, PHASE_DS = 0, 1


class SsController(Protocol):
    """What the supervisor asks of an SS controller (``HzdController`` and its kind): its
    measurements are canonical, its diagnostics an ``SsSample``."""

    gait: Gait

    def use_gait(self, gait: Gait) -> None: ...

    def start(self, t: float, measurement: Measurement) -> None: ...

    def control(self, t: float, measurement: Measurement) -> Command: ...

    def output_terms(self, q: np.ndarray, v: np.ndarray) -> OutputTerms: ...

    def phase(self, q: np.ndarray) -> float:
        """theta at a canonical configuration (the gait's ``phase`` maps it to s)."""
        ...


class DsController(Protocol):
    """What the supervisor asks of a DS controller: canonical measurements, ``t`` from the
    impact, diagnostics a ``DsSample``. ``reset`` forgets what earlier walks left (a warm
    start), so that a walk is a function of its start."""

    def reset(self) -> None: ...

    def use_gait(self, gait: Gait) -> None: ...

    def start(self, t: float, measurement: Measurement) -> None: ...

    def control(self, t: float, measurement: Measurement) -> Command: ...


@dataclass(frozen=True)
class SupervisorSettings:
    touchdown_guard: float = 0.5  # phase s before which a closing swing switch is not the
    #                               touchdown (a scuff early in the swing)


class StepToStep(Protocol):
    """The event-based update of the next step (``harpy.control.step_to_step``)."""

    def next_gait(self, t: float, measurement: Measurement) -> Gait:
        """The gait of the step that starts with the touchdown at ``t`` (s), measured in the
        world frame and the physical legs' coordinates."""
        ...

    def reset(self) -> None:
        """A walk starts: forget the touchdowns of earlier walks."""
        ...


class SupervisorSample(NamedTuple):
    """The supervisor's record of one sample (``Command.diagnostics``)."""

    phase: int          # PHASE_SS or PHASE_DS
    step: int           # the step: its SS, touchdown and DS
    stance: str         # physical leg in the canonical stance role (in DS: the arriving one)
    stance_x: float     # m, world x of the canonical origin (that leg's contact point)
    gait: Gait          # the step's gait
    phase_time: float   # s since the phase began
    s: float            # SS phase of the gait (nan in DS)
    started: bool       # this sample began its phase
    ends: bool          # the phase ends after this sample (the DS's last)
    controller: SsSample | DsSample  # the phase controller's own record


class Invariance(NamedTuple):
    """How far a canonical state is from the gait's x_s0 (hybrid invariance)."""

    error: float  # state distance in MPC tracking scales (``state_distance``)
    y: float      # max |y| of the virtual constraints, rad
    dy: float     # max |y'|, rad/s


class Supervisor:
    """SS, touchdown, DS, relabel, and again, for ``gait`` with the phase controllers
    ``ss_controller`` and ``ds_controller`` at the control ``period`` (s); with
    ``step_to_step``, each touchdown chooses the gait of the coming step (its DS target and
    its SS)."""

    def __init__(self, robot, gait: Gait, ss_controller: SsController,
                 ds_controller: DsController, period: float,
                 settings: SupervisorSettings | None = None,
                 step_to_step: StepToStep | None = None):
        self.robot = robot
        self.gait = self.first_gait = gait
        self.ss_controller = ss_controller
        self.ds_controller = ds_controller
        self.period = period
        self.settings = settings or SupervisorSettings()
        self.step_to_step = step_to_step
        samples = gait.ds_duration / period
        self.ds_samples = round(samples)
        if not math.isclose(samples, self.ds_samples, rel_tol=1e-9):
            raise ParameterError(
                f"the gait's DS duration {gait.ds_duration} s is not a whole number of control"
                f" periods ({period} s): design the gait with a double_support.duration"
                " that is a multiple of the control period")
        self.mpc_settings = robot.params.mpc
        self.phase, self.step, self.stance, self.stance_x = PHASE_SS, 0, CANONICAL_STANCE, 0.0
        self._phase_start, self._ds_sample = 0.0, 0
        self._fresh = False  # the phase has begun and not yet had its first sample
        self._armed = False  # the swing foot's touchdown ends SS

    # ----------------------------------------------------------------- frames
    def canonical(self, measurement: Measurement) -> Measurement:
        """The measurement as the phase controllers see it: canonical labels, the stance
        foot's contact point at the origin."""
        if self.stance == CANONICAL_STANCE:
            q, v, contact = measurement.q.copy(), measurement.v, measurement.contact
        else:
            swap = self.robot.swap_permutation
            q, v = measurement.q[swap], measurement.v[swap]
            contact = measurement.contact[::-1]
        q[0] -= self.stance_x
        return Measurement(q, v, contact)

    def _physical_inputs(self, command: Command) -> np.ndarray:
        u = command.u
        return u if self.stance == CANONICAL_STANCE else self.robot.swap_inputs(u)

    def _contact_point(self, measurement: Measurement, leg: str) -> float:
        return float(self.robot.foot_position(measurement.q, leg)[0])

    # ----------------------------------------------------------------- queries
    def phase_of(self, measurement: Measurement) -> float:
        """The gait's SS phase s at ``measurement`` (pushes are timed by it)."""
        return self.gait.phase(self.ss_controller.phase(self.canonical(measurement).q))

    def upcoming(self, measurement: Measurement) -> tuple[int, int]:
        """The phase and the step that ``control`` will run at ``measurement``."""
        if self.phase == PHASE_SS:
            touchdown = self._armed and measurement.contact[FEET.index(other_leg(self.stance))]
            return (PHASE_DS if touchdown else PHASE_SS), self.step
        if self._ds_sample == self.ds_samples:
            return PHASE_SS, self.step + 1
        return PHASE_DS, self.step

    @property
    def running_ss(self) -> bool:
        """In SS past its first sample: a sample here only runs the SS controller, unless
        the swing foot touches down."""
        return self.phase == PHASE_SS and not self._fresh

    def phase_time(self, t: float | np.ndarray) -> float | np.ndarray:
        """s since the phase began, at ``t`` (a time or an array of them)."""
        return t - self._phase_start

    def ran_ss(self, s: float) -> None:
        """SS samples ran outside ``control`` (rolled out, ``harpy.sim.rollout``), the last at
        phase ``s``: the touchdown armed as ``control`` arms it."""
        self._armed = s > self.settings.touchdown_guard

    def invariance(self, measurement: Measurement) -> Invariance:
        """The distance of ``measurement`` (canonical in this phase's frame) to x_s0."""
        m = self.canonical(measurement)
        terms = self.ss_controller.output_terms(m.q, m.v)
        return Invariance(state_distance(m.q, m.v, self.gait.q0, self.gait.v0,
                                         self.mpc_settings),
                          float(np.abs(terms.y).max()), float(np.abs(terms.dy).max()))

    # ----------------------------------------------------------------- the machine
    def reset(self, t: float, measurement: Measurement, phase: int = PHASE_SS,
              stance: str = CANONICAL_STANCE, step: int = 0) -> None:
        """Start a walk in ``phase`` of ``step`` at ``t`` with the physical ``stance`` leg
        down, on the first gait, nothing kept from an earlier walk."""
        self.ds_controller.reset()
        if self.step_to_step is not None:
            self.step_to_step.reset()
            self._use_gait(self.first_gait)
        self.phase, self.step, self.stance = phase, step, stance
        self.stance_x = self._contact_point(measurement, stance)
        self._start(t, measurement)

    def _use_gait(self, gait: Gait) -> None:
        self.gait = gait
        self.ss_controller.use_gait(gait)
        self.ds_controller.use_gait(gait)

    def _start(self, t: float, measurement: Measurement) -> None:
        self._phase_start, self._ds_sample = t, 0
        self._fresh, self._armed = True, False
        controller = self.ss_controller if self.phase == PHASE_SS else self.ds_controller
        controller.start(0.0, self.canonical(measurement))

    def control(self, t: float, measurement: Measurement) -> Command:
        """The command for the period from ``t``: the phase machine, then its controller."""
        if self.phase == PHASE_SS:
            swing = other_leg(self.stance)
            if measurement.contact[FEET.index(swing)] and self._armed:
                self.phase, self.stance = PHASE_DS, swing
                self.stance_x = self._contact_point(measurement, swing)
                if self.step_to_step is not None:
                    self._use_gait(self.step_to_step.next_gait(t, measurement))
                self._start(t, measurement)
        elif self._ds_sample == self.ds_samples:
            self.phase, self.step = PHASE_SS, self.step + 1
            self._start(t, measurement)
        started, self._fresh = self._fresh, False
        phase_time = self.phase_time(t)
        canonical = self.canonical(measurement)
        if self.phase == PHASE_SS:
            command = self.ss_controller.control(phase_time, canonical)
            s = command.diagnostics.output.terms.s
            self.ran_ss(s)
            arm = other_leg(self.stance) if self._armed else None
            ends = False
        else:
            command = self.ds_controller.control(self._ds_sample * self.period, canonical)
            self._ds_sample += 1
            s, arm, ends = math.nan, None, self._ds_sample == self.ds_samples
        sample = SupervisorSample(self.phase, self.step, self.stance, self.stance_x,
                                  self.gait, phase_time, s, started, ends,
                                  command.diagnostics)
        return Command(self._physical_inputs(command), command.thrust, sample, arm)
