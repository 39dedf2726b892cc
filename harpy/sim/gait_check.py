"""Checks a gait by simulating it, not by trusting the optimiser that made it.

The closed loop of the paper (HZD controller in SS, the DS MPC with thrust: the loop
``harpy walk`` runs, without the ERG) walks ``steps`` steps from the gait's x_s0 on the
contact-faithful plant; every sample is held against the limits, and the Poincare map on
the end-of-DS section gives the periodicity error of x_s0 and the eigenvalues at the fixed
point. The DS controller is part of the check because restoring hybrid invariance in DS is
its job: a gait whose impact adds momentum can be stable with it and unstable without.

The two-point impact of eq. (3) holds both feet down; it is physically admissible only if
the ground pushes both feet (normal impulse >= 0) within the static friction cone. Its
impulses are checked at the designed touchdown state and at every simulated touchdown.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harpy.control.ds_mpc import LinearizedMpc
from harpy.control.gait import Gait, check_gait_fits, other_leg
from harpy.control.hzd import HzdController
from harpy.dynamics.robot import CANONICAL_STANCE, CANONICAL_SWING
from harpy.sim.hybrid import HybridSimulator
from harpy.sim.poincare import PoincareMap, PoincareResult, section_coordinates

# |P(z0) - z0| in section coordinates (m, rad, m/s, rad/s) that still counts as periodic:
# the optimiser's 80-interval collocation against the 1 kHz simulator leaves about 1e-2.
PERIODICITY_TOLERANCE = 0.05


@dataclass
class GaitCheck:
    """Margins of a simulated gait against its limits, its stability, and the verdict."""

    steps_walked: int
    fell: bool
    fall_reason: str
    periodicity_error: float
    poincare: PoincareResult | None
    margins: dict[str, tuple[float, float, bool]] = field(default_factory=dict)
    # Two-point impact impulses (tangential, normal) in N s of the rear (old stance) and the
    # arriving foot: of the design's touchdown state, then of each simulated touchdown.
    impacts: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return (not self.fell and (self.poincare is None or self.poincare.stable)
                and self.periodicity_error <= PERIODICITY_TOLERANCE
                and all(ok for _, _, ok in self.margins.values()))

    def format(self) -> str:
        lines = [f"simulated {self.steps_walked} steps" + (f", FELL: {self.fall_reason}"
                                                          if self.fell else ", no fall")]
        lines.append(f"{'check':<44}{'value':>10}{'limit':>10}  ok")
        for name, (value, limit, ok) in self.margins.items():
            digits = 5 if "impulse" in name else 4  # a rear-foot impulse is ~1e-4 N s
            lines.append(f"{name:<44}{value:>10.{digits}f}{limit:>10.{digits}f}"
                         f"  {'yes' if ok else 'NO'}")
        if self.impacts:
            lines.append(f"{'two-point impact impulses (N s)':<28}{'rear t':>10}{'rear n':>10}"
                         f"{'|t/n|':>7}{'arrive t':>10}{'arrive n':>10}{'|t/n|':>7}")
            for label, rear, arriving in self.impacts:
                lines.append(f"{label:<28}" + "".join(
                    f"{impulse[0]:>10.5f}{impulse[1]:>10.5f}{_ratio(impulse):>7.3f}"
                    for impulse in (rear, arriving)))
        lines.append(f"{'periodicity |P(z0) - z0|':<44}{self.periodicity_error:>10.2e}"
                     f"{PERIODICITY_TOLERANCE:>10.2e}  "
                     f"{'yes' if self.periodicity_error <= PERIODICITY_TOLERANCE else 'NO'}")
        if self.poincare is not None:
            values = ", ".join(f"{e.real:+.4f}{e.imag:+.4f}j" for e in self.poincare.eigenvalues)
            lines.append(f"Poincare eigenvalues at the fixed point: {values}")
            lines.append(f"spectral radius {self.poincare.spectral_radius:.4f}"
                         f" ({'inside' if self.poincare.stable else 'OUTSIDE'} the unit circle),"
                         f" fixed point {self.poincare.distance_to_gait:.2e} from x_s0")
        lines.append(f"verdict: {'PASS' if self.passed else 'FAIL'}")
        return "\n".join(lines)


def _ratio(impulse: np.ndarray) -> float:
    """|tangential / normal| of an impulse, infinite if the ground does not push."""
    return abs(impulse[0]) / impulse[1] if impulse[1] > 0 else np.inf


def design_impact(robot, gait: Gait) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (3)'s impulses (rear, arriving) at the gait's designed touchdown state."""
    impact = robot.impact(gait.ss_q[-1], gait.ss_v[-1])
    return impact.impulses[CANONICAL_STANCE], impact.impulses[CANONICAL_SWING]


