"""The full thruster-assisted walk (paper section III): SS (HZD + ERG) -> impact -> DS (MPC
with thrust) -> SS ..., its summary, and the files it writes.

``run_walk`` returns a ``WalkResult`` (summary + trajectory arrays), which ``save`` writes
as ``summary.json`` and ``trajectory.npz`` and ``WalkResult.load`` reads back. A fall or a
controller failure ends the walk as a result (``fell``, ``fall_reason``, ``fall_step``):
everything computed until then is kept.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harpy.control.ds_mpc import LinearizedMpc
from harpy.control.gait import Gait, check_gait_fits
from harpy.control.gait_library import GaitLibrary, nominal_gait
from harpy.control.step_to_step import SpeedRegulator
from harpy.control.vlip_erg import VlipErgController
from harpy.errors import InputError
from harpy.sim import storage
from harpy.sim.hybrid import HybridSimulator, StepReport, WalkLog
from harpy.sim.records import PHASE_DS, PHASE_SS

# Summary fields that measure the computer, not the walk (left out of determinism checks).
TIMING_FIELDS = ("wall_time_s", "real_time_factor", "mpc_step_us_median", "mpc_step_us_max")


def without_timing(summary: Any) -> Any:
    """The summary (or a part of it) without the TIMING_FIELDS, at every depth."""
    if isinstance(summary, dict):
        return {k: without_timing(v) for k, v in summary.items() if k not in TIMING_FIELDS}
    if isinstance(summary, list):
        return [without_timing(v) for v in summary]
    return summary


@dataclass(frozen=True)
class Push:
    """A push on the torso COM during single support: an impulse (N s) or a force (N) held
    for ``duration`` (s), along ``angle`` (deg from +x, forward, toward +z, up), at a time
    ``at`` (s) or at phase ``phase`` of step ``step``."""

    kind: str
    magnitude: float
    angle: float = 0.0
    at: float | None = None
    step: int | None = None
    phase: float | None = None
    duration: float = 0.1

    def validate(self, steps: int, step_duration: float | None = None) -> None:
        """InputError unless the push happens in a walk of ``steps`` steps of nominal
        ``step_duration`` (s): phase in [0, 1], step in 0..steps-1, time within the walk."""
        values = (self.magnitude, self.angle, self.duration,
                  *(x for x in (self.at, self.phase) if x is not None))
        if not all(isinstance(x, int | float) and math.isfinite(x) for x in values):
            raise InputError(f"push {self}: its numbers must be finite")
        if self.kind not in ("impulse", "force") or not self.duration > 0:
            raise InputError(f"push {self}: give an impulse or a force, and a duration > 0")
        if (self.at is None) == (self.step is None or self.phase is None):
            raise InputError(f"push {self}: time it with at=SECONDS or with step=K and phase=S")
        if self.step is not None:
            if not 0.0 <= self.phase <= 1.0:
                raise InputError(f"push phase={self.phase:g} is outside 0 to 1 (the start and"
                                 " the end of single support)")
            if not 0 <= self.step < steps:
                raise InputError(f"push step={self.step} is not in this walk of {steps}"
                                 f" step(s): steps count 0 to {steps - 1}")
        elif not self.at >= 0.0 or (step_duration is not None
                                    and not self.at < steps * step_duration):
            walk = f"0 to {steps * step_duration:.2f} s" if step_duration else "from 0 s"
            raise InputError(f"push at={self.at:g} s is not within the walk ({walk} for"
                             f" {steps} step(s)); push earlier or walk more steps")

    def vector(self) -> np.ndarray:
        angle = math.radians(self.angle)
        return self.magnitude * np.array([math.cos(angle), math.sin(angle)])


class PushDisturbance:
    """Applies a ``Push`` in the simulator (``Disturbance`` protocol): a force over
    [start, start + duration), an impulse at the first sample from ``start`` on."""

    def __init__(self, push: Push):
        self.push = push
        self.reset()

    def reset(self) -> None:
        self.start: float | None = self.push.at
        self.impulse_at: float | None = None  # s, the sample the impulse was given at

    def at(self, t: float, step: int, phase: Callable[[], float]):
        push = self.push
        if self.start is None and step == push.step and phase() >= push.phase:
            self.start = t
        if self.start is None or t < self.start:
            return None, None
        if push.kind == "impulse":
            if self.impulse_at is None:
                self.impulse_at = t
            return (None, push.vector()) if t == self.impulse_at else (None, None)
        return (push.vector(), None) if t < self.start + push.duration else (None, None)


# The plants a walk runs on: the rigid contact-faithful plant (harpy.sim.plant) and MuJoCo
# (harpy.sim.mujoco_plant, the optional extra).
PLANTS = ("rigid", "mujoco")


def require_mujoco() -> None:
    """InputError unless MuJoCo, the optional second engine, can be imported."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        raise InputError("the plant mujoco needs MuJoCo, which is not installed: pip install"
                         " 'harpy[mujoco]' (or pip install mujoco)") from None


