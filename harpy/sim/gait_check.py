"""Checks a gait by simulating it, not by trusting the optimiser that made it.

The closed loop (HZD controller, nominal DS inputs) walks ``steps`` steps from the gait's
x_s0; every sample is held against the limits, and the Poincare map on the end-of-DS
section gives the periodicity error of x_s0 and the eigenvalues at the fixed point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harpy.control.gait import Gait, check_gait_fits
from harpy.control.hzd import HzdController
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
            lines.append(f"{name:<44}{value:>10.4f}{limit:>10.4f}  {'yes' if ok else 'NO'}")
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


def check_gait(robot, gait: Gait, steps: int = 3, stability: bool = True) -> GaitCheck:
    check_gait_fits(robot, gait)
    simulator = HybridSimulator(robot, gait, HzdController(robot, gait))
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
    if reports:
        def margin(name, value, limit, upper=True):
            check.margins[name] = (value, limit, value <= limit if upper else value >= limit)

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
    if stability and not log.fell:
        check.poincare = PoincareMap(simulator).analyse()
    return check
