"""Step-to-step control: an event-based update of the next step from the state at
touchdown (Westervelt, Grizzle and Canudas de Wit, IEEE TAC 2003), over a library of gaits
indexed by speed (``harpy.control.gait_library``), as Da, Grizzle et al.'s gait libraries
are indexed by the average speed of the step before.

What it regulates: the walking speed, from the average speed of the step that ends at this
touchdown (the hip's travel since the last touchdown over the time since: a push, a heavier
body or a floor that took speed away shows there). The coming step's gait is the library's
at the speed

    speed = speed_nominal + gain (speed_measured - speed_nominal),

held at the library's ends. With gain 1 the next step is the gait of the speed the robot
walked; with gain 0 it is always the nominal gait; between, the walk returns to the nominal
speed over a few steps. The DS MPC's target x_s0 is the chosen gait's, so that double
support asks of the thruster only the difference between the robot's state and a gait of
its speed, and the SS tracks virtual constraints made for that speed. At the first
touchdown no whole step has been measured: the nominal gait.
"""

from __future__ import annotations

from harpy.control.gait import Gait
from harpy.control.gait_library import GaitLibrary
from harpy.control.interface import Measurement
from harpy.errors import InputError


class SpeedRegulator:
    """Chooses each step's gait from ``library`` at its touchdown, with ``gain`` (-): it
    remembers the walk's last touchdown until ``reset``."""

    def __init__(self, robot, library: GaitLibrary, gain: float):
        if not 0.0 <= gain <= 1.0:
            raise InputError(f"step-to-step gain {gain!r}: give 0 (the nominal gait) to 1 (the"
                             " library's gait for the speed measured)")
        self.library, self.gain = library, gain
        self._hip_x = robot.index("hip_x")
        self.reset()

    def reset(self) -> None:
        self._last_touchdown: tuple[float, float] | None = None  # (s, world hip x in m)

    def next_gait(self, t: float, measurement: Measurement) -> Gait:
        """The gait of the step that starts with the touchdown at ``t`` (s), measured in the
        world frame (``measurement``)."""
        hip_x = float(measurement.q[self._hip_x])
        last, self._last_touchdown = self._last_touchdown, (t, hip_x)
        nominal = self.library.nominal_gait
        if last is None:
            return nominal
        walked = (hip_x - last[1]) / (t - last[0])
        return self.library.at(nominal.speed + self.gain * (walked - nominal.speed))