# The longest walk a command accepts: a step takes about a second of computing, so more
# is hours of waiting for a typo.
MAX_STEPS = 10_000
# Beyond this many tracking scales the "perturbed" start is a different state, not x_s0.
MAX_INITIAL_NOISE = 100.0


def check_step_count(steps: object, option: str = "steps") -> None:
    """InputError unless ``steps`` is a whole number from 1 to MAX_STEPS."""
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_STEPS:
        estimate = (f" ({steps} steps would take about {steps / 3600:.3g} hours to simulate)"
                    if isinstance(steps, int) and steps > MAX_STEPS else "")
        raise InputError(f"{option} {steps!r}: give 1 to {MAX_STEPS} steps{estimate}")


@dataclass(frozen=True)
class WalkOptions:
    steps: int = 5
    mpc: str = "qp"            # "qp" (ProxSuite) or "nmpc" (CasADi + IPOPT)
    erg: bool = True
    thrust: bool = True
    push: Push | None = None
    seed: int = 0
    initial_noise: float = 0.0  # random x_s0 perturbation, in MPC tracking scales
    phase_from_legs: bool = False  # the SS phase by leg odometry, not the measured hip
    ss_thrust: bool = False  # thrust in SS for push recovery (beyond the paper)
    step_to_step: bool = True  # over a gait library: each touchdown chooses the next gait
    plant: str = "rigid"  # what stands for the robot: one of PLANTS

    def validate(self, gait: Gait | None = None) -> None:
        """InputError for an option no walk can have; with ``gait``, also for a push that
        would not happen in this walk of it."""
        check_step_count(self.steps)
        if self.mpc not in ("qp", "nmpc"):
            raise InputError(f"mpc = {self.mpc!r}: choose qp or nmpc")
        if self.plant not in PLANTS:
            raise InputError(f"plant = {self.plant!r}: choose {' or '.join(PLANTS)}")
        if self.plant == "mujoco":
            require_mujoco()
        for name in ("erg", "thrust", "phase_from_legs", "ss_thrust", "step_to_step"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"{name} = {getattr(self, name)!r}: give True or False")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise InputError(f"seed = {self.seed!r}: give a whole number >= 0")
        if (isinstance(self.initial_noise, bool) or not isinstance(self.initial_noise,
                                                                   int | float)
                or not 0.0 <= self.initial_noise <= MAX_INITIAL_NOISE):
            raise InputError(f"initial_noise = {self.initial_noise!r}: give 0 to"
                             f" {MAX_INITIAL_NOISE:g} tracking scales")
        if self.push is not None:
            step_duration = gait.ss_duration + gait.ds_duration if gait is not None else None
            self.push.validate(self.steps, step_duration)


