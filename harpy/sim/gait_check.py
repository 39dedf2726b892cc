"""Checks a gait by simulating it, not by trusting the optimiser that made it.

The closed loop of the paper (HZD controller in SS, the DS MPC with thrust: the loop
``harpy walk`` runs, without the ERG) walks ``steps`` steps from the gait's x_s0 on the
contact-faithful plant; every sample is held against the limits, and the Poincare map on
the end-of-DS section gives the periodicity error of x_s0 and the eigenvalues at the fixed
point. The DS controller is part of the check because restoring hybrid invariance in DS is
its job: a gait whose impact adds momentum can be stable with it and unstable without.

Every margin is reported with its headroom, the share of the limit left to feedback
(``harpy.params.DesignSettings`` says how much the design keeps): the torques and the
thrust against their bounds, the friction ratio against mu_s, each joint's distance to its
stops, the normal forces and impulses, the stall margin and the spectral radius.

The two-point impact of eq. (3) holds both feet down; it is physically admissible only if
the ground pushes both feet (normal impulse >= 0) within the static friction cone. Its
impulses are checked at the designed touchdown state and at every simulated touchdown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from harpy.control.ds_mpc import LinearizedMpc
from harpy.control.gait import Gait, check_gait_fits, other_leg
from harpy.control.hzd import HzdController
from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, CANONICAL_STANCE, CANONICAL_SWING
from harpy.sim.hybrid import PHASE_SS, HybridSimulator, WalkLog
from harpy.sim.poincare import PoincareMap, PoincareResult, section_coordinates
from harpy.sim.records import SWING_CLEARANCE_PHASES

# |P(z0) - z0| in section coordinates (m, rad, m/s, rad/s) that still counts as periodic:
# the optimiser's 80-interval collocation against the 1 kHz simulator leaves about 1e-2.
PERIODICITY_TOLERANCE = 0.05


class Margin(NamedTuple):
    """One checked quantity: its value, the limit it must not pass (an upper bound, or a
    lower one if not ``upper``), and the headroom, the distance to the limit over
    ``scale``: a share of the limit (or of a joint's range), or (scale 1) the distance
    itself."""

    value: float
    limit: float
    upper: bool
    unit: str
    scale: float

    @property
    def ok(self) -> bool:
        return self.value <= self.limit if self.upper else self.value >= self.limit

    @property
    def headroom(self) -> float:
        """(limit - value) / scale for an upper bound, (value - limit) / scale for a lower."""
        gap = self.limit - self.value if self.upper else self.value - self.limit
        return gap / self.scale


@dataclass
class GaitCheck:
    """Margins of a simulated gait against its limits, its stability, and the verdict."""

    steps_walked: int
    fell: bool
    fall_reason: str
    periodicity_error: float
    poincare: PoincareResult | None
    margins: dict[str, Margin] = field(default_factory=dict)
    # Two-point impact impulses (tangential, normal) in N s of the rear (old stance) and the
    # arriving foot: of the design's touchdown state, then of each simulated touchdown.
    impacts: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return (not self.fell and (self.poincare is None or self.poincare.stable)
                and self.periodicity_error <= PERIODICITY_TOLERANCE
                and all(margin.ok for margin in self.margins.values()))

    def format(self) -> str:
        lines = [f"simulated {self.steps_walked} steps" + (f", FELL: {self.fall_reason}"
                                                          if self.fell else ", no fall")]
        lines.append(f"{'margin':<46}{'value':>10}{'limit':>10}{'headroom':>10}  ok")
        for name, margin in self.margins.items():
            digits = 5 if margin.unit == "N s" else 4  # a rear-foot impulse is ~1e-4 N s
            headroom = (f"{100 * margin.headroom:>9.0f}%" if margin.scale != 1.0
                        else f"{margin.headroom:>10.{digits}f}")
            lines.append(f"{name + ' (' + margin.unit + ')':<46}{margin.value:>10.{digits}f}"
                         f"{margin.limit:>10.{digits}f}{headroom}"
                         f"  {'yes' if margin.ok else 'NO'}")
        if self.impacts:
            lines.append(f"{'two-point impact impulses (N s)':<28}{'rear t':>10}{'rear n':>10}"
                         f"{'|t/n|':>7}{'arrive t':>10}{'arrive n':>10}{'|t/n|':>7}")
            for label, rear, arriving in self.impacts:
                lines.append(f"{label:<28}" + "".join(
                    f"{impulse[0]:>10.5f}{impulse[1]:>10.5f}{_ratio_text(impulse):>7}"
                    for impulse in (rear, arriving)))
        lines.append(f"{'periodicity |P(z0) - z0|':<46}{self.periodicity_error:>10.2e}"
                     f"{PERIODICITY_TOLERANCE:>10.2e}{'':>10}  "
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


def _ratio_text(impulse: np.ndarray) -> str:
    """The ratio, or what stands for it where the ground pulls (no ratio is physical)."""
    return f"{_ratio(impulse):.3f}" if impulse[1] > 0 else "pulls"


def designed_with_thrust(gait: Gait) -> bool:
    """Whether the gait's nominal DS uses the thruster (a design without it does not)."""
    return bool(np.any(gait.ds_thrust != 0.0))


def design_impact(robot, gait: Gait) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (3)'s impulses (rear, arriving) at the gait's designed touchdown state."""
    impact = robot.impact(gait.ss_q[-1], gait.ss_v[-1])
    return impact.impulses[CANONICAL_STANCE], impact.impulses[CANONICAL_SWING]


def stall_margin(robot, log: WalkLog) -> float:
    """The least (sigma / sigma at the SS start)^2 over the SS samples of every step, sigma
    the angular momentum about the stance foot: the share of the zero dynamics' energy left
    at the step's hardest point (``DesignSettings.stall_margin``)."""
    least = math.inf
    phases, steps = np.array(log.phase), np.array(log.step)
    for index in np.unique(steps):
        samples = np.flatnonzero((steps == index) & (phases == PHASE_SS))
        if len(samples) == 0:
            continue
        momentum = np.array([robot.foot_momentum(log.q[k], log.v[k], log.stance[k])
                             for k in samples])
        least = min(least, float((momentum.min() / momentum[0]) ** 2))
    return least


def check_gait(robot, gait: Gait, steps: int = 3, stability: bool = True) -> GaitCheck:
    """The gait walked ``steps`` steps by the paper's loop, its DS MPC with the thruster
    unless the gait was designed without it, and its margins."""
    check_gait_fits(robot, gait)
    simulator = HybridSimulator(robot, gait, HzdController(robot, gait),
                                LinearizedMpc(robot, gait, use_thrust=designed_with_thrust(gait)))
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
    check.impacts.append(("design (touchdown state)", *design_impact(robot, gait)))
    for r in reports:
        if r.impact is not None and r.impact.all_stick_impulses is not None:
            paper = r.impact.all_stick_impulses
            check.impacts.append((f"step {r.index + 1} ({r.stance} rear)",
                                  np.asarray(paper[r.stance]),
                                  np.asarray(paper[other_leg(r.stance)])))

    def margin(name, value, limit, unit, upper=True, scale=None):
        check.margins[name] = Margin(float(value), float(limit), upper, unit,
                                     abs(limit) if scale is None else scale)

    thrust_bound = max(abs(limits.thrust_min), abs(limits.thrust_max))
    if reports:
        trajectory = log.arrays()
        ss = trajectory["phase"] == PHASE_SS
        torques = np.abs(trajectory["u"])
        margin("peak SS joint torque requested", max(r.peak_requested_torque for r in reports),
               limits.torque_limit, "N m")
        margin("peak DS joint torque", torques[~ss].max(initial=0.0), limits.torque_limit,
               "N m")
        margin("peak DS thrust", max(r.peak_thrust for r in reports), thrust_bound, "N")
        margin("SS stance max friction ratio", max(r.ss_max_friction_ratio for r in reports),
               limits.mu_s, "-")
        ds_ratios = [max(r.ds_max_friction_ratio.values()) for r in reports
                     if r.ds_max_friction_ratio]
        if ds_ratios:
            margin("DS max friction ratio, both feet", max(ds_ratios), limits.mu_s, "-")
        margin("SS stance min normal force", min(r.ss_min_normal_force for r in reports),
               limits.min_normal_force, "N", upper=False, scale=1.0)
        ds_forces = [min(r.ds_min_normal_force.values()) for r in reports
                     if r.ds_min_normal_force]
        if ds_forces:
            margin("DS min normal force, both feet", min(ds_forces), limits.min_normal_force,
                   "N", upper=False, scale=1.0)
        angles = trajectory["q"][:, [robot.index(name) for name in ACTUATED_JOINT_NAMES]]
        for kind, low, high in (("hip", limits.hip_min, limits.hip_max),
                                ("knee", limits.knee_min, limits.knee_max)):
            columns = [k for k, name in enumerate(ACTUATED_JOINT_NAMES) if name.endswith(kind)]
            nearest = min(angles[:, columns].min() - low, high - angles[:, columns].max())
            margin(f"{kind} joints: least distance to a stop", nearest, 0.0, "rad",
                   upper=False, scale=high - low)
        low, high = SWING_CLEARANCE_PHASES
        margin(f"swing foot min height, {low:g} < s < {high:g}",
               min(r.min_swing_height for r in reports),
               0.0, "m", upper=False, scale=1.0)
        margin("stall margin, least (sigma/sigma_0)^2", stall_margin(robot, log), 0.0, "-",
               upper=False, scale=1.0)
    # The design's impact counts even if the simulation fell before its first touchdown.
    impulses = [impulse for _, *pair in check.impacts for impulse in pair]
    margin("impact min normal impulse, both feet", min(float(i[1]) for i in impulses), 0.0,
           "N s", upper=False, scale=1.0)
    margin("impact max friction ratio, both feet", max(_ratio(i) for i in impulses),
           limits.mu_s, "-")
    if stability and not log.fell:
        check.poincare = PoincareMap(simulator).analyse()
        margin("Poincare spectral radius", check.poincare.spectral_radius, 1.0, "-",
               scale=1.0)
    return check
