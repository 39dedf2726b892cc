"""The contact-faithful plant: Harpy's 7-DOF dynamics with each foot a unilateral Coulomb
point contact, integrated over a control period with the inputs held.

A foot is in the air or on the ground; on the ground it sticks at an anchor or slides. At
the start of every integration step the modes of the feet on the ground are decided by
complementarity (``harpy.dynamics.coulomb``: stick, slide or separate) and held over the
step, whatever phase the gait expects:

- one foot sticking, the other in the air, no thrust: the pinned SS model of eq. (1) in its
  minimal coordinates, RK4 in ``substeps`` steps per period;
- both feet sticking at the start of a period, no push: eq. (6) with its damping, one RK4
  step of the period, projected back on the contacts (the DS model of the paper);
- anything else (a foot sliding, leaving, thrust with one foot down): the 7-DOF dynamics with
  the modes held, sliding friction -mu_k lambda_N against the slip, RK4 in ``substeps``
  steps, projected back on the rows each contact holds.

When every contact sticks, this is exactly the pinned SS and DS plant of the paper.

Events are looked for after every integration step: a foot in the air reaching the ground
(located by root-finding, then an impact solved by complementarity), a slip that stops or
reverses (the same impact solve, which brings the foot to rest or lets it slide on). The
touchdown of the foot the caller names (the swing foot past mid-step) ends the period there,
before its impact, which the phase loop applies.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np
import pinocchio as pin
from scipy.optimize import brentq

from harpy.dynamics.contact import REST_SPEED, ImpactResult
from harpy.dynamics.coulomb import (
    SLIDE,
    STICK,
    ContactMode,
    NoConsistentModeError,
    solve_contacts,
)
from harpy.dynamics.integration import rk4_step
from harpy.dynamics.robot import FEET, GROUND_TOLERANCE, Robot
from harpy.errors import InputError

AIR = "air"  # the mode of a foot off the ground
MODE_CODES = {AIR: 0, STICK: 1, SLIDE: 2}  # per-sample codes in the trajectory
# A foot at most this far below the ground at the start of a step is on it (m): the
# projections leave round-off of ~1e-14 m.
GROUND_SLACK = 1e-9
# A foot leaving the ground slower than this after an impact stays on it (m/s): sub-mm/s
# bounces are what a real sole's compliance absorbs, and taking them as flights would make
# a resting foot chatter through thousands of grazing impacts.
LIFT_OFF_SPEED = 1e-3
# The force on a foot in the air (N), shared and read-only.
NO_FORCE = np.zeros(2)
NO_FORCE.flags.writeable = False
# Delassus matrices worse conditioned than this mean a straight leg: the contact Jacobian
# has lost rank and the contact forces are no longer determined.
CONDITION_LIMIT = 1e10


class ContactError(Exception):
    """The contact problem has no physical answer here (singular Jacobian, no mode)."""


class PainleveError(ContactError):
    """No force-level answer (a sliding foot whose friction drives it into the ground): the
    step is taken at the velocity level instead (``ContactPlant._velocity_step``)."""


@dataclass
class FootContact:
    """A foot on the ground: sticking at ``anchor`` (x, z), or sliding along ``direction``."""

    mode: str
    anchor: np.ndarray | None = None
    direction: int = 0


@dataclass
class PlantState:
    """The 7-DOF state and the feet on the ground (those absent are in the air)."""

    q: np.ndarray
    v: np.ndarray
    ground: dict[str, FootContact]

    def copy(self) -> PlantState:
        return PlantState(self.q.copy(), self.v.copy(),
                          {foot: FootContact(c.mode, None if c.anchor is None
                                             else c.anchor.copy(), c.direction)
                           for foot, c in self.ground.items()})

    def mode(self, foot: str) -> str:
        contact = self.ground.get(foot)
        return AIR if contact is None else contact.mode


@dataclass(frozen=True)
class ContactEvent:
    """A foot changing mode (air, stick, slide) at time ``t`` (s, from the start of the
    period); a landing is an event from air even if the foot bounces off."""

    t: float
    foot: str
    before: str
    after: str


@dataclass(frozen=True)
class ImpactRecord:
    """An impact the plant applied itself (a foot landing that is not the step's touchdown,
    or a slip brought to rest)."""

    t: float
    feet: tuple[str, ...]
    impulses: dict[str, np.ndarray]
    modes: dict[str, str]


@dataclass
class PeriodResult:
    """One control period: the state at its end (or, when ``touchdown``, at the named foot's
    touchdown, before the impact), the contact forces at its start, what happened."""

    state: PlantState
    forces: dict[str, np.ndarray]      # N, (tangential, normal) per foot, at the start
    duration: float                    # s simulated (shorter than the period at touchdown)
    modes: dict[str, str] = field(default_factory=dict)  # at the start, feet on the ground
    touchdown: bool = False
    events: list[ContactEvent] = field(default_factory=list)
    impacts: list[ImpactRecord] = field(default_factory=list)


class ContactPlant:
    """Integrates Harpy with unilateral Coulomb feet (``robot.friction``) over a period."""

    def __init__(self, robot: Robot, substeps: int):
        self.robot = robot
        self.substeps = substeps
        self.friction = robot.friction
        self.damping = robot.params.double_support.damping
        self._pinned = {foot: robot.single_support(foot) for foot in FEET}
        self._pinned_steps = {foot: pinned.steps_kernel(substeps)
                              for foot, pinned in self._pinned.items()}
        # Robot.double_support_step with the forces at its start, one evaluation.
        self._double_support_step = robot.double_support_step_kernel()
        self._no_push = np.zeros(2)
        self._integrate = partial(pin.integrate, robot.model)

    # ----------------------------------------------------------------- forces
    def generalized_force(self, q: np.ndarray, u: np.ndarray, thrust: float,
                          push: np.ndarray | None) -> np.ndarray:
        tau = self.robot.generalized_force(q, u, thrust)
        if push is not None:
            tau += self.robot.torso_force_map(q) @ push
        return tau

    def _contacts(self, feet: tuple[str, ...]):
        return self.robot.contacts(feet, self.damping)

    def _slips(self, state: PlantState, feet: tuple[str, ...]) -> tuple[int, ...]:
        """A sliding foot's slip direction while it still moves; 0 for a foot at rest."""
        measured = self._contacts(feet).slips(state.q, state.v)
        return tuple(measured[k] if state.ground[foot].mode == SLIDE else 0
                     for k, foot in enumerate(feet))

    def _in_cone(self, force: np.ndarray) -> bool:
        return force[1] >= 0.0 and abs(force[0]) <= self.friction.mu_s * force[1]

    def decide(self, state: PlantState, tau: np.ndarray, t: float,
               events: list[ContactEvent]) -> tuple[tuple[str, ...], tuple[ContactMode, ...],
                                                    np.ndarray]:
        """The modes of the feet on the ground by complementarity; feet that separate leave
        ``state.ground``. Returns the feet still down, their modes and their forces."""
        feet = tuple(f for f in FEET if f in state.ground)
        if not feet:
            return (), (), np.zeros(0)
        contacts = self._contacts(feet)
        problem = contacts.contact_problem(state.q, state.v, tau)
        _check_rank(problem.G, feet)
        try:
            solution = solve_contacts(problem.G, problem.b, self.friction,
                                      self._slips(state, feet))
        except NoConsistentModeError as failure:
            raise PainleveError(str(failure)) from None
        kept, modes, forces = [], [], []
        for k, (foot, mode) in enumerate(zip(feet, solution.modes, strict=True)):
            contact = state.ground[foot]
            new = AIR if mode.mode == "separate" else mode.mode
            if new != contact.mode or (new == SLIDE and mode.direction != contact.direction):
                events.append(ContactEvent(t, foot, contact.mode, new))
            if new == AIR:
                del state.ground[foot]
                continue
            if new == STICK and contact.mode != STICK:
                contact.anchor = ground_anchor(self.robot, state.q, foot)
            contact.mode, contact.direction = new, mode.direction
            kept.append(foot)
            modes.append(mode)
            forces.append(solution.forces[2 * k:2 * k + 2])
        return tuple(kept), tuple(modes), (np.concatenate(forces) if forces else np.zeros(0))

    # ----------------------------------------------------------------- the period
    def period(self, state: PlantState, u: np.ndarray, thrust: float, dt: float,
               push: np.ndarray | None = None, stop_foot: str | None = None
               ) -> PeriodResult:
        """Advance ``state`` (not modified) by ``dt`` with the inputs held; stop at the
        touchdown of ``stop_foot`` if it reaches the ground."""
        state = state.copy()
        result = PeriodResult(state=state, forces={}, duration=0.0)
        if push is None and self._double_support_period(state, u, thrust, dt, result):
            return result
        t, h = 0.0, dt / self.substeps
        needs_decision = False  # the pinned SS model found its stance force out of the cone
        while t < dt * (1.0 - 1e-12) and not result.touchdown:
            decision = None
            stance = self._single_stick(state)
            if stance is None or needs_decision:
                decision = self._decision(state, u, thrust, push, t, result)
                stance = self._single_stick(state)
            if decision is not False and stance is not None and thrust == 0.0:
                advanced = self._single_support_span(state, stance, u, push, dt - t, t,
                                                     result, stop_foot)
                if advanced > 0.0:
                    needs_decision = advanced < (dt - t) * (1.0 - 1e-12)
                    t += advanced
                    continue
                # At the cone's edge the decision and the pinned model may disagree by
                # round-off: the 7-DOF step below settles it.
            if decision is None:
                decision = self._decision(state, u, thrust, push, t, result)
            step = min(h, dt - t)
            if decision is False:
                t += self._velocity_step(state, u, thrust, step, push, t, result)
            else:
                t += self._mode_step(state, *decision, u, thrust, step, push, t, result,
                                     stop_foot)
            needs_decision = False
        result.state, result.duration = state, t
        return result

    def _decision(self, state, u, thrust, push, t, result):
        """The feet on the ground and their modes, recorded as the sample's if first; False
        where the force-level problem has no answer (Painleve)."""
        try:
            feet, modes, forces = self.decide(
                state, self.generalized_force(state.q, u, thrust, push), t, result.events)
        except PainleveError:
            return False
        self._record_forces(result, feet, forces, [m.mode for m in modes])
        return feet, modes

    def push(self, state: PlantState, impulse: np.ndarray) -> list[ContactEvent]:
        """Apply a world impulse (x, z) in N s at the torso COM to ``state`` (in place): with
        feet on the ground, an impact solved by complementarity with that impulse."""
        generalized = self.robot.torso_force_map(state.q) @ impulse
        feet = tuple(f for f in FEET if f in state.ground)
        result = PeriodResult(state=state, forces={}, duration=0.0)
        if feet:
            self._impact(state, feet, 0.0, result, generalized)
        else:
            state.v = state.v + np.linalg.solve(self.robot.mass_matrix(state.q), generalized)
        return result.events

    def _single_stick(self, state: PlantState) -> str | None:
        """The foot, if exactly one sticks and the other is in the air."""
        if len(state.ground) != 1:
            return None
        foot, contact = next(iter(state.ground.items()))
        return foot if contact.mode == STICK else None

    @staticmethod
    def _record_forces(result: PeriodResult, feet: tuple[str, ...], forces, modes) -> None:
        """The contact forces and modes at the start of the period (the sample's), once."""
        if result.forces:
            return
        forces = np.array(forces, dtype=float)  # a copy: the views below are the result's
        result.forces = dict.fromkeys(FEET, NO_FORCE)
        for k, foot in enumerate(feet):
            result.forces[foot] = forces[2 * k:2 * k + 2]
        result.modes = dict(zip(feet, modes, strict=True))

    def _double_support_period(self, state, u, thrust, dt, result) -> bool:
        """Eq. (6) over the period, if both feet stick and their forces lie in the cone."""
        if len(state.ground) != 2 or any(c.mode != STICK for c in state.ground.values()):
            return False
        anchors = np.concatenate([state.ground[foot].anchor for foot in FEET])
        forces, q, v, delassus = self._double_support_step(state.q, state.v, u, thrust,
                                                           anchors, dt)
        _check_rank(delassus, FEET)
        if not (self._in_cone(forces[:2]) and self._in_cone(forces[2:])):
            return False
        state.q, state.v = q, v
        self._record_forces(result, FEET, forces, [STICK, STICK])
        result.duration = dt
        return True

    def _single_support_span(self, state, stance, u, push, span, t0, result,
                             stop_foot) -> float:
        """The pinned SS model over ``span`` in ``substeps`` RK4 steps, while the stance
        force stays in the cone at each step's start; returns the time advanced (up to the
        swing foot's landing, located on the re-integration from the start)."""
        swing = FEET[1 - FEET.index(stance)]
        steps = self._pinned_steps[stance]
        anchor = state.ground[stance].anchor
        push = self._no_push if push is None else push
        q_s0, v_s0 = state.q[2:], state.v[2:]
        q_s, v_s, forces, heights, q_e, v_e = steps(q_s0, v_s0, u, push, span / self.substeps)
        done = 0  # the steps whose stance force at their start is in the cone
        while done < self.substeps and self._in_cone(forces[done]):
            done += 1
        if done == 0:
            return 0.0
        self._record_forces(result, (stance,), forces[0], [STICK])
        advanced = span * done / self.substeps
        level = min(0.0, heights[0] - GROUND_SLACK)
        landed = heights[done] <= level
        if landed:
            # Each try integrates ``done`` steps of tau / done, as the span did.
            advanced = brentq(lambda tau: steps(q_s0, v_s0, u, push, tau / done)[3][done]
                              - level, 1e-9, advanced, xtol=1e-12)
            q_s, v_s = steps(q_s0, v_s0, u, push, advanced / done)[:2]
        if done == self.substeps and not landed:
            state.q, state.v = q_e, v_e
            state.q[:2] += anchor
        else:
            state.q, state.v = self._pinned[stance].embed(q_s[done - 1], v_s[done - 1],
                                                          tuple(anchor))
        if landed:
            self._touchdown(state, swing, t0 + advanced, result, stop_foot)
        return advanced

    def _mode_step(self, state, feet, modes, u, thrust, h, push, t0, result,
                   stop_foot) -> float:
        """One RK4 step of the 7-DOF model with ``modes`` of ``feet`` held; returns its
        length (shorter when a foot in the air lands inside it)."""
        contacts = self._contacts(feet) if feet else None
        model, data = self.robot.model, self.robot.data

        def acceleration(q, v):
            tau = self.generalized_force(q, u, thrust, push)
            if contacts is None:
                return pin.aba(model, data, q, v, tau).copy()
            return contacts.mode_acceleration(q, v, tau, modes)[0]

        q0, v0 = state.q.copy(), state.v.copy()

        def step(span):
            q, v = rk4_step(q0, v0, span, acceleration, self._integrate)
            return self._project(q, v, feet, modes, state)

        state.q, state.v = step(h)
        span, event, foot_of_event = h, None, None
        for foot in FEET:
            when = None
            if foot not in state.ground:
                level = min(0.0, float(self.robot.foot_position(q0, foot)[1]) - GROUND_SLACK)
                if self.robot.foot_position(state.q, foot)[1] <= level:
                    def height(tau, foot=foot, level=level):
                        return float(self.robot.foot_position(step(tau)[0], foot)[1]) - level

                    when, kind = brentq(height, 1e-12, h, xtol=1e-12), "landing"
            elif state.ground[foot].mode == SLIDE:
                direction = state.ground[foot].direction
                if self._slip_speed(state.q, state.v, foot) * direction <= REST_SPEED:
                    # The slip stops inside the step: located where the foot comes to rest
                    # (at once for a foot that was to slide from rest and does not move).
                    def slip(tau, foot=foot, direction=direction):
                        return self._slip_speed(*step(tau), foot) * direction - REST_SPEED

                    # Moving at the start of the step (once on the contact rows)?
                    moving = slip(1e-12) > 0.0
                    when = brentq(slip, 1e-12, h, xtol=1e-12) if moving else 1e-12
                    kind = "rest"
            if when is not None and when < span:
                span, event, foot_of_event = when, kind, foot
        if event is not None:
            state.q, state.v = step(span)
        if event == "landing":
            self._touchdown(state, foot_of_event, t0 + span, result, stop_foot)
        elif event == "rest":
            # At rest it sticks where it is; the next step's decision says if it stays.
            state.ground[foot_of_event] = FootContact(
                STICK, ground_anchor(self.robot, state.q, foot_of_event))
            result.events.append(ContactEvent(t0 + span, foot_of_event, SLIDE, STICK))
            held = tuple(f for f in FEET if f in state.ground)
            state.q, state.v = self._project(
                state.q, state.v, held, tuple(ContactMode(state.ground[f].mode,
                                                          state.ground[f].direction)
                                              for f in held), state)
        return span

    def _slip_speed(self, q: np.ndarray, v: np.ndarray, foot: str) -> float:
        return float(self.robot.foot_velocity(q, v, foot)[0])

    def _velocity_step(self, state, u, thrust, h, push, t0, result) -> float:
        """One step at the velocity level (Stewart and Trinkle's time stepping): the
        velocity after ``h`` solves the impact problem of the feet on the ground with the
        impulse (tau - h(q, v)) h, then q moves with it. Taken where the force-level problem
        has no answer (Painleve), where it lets the foot jam or slide as impulses allow."""
        feet = tuple(f for f in FEET if f in state.ground)
        tau = self.generalized_force(state.q, u, thrust, push)
        impulse = (tau - self.robot.bias(state.q, state.v)) * h
        impact = self._impact(state, feet, t0 + h, result, impulse)
        self._record_forces(result, feet, np.concatenate([impact.impulses[f] for f in feet])
                            / h, [impact.modes[f] for f in feet])
        state.q = self._integrate(state.q, state.v * h)
        return h

    def _project(self, q, v, feet, modes, state) -> tuple[np.ndarray, np.ndarray]:
        """Back on the rows the contacts hold: a sticking foot at its anchor and at rest, a
        sliding foot at z = 0 with no normal velocity (Gauss-Newton, then the
        kinetic-energy-metric projection of v)."""
        if not feet:
            return q, v
        contacts = self._contacts(feet)
        rows, targets = [], []
        for k, (foot, mode) in enumerate(zip(feet, modes, strict=True)):
            if mode.mode == STICK:
                rows += [2 * k, 2 * k + 1]
                targets += list(state.ground[foot].anchor)
            else:
                rows.append(2 * k + 1)
                targets.append(0.0)
        target = np.array(targets)
        for _ in range(3):
            position = np.hstack(list(contacts.positions(q).values()))[rows]
            residual = position - target
            if np.max(np.abs(residual)) < 1e-14:
                break
            jacobian = contacts.jacobian(q)[rows]
            q = pin.integrate(self.robot.model, q, np.linalg.lstsq(jacobian, -residual,
                                                                   rcond=None)[0])
        jacobian = contacts.jacobian(q)[rows]
        mass = self.robot.mass_matrix(q)
        Minv_JT = np.linalg.solve(mass, jacobian.T)
        v = v - Minv_JT @ np.linalg.solve(jacobian @ Minv_JT, jacobian @ v)
        return q, v

    def _touchdown(self, state, foot, t, result, stop_foot) -> None:
        if foot == stop_foot:
            result.touchdown = True
            return
        self._impact(state, tuple(f for f in FEET if f in state.ground or f == foot), t,
                     result, landing=foot)

    def _impact(self, state, feet, t, result, impulse=None, landing=None) -> ImpactResult:
        """A complementarity impact of ``feet`` (with an external generalized ``impulse``,
        N s): each sticks, slides or leaves. The ``landing`` foot's event is recorded even
        when it bounces straight off (air to air)."""
        impact = self._contacts(feet).complementarity_impact(state.q, state.v, impulse)
        before = {foot: state.mode(foot) for foot in feet}
        state.v = impact.v_plus
        result.impacts.append(ImpactRecord(t, feet, impact.impulses, impact.modes))
        for foot in feet:
            state.ground.pop(foot, None)
        state.ground.update(ground_after_impact(self.robot, state.q, state.v, feet))
        for foot in feet:
            if state.mode(foot) != before[foot] or foot == landing:
                result.events.append(ContactEvent(t, foot, before[foot], state.mode(foot)))
        return impact