class WalkResult:
    """A walk's summary and its trajectory, every sample's named arrays: made from the walk's
    log when first read (a campaign reads only the summaries)."""

    def __init__(self, summary: dict[str, Any], trajectory: dict[str, np.ndarray] | None = None,
                 log: WalkLog | None = None):
        if (trajectory is None) == (log is None):
            raise InputError("give a WalkResult its trajectory or the log it is made of")
        self.summary = summary
        self._trajectory, self._log = trajectory, log

    @property
    def trajectory(self) -> dict[str, np.ndarray]:
        if self._trajectory is None:
            self._trajectory, self._log = self._log.arrays(), None
        return self._trajectory

    def save(self, out: str | Path) -> Path:
        """``out/summary.json`` and ``out/trajectory.npz``."""
        return storage.save(out, "summary.json", self.summary, "trajectory.npz", self.trajectory)

    @classmethod
    def load(cls, out: str | Path) -> WalkResult:
        summary, trajectory = storage.load(out, "summary.json", "trajectory.npz")
        return cls(summary=summary, trajectory=trajectory)


def _finite(value: float) -> float | None:
    """JSON has no inf or NaN: absent values are null."""
    return float(value) if value is not None and math.isfinite(value) else None


def _step_summary(report: StepReport, ds_duration: float, peaks: dict[str, float]
                  ) -> dict[str, Any]:
    ds_n, ds_mu = report.ds_min_normal_force, report.ds_max_friction_ratio
    stance = report.stance
    normal = {f"ds_{leg}": _finite(value) for leg, value in ds_n.items()}
    normal["ss_stance"] = _finite(report.ss_min_normal_force)
    ratio = {f"ds_{leg}": _finite(value) for leg, value in ds_mu.items()}
    ratio["ss_stance"] = _finite(report.ss_max_friction_ratio)
    values_n = [v for v in normal.values() if v is not None]
    values_mu = [v for v in ratio.values() if v is not None]
    normal["overall"] = min(values_n) if values_n else None
    ratio["overall"] = max(values_mu) if values_mu else None
    return {
        "index": report.index, "stance": stance, "completed": report.completed,
        "pushed": report.pushed,
        "duration_s": _finite(report.ss_duration + ds_duration),
        "ss_duration_s": _finite(report.ss_duration),
        "step_length_m": _finite(report.step_length), "speed_mps": _finite(report.speed),
        "gait_speed_mps": _finite(report.gait_speed),
        "invariance_error": _finite(report.invariance_error),
        "invariance_y_rad": _finite(report.invariance_y),
        "invariance_dy_rad_s": _finite(report.invariance_dy),
        "post_impact_error": _finite(report.post_impact_error),
        "impact": asdict(report.impact) if report.impact is not None else None,
        "energy_lost_j": _finite(report.energy_lost),
        "contact_events": [asdict(event) for event in report.contact_events],
        "slip_m": {foot: _finite(value) for foot, value in report.slip.items()},
        "slid": report.slid,
        "joint_limit_events": [asdict(event) for event in report.joint_limit_events],
        "joint_rate_events": [asdict(event) for event in report.joint_rate_events],
        "max_joint_rate_rad_s": _finite(report.max_joint_rate),
        "max_friction_ratio": ratio, "min_normal_force_n": normal,
        "peak_torque_nm": _finite(report.peak_torque),
        "peak_ss_torque_nm": _finite(peaks.get("ss")),
        "peak_ds_torque_nm": _finite(peaks.get("ds")),
        "peak_requested_torque_nm": _finite(report.peak_requested_torque),
        "saturated_samples": report.saturated_samples,
        "peak_thrust_n": _finite(report.peak_thrust),
        "peak_ss_thrust_n": _finite(report.peak_ss_thrust),
        "mpc_step_us_median": _finite(report.mpc_step_us_median),
        "mpc_step_us_max": _finite(report.mpc_step_us_max),
        "mpc_fallbacks": report.mpc_fallbacks,
        "erg_active_fraction": _finite(report.erg_active_fraction),
        "min_swing_height_m": _finite(report.min_swing_height),
    }


