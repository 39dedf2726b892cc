"""Standard control against the ERG in the same scenario (issue 4, the paper's figures 'Control
input in the VLIP model when ERG applied versus standard control' and 'SS phase control actions
mapped from VLIP model').

The scenario: a perturbed post-impact state (the nominal one with the hip velocity and torso
rate changed), the DS phase with the linearised MPC, then ``steps`` steps, once with each SS
controller. The limits are the robot's parameters (``erg.vlip_force_min/max``, the torque
limit), so a tightened force range is a parameter file away.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from harpy.control.ds_mpc import LinearizedMpc
from harpy.control.gait import Gait
from harpy.control.vlip_erg import VlipErgController
from harpy.sim import storage
from harpy.sim.hybrid import PHASE_SS, HybridSimulator
from harpy.sim.records import VlipLog
from harpy.sim.scenarios import perturbed_post_impact


@dataclass(frozen=True)
class ControllerRun:
    """One SS controller through the scenario; forces in N, torques in N m, lengths in m."""

    name: str
    steps_completed: int
    fall_reason: str | None
    max_force: float           # max u_v over the SS samples
    min_force: float
    max_mapped_torque: float   # max |Upsilon(u_v)| over joints and samples
    max_applied_torque: float  # max |u| the robot applied in SS
    rms_offset: float          # RMS of w - r over the SS samples
    vlip: VlipLog = field(repr=False)

    def within(self, bounds: tuple[float, float], torque_limit: float) -> bool:
        """u_v inside ``bounds`` and the mapped torques inside the torque limit."""
        return (bounds[0] <= self.min_force and self.max_force <= bounds[1]
                and self.max_mapped_torque <= torque_limit)


@dataclass(frozen=True)
class ErgComparison:
    hip_velocity: tuple[float, float]  # m/s added to the nominal post-impact state
    torso_rate: float                  # rad/s added
    force_bounds: tuple[float, float]  # the VLIP force range, N
    torque_limit: float                # N m
    standard: ControllerRun
    erg: ControllerRun

    def table(self) -> str:
        low, high = self.force_bounds
        rows = [f"{'':<22}{'standard':>12}{'ERG':>12}{'limit':>14}"]
        for label, key, limit in (
                ("max u_v (N)", "max_force", f"<= {high:g}"),
                ("min u_v (N)", "min_force", f">= {low:g}"),
                ("max |Upsilon(u_v)| (N m)", "max_mapped_torque", f"<= {self.torque_limit:g}"),
                ("max |u| applied (N m)", "max_applied_torque", f"<= {self.torque_limit:g}"),
                ("RMS(w - r) (mm)", "rms_offset", ""),
                ("steps completed", "steps_completed", "")):
            values = [getattr(run, key) * 1e3 if key == "rms_offset" else getattr(run, key)
                      for run in (self.standard, self.erg)]
            rows.append(f"{label:<22}" + "".join(
                f"{value:>12d}" if isinstance(value, int) else f"{value:>12.3f}"
                for value in values) + f"{limit:>14}")
        return "\n".join(rows)

    def save(self, out: str | Path) -> Path:
        """``out/erg_comparison.json`` and the two VLIP logs in ``out/erg_comparison.npz``."""
        summary = asdict(self)
        for name in ("standard", "erg"):
            summary[name].pop("vlip")
        return storage.save(out, "erg_comparison.json", summary, "erg_comparison.npz",
                            {**self.standard.vlip.arrays("standard_"),
                             **self.erg.vlip.arrays("erg_")})

    @classmethod
    def load(cls, out: str | Path) -> ErgComparison:
        summary, logs = storage.load(out, "erg_comparison.json", "erg_comparison.npz")
        runs = {name: ControllerRun(**summary.pop(name),
                                    vlip=VlipLog.from_arrays(logs, f"{name}_"))
                for name in ("standard", "erg")}
        return cls(hip_velocity=tuple(summary["hip_velocity"]),
                   torso_rate=summary["torso_rate"],
                   force_bounds=tuple(summary["force_bounds"]),
                   torque_limit=summary["torque_limit"], **runs)


def _run(robot, gait: Gait, use_erg: bool, q, v, steps: int) -> ControllerRun:
    controller = VlipErgController(robot, gait, use_erg=use_erg)
    simulator = HybridSimulator(robot, gait, controller, LinearizedMpc(robot, gait))
    q, v, _, _ = simulator.double_support_phase(q, v)
    log = simulator.run(steps, q, v)
    trajectory = log.arrays()
    vlip = VlipLog.from_records(log.vlip)
    ss = trajectory["phase"] == PHASE_SS
    offset = vlip.governed - vlip.reference
    return ControllerRun(
        name="ERG" if use_erg else "standard",
        steps_completed=sum(report.completed for report in log.steps),
        fall_reason=log.fall_reason or None,
        max_force=float(vlip.force.max()), min_force=float(vlip.force.min()),
        max_mapped_torque=float(np.abs(vlip.mapped).max()),
        max_applied_torque=float(np.abs(trajectory["u"][ss]).max()),
        rms_offset=float(np.sqrt(np.mean(offset**2))), vlip=vlip)


def compare_standard_and_erg(robot, gait: Gait, hip_velocity=(0.0, -0.15), torso_rate=0.0,
                             steps: int = 1) -> ErgComparison:
    """Both SS controllers from the same perturbed post-impact state. The default lands the
    robot 0.15 m/s faster downward than the gait, which loads the stance leg harder."""
    q, v = perturbed_post_impact(robot, gait, hip_velocity=hip_velocity, torso_rate=torso_rate)
    erg = robot.params.erg
    return ErgComparison(
        hip_velocity=tuple(float(x) for x in hip_velocity), torso_rate=float(torso_rate),
        force_bounds=(erg.vlip_force_min, erg.vlip_force_max),
        torque_limit=robot.params.limits.torque_limit,
        standard=_run(robot, gait, False, q, v, steps), erg=_run(robot, gait, True, q, v, steps))