def check_gait(robot, gait: Gait, steps: int = 3, stability: bool = True) -> GaitCheck:
    check_gait_fits(robot, gait)
    simulator = HybridSimulator(robot, gait, HzdController(robot, gait),
                                LinearizedMpc(robot, gait))
    log = simulator.run(steps)
    limits = robot.params.limits
    # Margins over every step begun, the one that fell included; periodicity needs one step.
    reports = log.steps
    check = GaitCheck(steps_walked=sum(r.completed for r in reports), fell=log.fell,
                      fall_reason=log.fall_reason, periodicity_error=np.inf, poincare=None)
    if len(log.section_states) > 1:
        z0 = section_coordinates(robot, gait.q0, gait.v0)
        z1 = section_coordinates(robot, *log.section_states[1])
        check.periodicity_error = float(np.linalg.norm(z1 - z0))
    ds_forces = [min(r.ds_min_normal_force.values()) for r in reports if r.ds_min_normal_force]
    ds_ratios = [max(r.ds_max_friction_ratio.values()) for r in reports
                 if r.ds_max_friction_ratio]
    check.impacts.append(("design (touchdown state)", *design_impact(robot, gait)))
    for r in reports:
        if r.impact is not None and r.impact.all_stick_impulses is not None:
            paper = r.impact.all_stick_impulses
            check.impacts.append((f"step {r.index + 1} ({r.stance} rear)",
                                  np.asarray(paper[r.stance]),
                                  np.asarray(paper[other_leg(r.stance)])))

    def margin(name, value, limit, upper=True):
        check.margins[name] = (value, limit, value <= limit if upper else value >= limit)

    if reports:
        margin("peak joint torque requested (N m)",
               max(r.peak_requested_torque for r in reports), limits.torque_limit)
        margin("peak thrust (N)", max(r.peak_thrust for r in reports),
               max(abs(limits.thrust_min), abs(limits.thrust_max)))
        margin("SS stance min normal force (N)", min(r.ss_min_normal_force for r in reports),
               limits.min_normal_force, upper=False)
        margin("SS stance max friction ratio", max(r.ss_max_friction_ratio for r in reports),
               limits.mu_s)
        if ds_forces:
            margin("DS min normal force, both feet (N)", min(ds_forces),
                   limits.min_normal_force, upper=False)
            margin("DS max friction ratio, both feet", max(ds_ratios), limits.mu_s)
        margin("swing foot min height, 0.1 < s < 0.9 (m)",
               min(r.min_swing_height for r in reports), 0.0, upper=False)
    # The design's impact counts even if the simulation fell before its first touchdown.
    impulses = [impulse for _, *pair in check.impacts for impulse in pair]
    margin("impact min normal impulse, both feet (N s)", min(float(i[1]) for i in impulses),
           0.0, upper=False)
    margin("impact max friction ratio, both feet", max(_ratio(i) for i in impulses),
           limits.mu_s)
    if stability and not log.fell:
        check.poincare = PoincareMap(simulator).analyse()
    return check
