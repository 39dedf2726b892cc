"""The reset map of a step, eq. (3) then R_s^d: the impact at the swing foot's touchdown and
the relabelling that makes the arriving foot the stance foot."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harpy.dynamics.contact import ImpactResult
from harpy.dynamics.robot import CANONICAL_SWING, FEET


@dataclass(frozen=True)
class Touchdown:
    """The reset map at a canonical touchdown: the impact, then R_s^d."""

    q: np.ndarray            # relabelled, the new stance (arriving) foot at the origin
    v: np.ndarray            # relabelled post-impact velocity
    impact: ImpactResult     # pre-impact labels
    step_length: float       # m, swing-foot x at touchdown


def touchdown_reset(robot, q_minus: np.ndarray, v_minus: np.ndarray,
                    model: str = "all_stick") -> Touchdown:
    """Impact of both feet at the canonical touchdown state (stance foot at the origin) with
    the impact ``model`` of ``robot.impact`` (default eq. 3), then the legs relabelled so
    that the arriving foot is the stance foot, moved to the origin."""
    impact = robot.impact(q_minus, v_minus, FEET, model=model)
    step_length = float(robot.foot_position(q_minus, CANONICAL_SWING)[0])
    q_plus = robot.swap_legs(q_minus)
    q_plus[0] -= step_length
    return Touchdown(q=q_plus, v=robot.swap_legs(impact.v_plus), impact=impact,
                     step_length=step_length)
