"""Reproducible starting states for tests, benchmarks and notebooks."""

from __future__ import annotations

import numpy as np

from harpy.control.gait import Gait
from harpy.dynamics.touchdown import touchdown_reset


def nominal_post_impact(robot, gait: Gait) -> tuple[np.ndarray, np.ndarray]:
    """The relabelled post-impact state of the gait's own touchdown (canonical, the new
    stance foot at the origin): where every DS phase of the orbit starts."""
    touchdown = touchdown_reset(robot, gait.ss_q[-1], gait.ss_v[-1])
    return touchdown.q, touchdown.v


def perturbed_post_impact(robot, gait: Gait, hip_velocity=(0.0, 0.0), torso_rate=0.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """The nominal post-impact state with the hip velocity (m/s) and torso rate (rad/s)
    changed by the given amounts; the legs' rates follow from J v = 0 (both feet at rest)."""
    q, v = nominal_post_impact(robot, gait)
    base_velocity = v[:3] + np.array([hip_velocity[0], hip_velocity[1], torso_rate])
    return q, robot.velocity_with_feet_at_rest(q, base_velocity)
