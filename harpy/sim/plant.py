"""Plants: what stands for the robot in a walk. A plant holds the true state, advances it one
control period under a command (``harpy.control.interface.Command``) and returns what the
sensors measure beside what really happened (``PlantStep``). The controllers see only the
measurement, so the same controllers run on every plant: ``ContactPlant`` here, the
default, and ``harpy.sim.mujoco_plant.MujocoPlant`` on MuJoCo.

``ContactPlant`` is Harpy's 7-DOF dynamics with each foot a unilateral Coulomb point contact
(``harpy.dynamics.contact_model``), integrated over a control period with the inputs held.
At the start of every integration step the modes of the feet on the ground are decided by
complementarity (stick, slide or separate) and held over the step, whatever phase the gait
expects:

- one foot sticking, the other in the air: the pinned SS model of eq. (1) in its minimal
  coordinates, RK4 in ``substeps`` steps per period;
- both feet sticking at the start of a period, no push: eq. (6) with its damping, one RK4
  step of the period, projected back on the contacts (the DS model of the paper);
- anything else (a foot sliding, leaving, both feet down with a push): the 7-DOF dynamics with
  the modes held, sliding friction -mu_k lambda_N against the slip, RK4 in ``substeps``
  steps, projected back on the rows each contact holds.

When every contact sticks, this is exactly the pinned SS and DS plant of the paper.

Events are looked for after every integration step: a foot in the air reaching the ground
(located by root-finding, then an impact solved by complementarity), a slip that stops or
reverses (the same impact solve, which brings the foot to rest or lets it slide on). The
landing of the foot a command arms ends the period there, after its impact.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial
from typing import Protocol

import numpy as np
import pinocchio as pin

from harpy.control.interface import Command, Measurement
from harpy.dynamics.contact import REST_SPEED, ImpactResult
from harpy.dynamics.contact_model import (
    AIR,
    NO_FORCE,
    ContactEvent,
    ContactModel,
    FootContact,
    Ground,
    PainleveError,
    check_rank,
    ground_anchor,
    initial_ground,
    landing_level,
    mode_of,
)
from harpy.dynamics.coulomb import SLIDE, STICK, ContactMode
from harpy.dynamics.integration import rk4_step, root
from harpy.dynamics.robot import FEET, Robot

# A mode step this short made no progress: a foot put to rest that the next decision slides
# again at once, neither mode consistent (a foot at its cone's edge with mu_k = mu_s). After
# ZENO_STEPS of them in a row a velocity-level step settles the modes by impulses.
ZENO_SPAN = 1e-9  # s
ZENO_STEPS = 3


@dataclass
class PlantState:
    """The 7-DOF state (world frame, physical legs) and the feet on the ground."""

    q: np.ndarray
    v: np.ndarray
    ground: Ground

    def copy(self) -> PlantState:
        return PlantState(self.q.copy(), self.v.copy(),
                          {foot: FootContact(c.mode, None if c.anchor is None
                                             else c.anchor.copy(), c.direction)
                           for foot, c in self.ground.items()})

    def mode(self, foot: str) -> str:
        return mode_of(self.ground, foot)


@dataclass(frozen=True)
class ImpactRecord:
    """An impact the plant applied: at time ``t`` (s, from the start of the period), of
    ``feet`` (those on the ground and the landing one), from the state (q, v_minus) to
    v_plus, with the impulses (tangential, normal; N s) and modes it gave; ``landing`` the
    foot whose landing it was, if any (a push's or a slip's impact has none)."""

    t: float
    feet: tuple[str, ...]
    q: np.ndarray
    v_minus: np.ndarray
    v_plus: np.ndarray
    impulses: dict[str, np.ndarray]
    modes: dict[str, str]
    landing: str | None = None


@dataclass
class PlantStep:
    """One control period: the measurement at its end (or at the armed foot's touchdown,
    after the impact, when ``touchdown``), the true state there, the contact forces and
    modes at its start (the sample's), and what happened in it."""

    measurement: Measurement
    state: PlantState
    forces: dict[str, np.ndarray]      # N, (tangential, normal) per foot, at the start
    duration: float                    # s simulated (shorter than the period at touchdown)
    modes: dict[str, str] = field(default_factory=dict)  # at the start, feet on the ground
    touchdown: bool = False
    events: list[ContactEvent] = field(default_factory=list)
    impacts: list[ImpactRecord] = field(default_factory=list)


class Plant(Protocol):
    """What the walk asks of a plant. ``robot`` is the true body it integrates (its
    kinematics are the controllers' model's); ``state`` the true state now (after
    ``reset``)."""

    robot: Robot
    state: PlantState | None

    def reset(self, q: np.ndarray, v: np.ndarray) -> Measurement:
        """Start from (q, v), world frame: the feet at or above the ground."""
        ...

    def advance(self, command: Command, duration: float,
                push: np.ndarray | None = None) -> PlantStep:
        """``duration`` seconds with the command held, and a world force ``push`` (x, z;
        N) on the torso COM if given."""
        ...

    def push(self, impulse: np.ndarray) -> tuple[Measurement, list[ContactEvent]]:
        """An impulse (x, z; N s) on the torso COM, now: the measurement after it and the
        contact events it made."""
        ...


class ContactPlant:
    """Integrates Harpy with unilateral Coulomb feet (``robot.friction``): the rigid plant."""

    def __init__(self, robot: Robot, substeps: int):
        self.robot = robot
        self.substeps = substeps
        self.contact = ContactModel(robot)
        self._pinned = {foot: robot.single_support(foot) for foot in FEET}
        self._pinned_steps = {foot: pinned.steps_kernel(substeps)
                              for foot, pinned in self._pinned.items()}
        # Robot.double_support_step with the forces at its start, one evaluation.
        self._double_support_step = robot.double_support_step_kernel()
        self._no_push = np.zeros(2)
        self._inertia = robot.inertia
        self._integrate = partial(pin.integrate, robot.model)
        self.state: PlantState | None = None

    # ----------------------------------------------------------------- Plant
    def reset(self, q: np.ndarray, v: np.ndarray) -> Measurement:
        q, v = np.array(q, dtype=float), np.array(v, dtype=float)
        self.state = PlantState(q, v, initial_ground(self.robot, q))
        return self.measure(self.state)

    def advance(self, command: Command, duration: float,
                push: np.ndarray | None = None) -> PlantStep:
        step = self.period(self.state, command.u, command.thrust, duration, push,
                           stop_foot=command.arm)
        self.state = step.state
        step.measurement = self.measure(step.state)
        return step

    def push(self, impulse: np.ndarray) -> tuple[Measurement, list[ContactEvent]]:
        """Apply a world impulse (x, z) in N s at the torso COM: with feet on the ground, an
        impact solved by complementarity with that impulse."""
        state = self.state
        generalized = self.robot.torso_force_map(state.q) @ impulse
        feet = tuple(f for f in FEET if f in state.ground)
        result = self._empty_step(state)
        if feet:
            self._impact(state, feet, 0.0, result, generalized)
        else:
            state.v = state.v + np.linalg.solve(self.robot.mass_matrix(state.q), generalized)
        return self.measure(state), result.events

    @staticmethod
    def measure(state: PlantState) -> Measurement:
        """The sensors of the rigid plant: exact, a foot's switch closed while it is on the
        ground."""
        return Measurement(q=state.q.copy(), v=state.v.copy(),
                           contact=tuple(foot in state.ground for foot in FEET))

    # ----------------------------------------------------------------- forces
    def generalized_force(self, q: np.ndarray, u: np.ndarray, thrust: float,
                          push: np.ndarray | None) -> np.ndarray:
        tau = self.robot.generalized_force(q, u, thrust)
        if push is not None:
            tau += self.robot.torso_force_map(q) @ push
        return tau

    @staticmethod
    def _empty_step(state: PlantState) -> PlantStep:
        return PlantStep(measurement=None, state=state, forces={}, duration=0.0)

    # ----------------------------------------------------------------- the period
    def period(self, state: PlantState, u: np.ndarray, thrust: float, dt: float,
               push: np.ndarray | None = None, stop_foot: str | None = None) -> PlantStep:
        """Advance ``state`` (not modified) by ``dt`` with the inputs held; stop at the
        touchdown of ``stop_foot`` (after its impact) if it reaches the ground. The step's
        ``measurement`` is left to ``advance``."""
        state = state.copy()
        result = self._empty_step(state)
        if push is None and self._double_support_period(state, u, thrust, dt, result):
            return result
        t, h = 0.0, dt / self.substeps
        needs_decision = False  # the pinned SS model found its stance force out of the cone
        stalled = 0  # mode steps in a row shorter than ZENO_SPAN
        while t < dt * (1.0 - 1e-12) and not result.touchdown:
            decision = None
            stance = self.sticking_alone(state)
            if stance is None or needs_decision:
                decision = self._decision(state, u, thrust, push, t, result)
                stance = self.sticking_alone(state)
            if decision is not False and stance is not None:
                advanced = self._single_support_span(state, stance, u, thrust, push, dt - t,
                                                     t, result, stop_foot)
                if advanced > 0.0:
                    needs_decision = advanced < (dt - t) * (1.0 - 1e-12)
                    t += advanced
                    continue
                # At the cone's edge the decision and the pinned model may disagree by
                # round-off: the 7-DOF step below settles it.
            if decision is None:
                decision = self._decision(state, u, thrust, push, t, result)
            step = min(h, dt - t)
            if decision is False or stalled >= ZENO_STEPS:
                t += self._velocity_step(state, u, thrust, step, push, t, result)
                stalled = 0
            else:
                span = self._mode_step(state, *decision, u, thrust, step, push, t, result,
                                       stop_foot)
                t += span
                stalled = stalled + 1 if span < ZENO_SPAN else 0
            needs_decision = False
        result.state, result.duration = state, t
        return result

    def _decision(self, state, u, thrust, push, t, result):
        """The feet on the ground and their modes, recorded as the sample's if first; False
        where the force-level problem has no answer (Painleve)."""
        try:
            feet, modes, forces = self.contact.decide(
                state.q, state.v, state.ground,
                self.generalized_force(state.q, u, thrust, push), t, result.events)
        except PainleveError:
            return False
        self._record_forces(result, feet, forces, [m.mode for m in modes])
        return feet, modes

    @staticmethod
    def sticking_alone(state: PlantState) -> str | None:
        """The foot, if exactly one sticks and the other is in the air."""
        if len(state.ground) != 1:
            return None
        foot, contact = next(iter(state.ground.items()))
        return foot if contact.mode == STICK else None

    @staticmethod
    def _record_forces(result: PlantStep, feet: tuple[str, ...], forces, modes) -> None:
        """The contact forces and modes at the start of the period (the sample's), once."""
        if result.forces:
            return
        forces = np.array(forces, dtype=float)  # a copy: the views below are the result's
        result.forces = dict.fromkeys(FEET, NO_FORCE)
        size = len(NO_FORCE)  # (tangential, normal)
        for k, foot in enumerate(feet):
            result.forces[foot] = forces[size * k:size * (k + 1)]
        result.modes = dict(zip(feet, modes, strict=True))

    def _double_support_period(self, state, u, thrust, dt, result) -> bool:
        """Eq. (6) over the period, if both feet stick and their forces lie in the cone."""
        if len(state.ground) != 2 or any(c.mode != STICK for c in state.ground.values()):
            return False
        anchors = np.concatenate([state.ground[foot].anchor for foot in FEET])
        forces, q, v, delassus = self._double_support_step(state.q, state.v, u, thrust,
                                                           anchors, dt, self._inertia)
        check_rank(delassus, FEET)
        if not (self.contact.in_cone(forces[:2]) and self.contact.in_cone(forces[2:])):
            return False
        state.q, state.v = q, v
        self._record_forces(result, FEET, forces, [STICK, STICK])
        result.duration = dt
        return True

    def _single_support_span(self, state, stance, u, thrust, push, span, t0, result,
                             stop_foot) -> float:
        """The pinned SS model over ``span`` in ``substeps`` RK4 steps, while the stance
        force stays in the cone at each step's start; returns the time advanced (up to the
        swing foot's landing, located on the re-integration from the start)."""
        swing = FEET[1 - FEET.index(stance)]
        steps = self._pinned_steps[stance]
        anchor = state.ground[stance].anchor
        push = self._no_push if push is None else push
        q_s0, v_s0 = state.q[2:], state.v[2:]
        inertia = self._inertia
        q_s, v_s, forces, heights, q_e, v_e = steps(q_s0, v_s0, u, push, thrust,
                                                    span / self.substeps, inertia)
        # Python floats: these few numbers are read one by one.
        in_cone, step_forces, step_heights = self.contact.in_cone, forces.tolist(), heights.tolist()
        done = 0  # the steps whose stance force at their start is in the cone
        while done < self.substeps and in_cone(step_forces[done]):
            done += 1
        if done == 0:
            return 0.0
        self._record_forces(result, (stance,), forces[0], [STICK])
        advanced = span if done == self.substeps else span * done / self.substeps
        level = landing_level(step_heights[0])
        landed = step_heights[done] <= level
        if landed:
            # Each try integrates ``done`` steps of tau / done, as the span did.
            advanced = root(lambda tau: steps(q_s0, v_s0, u, push, thrust, tau / done,
                                              inertia)[3][done] - level,
                            1e-9, advanced, xtol=1e-12)
            q_s, v_s = steps(q_s0, v_s0, u, push, thrust, advanced / done, inertia)[:2]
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
        contact = self.contact

        def acceleration(q, v):
            return contact.acceleration(q, v, self.generalized_force(q, u, thrust, push),
                                        feet, modes)

        q0, v0 = state.q.copy(), state.v.copy()

        def step(span):
            q, v = rk4_step(q0, v0, span, acceleration, self._integrate)
            return contact.project(q, v, feet, modes, state.ground)

        state.q, state.v = step(h)
        span, event, foot_of_event = h, None, None
        for foot in FEET:
            when = None
            if foot not in state.ground:
                level = landing_level(float(self.robot.foot_position(q0, foot)[1]))
                if self.robot.foot_position(state.q, foot)[1] <= level:
                    def height(tau, foot=foot, level=level):
                        return float(self.robot.foot_position(step(tau)[0], foot)[1]) - level

                    when, kind = root(height, 1e-12, h, xtol=1e-12), "landing"
            elif state.ground[foot].mode == SLIDE:
                direction = state.ground[foot].direction
                if contact.slip_speed(state.q, state.v, foot) * direction <= REST_SPEED:
                    # The slip stops inside the step: located where the foot comes to rest
                    # (at once for a foot that was to slide from rest and does not move).
                    def slip(tau, foot=foot, direction=direction):
                        return contact.slip_speed(*step(tau), foot) * direction - REST_SPEED

                    # Moving at the start of the step (once on the contact rows)?
                    moving = slip(1e-12) > 0.0
                    when = root(slip, 1e-12, h, xtol=1e-12) if moving else 1e-12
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
            state.q, state.v = contact.project(
                state.q, state.v, held, tuple(ContactMode(state.ground[f].mode,
                                                          state.ground[f].direction)
                                              for f in held), state.ground)
        return span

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

    def _touchdown(self, state, foot, t, result, stop_foot) -> None:
        """A landing: its impact, and the end of the period if it is the armed foot's."""
        self._impact(state, tuple(f for f in FEET if f in state.ground or f == foot), t,
                     result, landing=foot)
        result.touchdown = foot == stop_foot

    def _impact(self, state, feet, t, result, impulse=None, landing=None) -> ImpactResult:
        """A complementarity impact of ``feet`` (with an external generalized ``impulse``,
        N s): each sticks, slides or leaves. The ``landing`` foot's event is recorded even
        when it bounces straight off (air to air)."""
        before = {foot: state.mode(foot) for foot in feet}
        impact, after = self.contact.impact(state.q, state.v, feet, impulse)
        result.impacts.append(ImpactRecord(t, feet, state.q.copy(), state.v.copy(),
                                           impact.v_plus, impact.impulses, impact.modes,
                                           landing))
        state.v = impact.v_plus
        for foot in feet:
            state.ground.pop(foot, None)
        state.ground.update(after)
        for foot in feet:
            if state.mode(foot) != before[foot] or foot == landing:
                result.events.append(ContactEvent(t, foot, before[foot], state.mode(foot)))
        return impact


__all__ = ["AIR", "ContactPlant", "ImpactRecord", "Plant", "PlantState", "PlantStep"]
