"""What a controller sees and what it returns: the seam between the controllers, which run
on the robot, and the plants that stand for it (``harpy.sim.plant``).

A controller is called once per control period, ``control(t, measurement) -> Command``.
The measurement is what Harpy's sensors give: the joint encoders, the torso's pose and
rates (an IMU), the hip's position and velocity (a state estimate: motion capture on the
bench, leg odometry with the IMU on the floor) and a contact switch per foot. The command
is the four joint torques and the thrust, held over the period.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import numpy as np


class Measurement(NamedTuple):
    """One sample of the sensors, in the world frame and the physical legs' coordinates
    (``COORDINATE_NAMES`` order; a controller that works in canonical labels relabels it)."""

    q: np.ndarray             # (7,) m, rad: hip (x, z), torso pitch, joint angles
    v: np.ndarray             # (7,) m/s, rad/s
    contact: tuple[bool, ...]  # per foot, in FEET order: its switch is closed


class Command(NamedTuple):
    """Joint torques (N m, B_e column order) and thrust (N, along the torso axis), held for
    a control period. ``arm`` names a foot whose contact switch ends the period early when
    it closes (an interrupt: the controller reacts to that touchdown at once rather than at
    the next sample). ``diagnostics`` is the controller's own record of the sample."""

    u: np.ndarray
    thrust: float
    diagnostics: Any = None
    arm: str | None = None


class Controller(Protocol):
    """A controller as a robot runs it."""

    def control(self, t: float, measurement: Measurement) -> Command: ...
