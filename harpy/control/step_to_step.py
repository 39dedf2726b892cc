"""Step-to-step control: an event-based update of the next step from the state at
touchdown (Westervelt, Grizzle and Canudas de Wit, IEEE TAC 2003), over a library of gaits
indexed by speed (``harpy.control.gait_library``).

What it regulates: the walking speed, from the hip's forward speed just after each
touchdown's impact, v+ (the measured state at touchdown: a push, a heavier body or a floor
that took speed away shows there first). Each gait of the library has its own nominal v+;
the coming step's gait is the one at the speed

    speed = speed_nominal + gain (speed(v+) - speed_nominal),

speed(v+) the library's speed whose nominal v+ is the measured one. With gain 1 the next
step is the library's gait for the speed the robot arrived with; with gain 0 it is always
the nominal gait; between, the walk returns to the nominal speed over a few steps. The DS
MPC's target x_s0 is the chosen gait's, so that double support asks of the thruster only
the difference between the robot's state and a gait of its speed, and the SS tracks virtual
constraints made for that speed.
"""

from __future__ import annotations

import numpy as np

from harpy.control.gait import Gait
from harpy.control.gait_library import GaitLibrary
from harpy.control.interface import Measurement
from harpy.dynamics.touchdown import touchdown_reset
from harpy.errors import InputError


class SpeedRegulator:
    """Chooses each step's gait from ``library`` at its touchdown, with ``gain`` (-)."""

    def __init__(self, robot, library: GaitLibrary, gain: float):
        if not 0.0 <= gain <= 1.0:
            raise InputError(f"step-to-step gain {gain!r}: give 0 (the nominal gait) to 1 (the"
                             " library's gait for the measured momentum)")
        self.robot, self.library, self.gain = robot, library, gain
        self._hip_x = robot.index("hip_x")
        self.arrival = np.array([touchdown_reset(robot, gait.ss_q[-1], gait.ss_v[-1]).v[
            self._hip_x] for gait in library.gaits])
        if np.any(np.diff(self.arrival) <= 0.0):
            raise InputError(f"{library.source}: its gaits' post-impact hip speeds"
                             f" {np.round(self.arrival, 4).tolist()} m/s do not grow with"
                             " their speed; the library cannot be indexed by them")

    def matched_speed(self, arrival: float) -> float:
        """The library's speed whose nominal post-impact hip speed is ``arrival`` (m/s;
        extrapolated linearly beyond the members, whose gaits are then held)."""
        speeds, arrivals = self.library.speeds, self.arrival
        k = int(np.clip(np.searchsorted(arrivals, arrival) - 1, 0, len(arrivals) - 2))
        slope = (speeds[k + 1] - speeds[k]) / (arrivals[k + 1] - arrivals[k])
        return float(speeds[k] + slope * (arrival - arrivals[k]))

    def next_gait(self, measurement: Measurement) -> Gait:
        """The gait of the step that starts with the relabelled post-impact ``measurement``
        (canonical, the arriving foot at the origin)."""
        arrival = float(measurement.v[self._hip_x])
        nominal = self.library.nominal_gait.speed
        return self.library.at(nominal + self.gain * (self.matched_speed(arrival) - nominal))