def build_simulator(robot, walking: Gait | GaitLibrary, options: WalkOptions, plant_robot=None
                    ) -> HybridSimulator:
    """The walk's simulator of a gait or a gait library (from its nominal gait, with
    step-to-step control if ``options.step_to_step``) on the plant ``options.plant`` of
    ``plant_robot``, the true body and floor if they differ from the controllers' model
    ``robot``."""
    gait, step_to_step = walking, None
    if isinstance(walking, GaitLibrary):
        gait = walking.nominal_gait
        if options.step_to_step:
            step_to_step = SpeedRegulator(robot, walking, robot.params.step_to_step.gain)
    ss_controller = VlipErgController(robot, gait, use_erg=options.erg,
                                      phase_from_legs=options.phase_from_legs,
                                      recovery=options.ss_thrust)
    if options.mpc == "nmpc":
        from harpy.control.ds_nmpc import NonlinearMpc

        ds_controller = NonlinearMpc(robot, gait, use_thrust=options.thrust)
    else:
        ds_controller = LinearizedMpc(robot, gait, use_thrust=options.thrust)
    disturbance = PushDisturbance(options.push) if options.push else None
    plant = None  # the simulator's default: the rigid plant of plant_robot
    if options.plant == "mujoco":
        from harpy.sim.mujoco_plant import MujocoPlant

        plant = MujocoPlant(plant_robot or robot)
    return HybridSimulator(robot, gait, ss_controller, ds_controller, disturbance=disturbance,
                           plant_robot=plant_robot, plant=plant, step_to_step=step_to_step)


def initial_state(robot, gait: Gait, options: WalkOptions) -> tuple[np.ndarray, np.ndarray]:
    """x_s0, perturbed in its hip and torso rates by ``initial_noise`` tracking scales drawn
    from ``seed`` (the feet stay down and at rest)."""
    from harpy.control.ds_mpc import state_scales
    from harpy.sim.poincare import section_coordinates, section_state

    if options.initial_noise == 0.0:
        return gait.q0.copy(), gait.v0.copy()
    rng = np.random.default_rng(options.seed)
    z = section_coordinates(robot, gait.q0, gait.v0)
    z[3:6] += options.initial_noise * state_scales(robot.params.mpc)[3:] * rng.normal(size=3)
    return section_state(robot, z)


# Units of the summary's numbers whose names do not carry them.
LEGEND = {
    "post_impact_error": "distance of the post-impact state to x_s0, in MPC tracking scales:"
                         " sqrt(sum(((x - x_s0) / scale)^2)) over hip x, z, torso pitch and"
                         " their rates, with the mpc.scale_* parameters (dimensionless)",
    "invariance_error": "the same distance at the end of DS: hybrid invariance (dimensionless)",
    "mpc_fallbacks": "DS samples in which the MPC solved its softened fallback QP (count)",
    "erg_active_fraction": "fraction of the SS samples in which the ERG changed the reference",
    "interrupted": "true if the user stopped the walk (Ctrl-C) before its last step",
}


def run_walk(robot, walking: Gait | GaitLibrary, options: WalkOptions | None = None,
             progress=None,
             gait_source: str = "the packaged default gait",
             stop: Callable[[], bool] | None = None, plant_robot=None) -> WalkResult:
    """Walk ``options.steps`` steps. ``stop`` (e.g. set by a Ctrl-C handler) is asked at every
    controller sample; once true, the walk ends there and the result says ``interrupted``.
    ``plant_robot``: the true body and floor, if not the controllers' ``robot``."""
    options = options or WalkOptions()
    gait = nominal_gait(walking)
    options.validate(gait)
    check_gait_fits(robot, gait)
    simulator = build_simulator(robot, walking, options, plant_robot)
    q0, v0 = initial_state(robot, gait, options)
    started = time.perf_counter()
    log = simulator.run(options.steps, q0, v0, progress=progress, stop=stop)
    wall = time.perf_counter() - started
    interrupted = log.fall_cause == "stopped"
    if interrupted:
        log.fell, log.fall_reason, log.fall_cause, log.fall_step = False, "", "", None
    summary = summarise(simulator.plant.robot, gait, options, log, wall, gait_source)
    summary.update(interrupted=interrupted, legend=LEGEND)
    return WalkResult(summary, log=log)