def _check_rank(delassus: np.ndarray, feet: tuple[str, ...]) -> None:
    """A ContactError where the feet's contact Jacobian has lost rank (a straight leg): the
    contact forces are then not determined."""
    condition = np.linalg.cond(delassus)
    if condition > CONDITION_LIMIT:
        raise ContactError(
            f"contact Jacobian of the {' and '.join(feet)} foot lost rank (Delassus"
            f" condition {condition:.1e}): a leg is straight")


def ground_anchor(robot: Robot, q: np.ndarray, foot: str) -> np.ndarray:
    """Where a foot that starts to stick is held: on the ground plane (x, 0) below where it
    is. A foot is found on the ground only to within a tolerance (a landing to
    ``GROUND_SLACK`` below it, a starting configuration to ``GROUND_TOLERANCE``, projections
    to round-off); held where it was found, it would carry force off the floor for as long
    as it sticks. The next period's projection or pinned embedding puts it on the plane."""
    return np.array([robot.foot_position(q, foot)[0], 0.0])


def ground_after_impact(robot: Robot, q: np.ndarray, v: np.ndarray, feet: tuple[str, ...]
                        ) -> dict[str, FootContact]:
    """The feet of ``feet`` still on the ground after an impact that left velocity v: a
    foot rising faster than ``LIFT_OFF_SPEED`` has left; one at rest sticks where it is;
    one moving along the ground slides that way. (A foot that the impact left slower is on
    the ground carrying no impulse: the next step's decision says whether it stays.)"""
    ground = {}
    for foot in feet:
        if robot.foot_velocity(q, v, foot)[1] > LIFT_OFF_SPEED:
            continue
        slip = robot.contacts((foot,)).slips(q, v)[0]
        ground[foot] = (FootContact(SLIDE, None, slip) if slip
                        else FootContact(STICK, ground_anchor(robot, q, foot)))
    return ground


def initial_ground(robot: Robot, q: np.ndarray, feet: tuple[str, ...]
                   ) -> dict[str, FootContact]:
    """Those of ``feet`` that are on the ground (within ``GROUND_TOLERANCE``), sticking where
    they are; the others are in the air. A foot below the ground is an InputError."""
    ground = {}
    for foot in feet:
        position = robot.foot_position(q, foot).copy()
        if position[1] < -GROUND_TOLERANCE:
            raise InputError(f"the {foot} foot starts {-position[1]:.6f} m below the ground;"
                             " start from a configuration with both feet at or above z = 0")
        if position[1] <= GROUND_TOLERANCE:
            ground[foot] = FootContact(STICK, ground_anchor(robot, q, foot))
    return ground
