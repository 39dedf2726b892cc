"""The feet's contact model: unilateral Coulomb point contacts, the modes that
complementarity decides for them, the accelerations and impacts under those modes, and the
projection of a state back on what its contacts hold.

A foot is in the air or on the ground; on the ground it sticks at an anchor or slides
(``FootContact``). This module decides and computes; a plant (``harpy.sim.plant``)
integrates between its decisions and looks for the events (landings, slips that stop).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from harpy.dynamics.contact import ImpactResult, PointContacts
from harpy.dynamics.coulomb import (
    SLIDE,
    STICK,
    ContactMode,
    NoConsistentModeError,
    solve_contacts,
)
from harpy.dynamics.robot import FEET, GROUND_TOLERANCE, Robot
from harpy.errors import InputError

AIR = "air"  # the mode of a foot off the ground
MODE_CODES = {AIR: 0, STICK: 1, SLIDE: 2}  # per-sample codes in the trajectory
# A foot at most this far below the ground at the start of a step is on it (m): the
# projections leave round-off of ~1e-14 m.
GROUND_SLACK = 1e-9


def landing_level(height: float | np.ndarray) -> float | np.ndarray:
    """The height (m) at which a foot in the air lands, from its ``height`` at the start of
    a step (a number or an array): the ground, or ``GROUND_SLACK`` below a start already
    within it of the ground, which the foot must come down from to land."""
    return np.minimum(0.0, height - GROUND_SLACK)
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
    step is taken at the velocity level instead."""


@dataclass
class FootContact:
    """A foot on the ground: sticking at ``anchor`` (x, z), or sliding along ``direction``."""

    mode: str
    anchor: np.ndarray | None = None
    direction: int = 0


Ground = dict[str, FootContact]  # the feet on the ground; those absent are in the air


@dataclass(frozen=True)
class ContactEvent:
    """A foot changing mode (air, stick, slide) at time ``t`` (s, from the start of the
    period); a landing is an event from air even if the foot bounces off."""

    t: float
    foot: str
    before: str
    after: str


def mode_of(ground: Ground, foot: str) -> str:
    contact = ground.get(foot)
    return AIR if contact is None else contact.mode


class ContactModel:
    """The Coulomb feet of ``robot`` (``robot.friction``; DS damping of eq. 5 in the
    contact accelerations)."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.friction = robot.friction
        self.damping = robot.params.double_support.damping

    def contacts(self, feet: tuple[str, ...]) -> PointContacts:
        return self.robot.contacts(feet, self.damping)

    def in_cone(self, force: Sequence[float]) -> bool:
        """The force (tangential, normal) inside the static friction cone; a list of two
        Python floats is checked faster than an array's numpy scalars."""
        tangential, normal = force
        return normal >= 0.0 and abs(tangential) <= self.friction.mu_s * normal

    def inside_cone(self, forces: np.ndarray) -> np.ndarray:
        """``in_cone`` of each force of ``forces`` (..., 2), at once."""
        tangential, normal = forces[..., 0], forces[..., 1]
        return (normal >= 0.0) & (np.abs(tangential) <= self.friction.mu_s * normal)

    def slip_speed(self, q: np.ndarray, v: np.ndarray, foot: str) -> float:
        return float(self.robot.foot_velocity(q, v, foot)[0])

    def slips(self, q: np.ndarray, v: np.ndarray, ground: Ground,
              feet: tuple[str, ...]) -> tuple[int, ...]:
        """A sliding foot's slip direction while it still moves; 0 for a foot at rest."""
        measured = self.contacts(feet).slips(q, v)
        return tuple(measured[k] if ground[foot].mode == SLIDE else 0
                     for k, foot in enumerate(feet))

    def decide(self, q: np.ndarray, v: np.ndarray, ground: Ground, tau: np.ndarray, t: float,
               events: list[ContactEvent]) -> tuple[tuple[str, ...], tuple[ContactMode, ...],
                                                    np.ndarray]:
        """The modes of the feet on the ground under generalized force ``tau``, by
        complementarity; feet that separate leave ``ground``, a foot that starts to stick
        gets its anchor, and each change is an event at ``t``. Returns the feet still
        down, their modes and their forces (tangential, normal per foot, N)."""
        feet = tuple(f for f in FEET if f in ground)
        if not feet:
            return (), (), np.zeros(0)
        problem = self.contacts(feet).contact_problem(q, v, tau)
        check_rank(problem.G, feet)
        try:
            solution = solve_contacts(problem.G, problem.b, self.friction,
                                      self.slips(q, v, ground, feet))
        except NoConsistentModeError as failure:
            raise PainleveError(str(failure)) from None
        kept, modes, forces = [], [], []
        for k, (foot, mode) in enumerate(zip(feet, solution.modes, strict=True)):
            contact = ground[foot]
            new = AIR if mode.mode == "separate" else mode.mode
            if new != contact.mode or (new == SLIDE and mode.direction != contact.direction):
                events.append(ContactEvent(t, foot, contact.mode, new))
            if new == AIR:
                del ground[foot]
                continue
            if new == STICK and contact.mode != STICK:
                contact.anchor = ground_anchor(self.robot, q, foot)
            contact.mode, contact.direction = new, mode.direction
            kept.append(foot)
            modes.append(mode)
            forces.append(solution.forces[2 * k:2 * k + 2])
        return tuple(kept), tuple(modes), (np.concatenate(forces) if forces else np.zeros(0))

    def acceleration(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                     feet: tuple[str, ...], modes: tuple[ContactMode, ...]) -> np.ndarray:
        """q'' under ``tau`` with the ``modes`` of ``feet`` held (no feet: free flight)."""
        if not feet:
            return pin.aba(self.robot.model, self.robot.data, q, v, tau).copy()
        return self.contacts(feet).mode_acceleration(q, v, tau, modes)[0]

    def project(self, q: np.ndarray, v: np.ndarray, feet: tuple[str, ...],
                modes: tuple[ContactMode, ...], ground: Ground
                ) -> tuple[np.ndarray, np.ndarray]:
        """Back on the rows the contacts hold: a sticking foot at its anchor and at rest, a
        sliding foot at z = 0 with no normal velocity (Gauss-Newton, then the
        kinetic-energy-metric projection of v)."""
        if not feet:
            return q, v
        contacts = self.contacts(feet)
        rows, targets = [], []
        for k, (foot, mode) in enumerate(zip(feet, modes, strict=True)):
            if mode.mode == STICK:
                rows += [2 * k, 2 * k + 1]
                targets += list(ground[foot].anchor)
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

    def impact(self, q: np.ndarray, v: np.ndarray, feet: tuple[str, ...],
               impulse: np.ndarray | None = None) -> tuple[ImpactResult, Ground]:
        """A complementarity impact of ``feet`` (with an external generalized ``impulse``,
        N s): each sticks, slides or leaves. Returns the impact and the feet of ``feet``
        on the ground after it."""
        impact = self.contacts(feet).complementarity_impact(q, v, impulse)
        return impact, ground_after_impact(self.robot, q, impact.v_plus, feet)


def check_rank(delassus: np.ndarray, feet: tuple[str, ...]) -> None:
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
                        ) -> Ground:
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


def initial_ground(robot: Robot, q: np.ndarray, feet: tuple[str, ...] = FEET) -> Ground:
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
