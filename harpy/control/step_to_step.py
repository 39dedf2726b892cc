"""Step-to-step control: an event-based update of the next step from the state at
touchdown (Westervelt, Grizzle and Canudas de Wit, IEEE TAC 2003), over a library of gaits
indexed by speed (``harpy.control.gait_library``).

What it regulates: the zero dynamics' momentum with which the next step starts. At every
touchdown the supervisor measures sigma+, the angular momentum about the arriving (new
stance) foot just after the impact, which fixes how far the coming SS can climb over that
foot. Each gait of the library has its own nominal sigma+; the step's gait is the one at the
speed

    speed = speed_nominal + gain (speed(sigma+) - speed_nominal),

speed(sigma+) the library's speed whose nominal sigma+ is the measured one. With gain 1 the
next step is the library's gait for the momentum the robot has; with gain 0 it is always the
nominal gait. The DS MPC's target x_s0 is the chosen gait's, so that double support asks of
the thruster only what the step between library gaits leaves, and the SS tracks virtual
constraints that pass mid-stance with that momentum.
"""

from __future__ import annotations

import numpy as np

from harpy.control.gait import Gait
from harpy.control.gait_library import GaitLibrary
from harpy.control.interface import Measurement
from harpy.dynamics.robot import CANONICAL_STANCE
from harpy.dynamics.touchdown import touchdown_reset
from harpy.errors import InputError


class SpeedRegulator:
    """Chooses each step's gait from ``library`` at its touchdown, with ``gain`` (-)."""

    def __init__(self, robot, library: GaitLibrary, gain: float):
        if not 0.0 <= gain <= 1.0:
            raise InputError(f"step-to-step gain {gain!r}: give 0 (the nominal gait) to 1 (the"
                             " library's gait for the measured momentum)")
        self.robot, self.library, self.gain = robot, library, gain
        momenta = []
        for gait in library.gaits:
            touchdown = touchdown_reset(robot, gait.ss_q[-1], gait.ss_v[-1])
            momenta.append(robot.foot_momentum(touchdown.q, touchdown.v, CANONICAL_STANCE))
        self.momenta = np.array(momenta)
        if np.any(np.diff(self.momenta) <= 0.0):
            raise InputError(f"{library.source}: its gaits' post-impact momenta"
                             f" {np.round(self.momenta, 4).tolist()} do not grow with their"
                             " speed; the library cannot be indexed by the momentum")

    def matched_speed(self, momentum: float) -> float:
        """The library's speed whose nominal post-impact momentum is ``momentum``
        (extrapolated linearly beyond the members; the gait itself is then held)."""
        speeds, momenta = self.library.speeds, self.momenta
        k = int(np.clip(np.searchsorted(momenta, momentum) - 1, 0, len(momenta) - 2))
        slope = (speeds[k + 1] - speeds[k]) / (momenta[k + 1] - momenta[k])
        return float(speeds[k] + slope * (momentum - momenta[k]))

    def next_gait(self, measurement: Measurement) -> Gait:
        """The gait of the step that starts with the relabelled post-impact ``measurement``
        (canonical, the arriving foot at the origin)."""
        momentum = self.robot.foot_momentum(measurement.q, measurement.v, CANONICAL_STANCE)
        nominal = self.library.nominal_gait.speed
        return self.library.at(nominal + self.gain * (self.matched_speed(momentum) - nominal))