def summarise(plant_robot, gait: Gait, options: WalkOptions, log: WalkLog, wall: float,
              gait_source: str) -> dict[str, Any]:
    """The walk's summary; its limits (friction, torque, thrust) are the plant's. On MuJoCo
    what it does not model is null: its contact is soft (no impact, so no eq. (3) to
    admit) and has one friction coefficient (no mu_k)."""
    limits = plant_robot.params.limits
    simulated = log.t[-1] if log.t else 0.0
    option_values = asdict(options)
    rigid = options.plant == "rigid"
    # The paper's models pin the stance foot (SS, section II-A) and both feet (DS, eq. 3);
    # these are the steps in which a foot slid, a foot left the ground at an impact, or
    # eq. (3)'s impulses were ones the ground cannot give.
    slipped = [r.index for r in log.steps if r.slid]
    inadmissible = [r.index for r in log.steps if r.impact is not None
                    and not r.impact.admissible] if rigid else None
    one_foot = [r.index for r in log.steps if r.impact is not None
                and "separate" in r.impact.modes.values()] if rigid else None
    peaks = _peak_torques(log)
    return {
        "steps_completed": sum(r.completed for r in log.steps),
        "steps_requested": options.steps,
        "fell": log.fell, "fall_reason": log.fall_reason or None,
        "fall_cause": log.fall_cause or None,
        "fall_step": log.fall_step,
        "slip_steps": slipped,
        "inadmissible_impact_steps": inadmissible,
        "one_foot_impact_steps": one_foot,
        "joint_limit_steps": [r.index for r in log.steps if r.joint_limit_events],
        "joint_rate_steps": [r.index for r in log.steps if r.joint_rate_events],
        "mu_k": limits.mu_k if rigid else None,
        "max_ss_friction_ratio": _finite(max((r.ss_max_friction_ratio for r in log.steps),
                                             default=0.0)),
        "wall_time_s": wall, "simulated_time_s": simulated,
        "real_time_factor": simulated / wall if wall > 0 else None,
        "mu_s": limits.mu_s, "torque_limit": limits.torque_limit,
        "thrust_bounds": [limits.thrust_min, limits.thrust_max],
        "options": option_values, "gait": gait_source,
        "distance_m": float(log.q[-1][0] - log.q[0][0]) if log.q else 0.0,
        "steps": [_step_summary(report, gait.ds_duration, peaks.get(report.index, {}))
                  for report in log.steps],
    }


def _peak_torques(log: WalkLog) -> dict[int, dict[str, float]]:
    """Per step, the largest joint torque applied in SS and in DS (N m)."""
    if not log.u:
        return {}
    peak = np.abs(np.array(log.u)).max(axis=1)
    phase, step = np.array(log.phase), np.array(log.step)
    peaks: dict[int, dict[str, float]] = {}
    for name, code in (("ss", PHASE_SS), ("ds", PHASE_DS)):
        for index in np.unique(step[phase == code]):
            peaks.setdefault(int(index), {})[name] = float(
                peak[(phase == code) & (step == index)].max())
    return peaks


def contact_verdict(summary: dict[str, Any]) -> str:
    """What the feet did, in one clause for the walk's last line: the paper's contact
    assumptions (no slip, a two-point impact the ground can give) held or where not."""
    def steps(key: str) -> str:
        return ", ".join(map(str, summary[key]))

    parts = []
    if summary["inadmissible_impact_steps"]:
        parts.append("eq. (3)'s impact inadmissible in step(s)"
                     f" {steps('inadmissible_impact_steps')}")
    if summary["one_foot_impact_steps"]:
        parts.append(f"the rear foot left the ground at the impact of step(s)"
                     f" {steps('one_foot_impact_steps')}")
    if summary["slip_steps"]:
        slip = max(max(value for value in step["slip_m"].values() if value is not None)
                   for step in summary["steps"])
        parts.append(f"a foot slid in step(s) {steps('slip_steps')} (up to {slip * 1e3:.2g} mm)")
    if summary["joint_rate_steps"]:
        parts.append(f"a joint rate passed its limit in step(s) {steps('joint_rate_steps')}")
    if not parts:
        # A soft contact (MuJoCo) has no impact: null impact fields.
        if summary["inadmissible_impact_steps"] is None:
            return "no foot slid (soft contact: no impacts)"
        return "every impact admissible, no foot slid"
    return "; ".join(parts)

