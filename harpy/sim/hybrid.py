"""The hybrid simulator: SS -> impact -> relabel -> DS -> SS -> ...

The state is kept in the canonical labels of the gait (stance = right, stance foot at the
origin) and relabelled with R_s^d at every impact; the physical stance leg and stance-foot
position are carried beside it, and every logged sample is in physical coordinates.

Controllers run at a fixed rate (``control_period``) with zero-order hold, as on the robot;
the plant is integrated with RK4 between samples. Touchdown (swing foot height crossing 0
downward, sought only once the phase passes ``touchdown_guard`` so that the lift-off
scuff is not taken for a touchdown) is located inside the sample by root-finding on the
re-integrated state, not at the nearest sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.optimize import brentq

from harpy.control.ds_mpc import state_distance
from harpy.control.gait import (
    CANONICAL_STANCE,
    CANONICAL_SWING,
    Gait,
    other_leg,
    touchdown_reset,
    warn_if_made_for_other_parameters,
)
from harpy.control.hzd import ControlOutput
from harpy.dynamics.integration import rk4_step
from harpy.errors import ParameterError, SolverError

PHASE_SS, PHASE_DS = 0, 1
VLIP_COLUMNS = ("t", "length", "reference", "governed", "force", "standard_force",
                *(f"mapped_{j}" for j in range(4)), *(f"mapped_standard_{j}" for j in range(4)),
                "force_low", "force_high", "erg_active")
VLIP_COLUMN = {name: i for i, name in enumerate(VLIP_COLUMNS)}  # name -> column of the log


@dataclass(frozen=True)
class SimulationSettings:
    control_period: float | None = None  # s, zero-order hold; None: 1 / params.control.rate
    substeps: int = 2               # RK4 steps of the plant per control period
    touchdown_guard: float = 0.5    # phase s before which touchdown is not sought
    max_ss_factor: float = 2.0      # an SS longer than this x nominal is "no touchdown"
    fall_hip_height: float = 0.25   # m, hip below this is a fall
    fall_torso_pitch: float = 1.0   # rad, |torso pitch| beyond this is a fall


class SsController(Protocol):
    def control(self, q_s: np.ndarray, v_s: np.ndarray) -> ControlOutput: ...


class Disturbance(Protocol):
    """A push on the torso COM during SS: ``at`` returns the world force (x, z) in N held over
    the sample and an impulse (x, z) in N s applied at its start (None when absent)."""

    def at(self, t: float, step: int, s: float) -> tuple[np.ndarray | None,
                                                         np.ndarray | None]: ...


class DsController(Protocol):
    def start(self, q: np.ndarray, v: np.ndarray) -> None: ...

    def control(self, t: float, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float]: ...


class NominalDsController:
    """The gait's nominal DS inputs, open loop (held, as the gait design assumed)."""

    def __init__(self, gait: Gait):
        self.gait = gait

    def start(self, q: np.ndarray, v: np.ndarray) -> None:
        pass

    def control(self, t: float, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float]:
        return self.gait.nominal_ds_input(t)


@dataclass
class StepReport:
    """One step: SS, impact, DS. Errors are distances to x_s0 in MPC scales (``state_distance``:
    hip x, hip z, torso pitch and their rates, each divided by its scale)."""

    index: int
    stance: str                 # physical stance leg during this step's SS
    t_start: float
    ss_duration: float = math.nan
    step_length: float = math.nan
    speed: float = math.nan
    impulses: dict[str, list[float]] = field(default_factory=dict)  # physical feet, N s
    energy_lost: float = math.nan      # J, at impact
    post_impact_error: float = math.nan
    invariance_error: float = math.nan
    invariance_y: float = math.nan     # max |y| at the end of DS, rad
    invariance_dy: float = math.nan    # max |dy| at the end of DS, rad/s
    peak_torque: float = 0.0           # N m, applied
    peak_requested_torque: float = 0.0
    saturated_samples: int = 0
    peak_thrust: float = 0.0
    min_swing_height: float = math.inf  # m, over 0.1 < s < 0.9
    max_swing_height: float = 0.0       # m
    ss_min_normal_force: float = math.inf
    ss_max_friction_ratio: float = 0.0
    ds_min_normal_force: dict[str, float] = field(default_factory=dict)
    ds_max_friction_ratio: dict[str, float] = field(default_factory=dict)
    mpc_step_us_median: float = math.nan
    mpc_step_us_max: float = math.nan
    mpc_fallbacks: int = 0
    erg_active_fraction: float = math.nan
    pushed: bool = False
    completed: bool = False


@dataclass
class WalkLog:
    """Samples at the control rate, in physical coordinates, and the step reports."""

    t: list[float] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    step: list[int] = field(default_factory=list)
    stance: list[str] = field(default_factory=list)
    stance_foot_x: list[float] = field(default_factory=list)  # m, world
    q: list[np.ndarray] = field(default_factory=list)
    v: list[np.ndarray] = field(default_factory=list)
    u: list[np.ndarray] = field(default_factory=list)
    thrust: list[float] = field(default_factory=list)
    forces: list[np.ndarray] = field(default_factory=list)  # [left t, left n, right t, right n]
    s: list[float] = field(default_factory=list)
    steps: list[StepReport] = field(default_factory=list)
    section_states: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    # One row per SS sample of a VLIP/ERG controller: t, l, r, w, u_v, u_v standard,
    # Upsilon(u_v) (4), Upsilon(u_v standard) (4), lowest and highest u_v, ERG active.
    vlip: list[tuple[float, ...]] = field(default_factory=list)
    fell: bool = False
    fall_reason: str = ""
    fall_step: int | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        return {"t": np.array(self.t), "phase": np.array(self.phase), "step": np.array(self.step),
                "stance_is_left": np.array([s == "left" for s in self.stance]),
                "stance_foot_x": np.array(self.stance_foot_x),
                "q": np.array(self.q).reshape(-1, 7), "v": np.array(self.v).reshape(-1, 7),
                "u": np.array(self.u).reshape(-1, 4), "thrust": np.array(self.thrust),
                "forces": np.array(self.forces).reshape(-1, 4), "s": np.array(self.s),
                "vlip": np.array(self.vlip).reshape(-1, len(VLIP_COLUMNS))}


class FallError(Exception):
    """Raised inside the simulation loop to end the walk; the walk log records it."""


def friction_ratio(force: np.ndarray) -> float:
    return abs(force[0]) / force[1] if force[1] > 0 else math.inf


class HybridSimulator:
    """Walks ``gait`` on ``robot`` with an SS controller and a DS controller."""

    def __init__(self, robot, gait: Gait, ss_controller: SsController,
                 ds_controller: DsController | None = None,
                 settings: SimulationSettings | None = None,
                 disturbance: Disturbance | None = None):
        warn_if_made_for_other_parameters(gait, robot.params)
        self.robot = robot
        self.gait = gait
        self.ss_controller = ss_controller
        self.settings = settings or SimulationSettings()
        if self.settings.control_period is None:
            from dataclasses import replace

            self.settings = replace(self.settings, control_period=robot.params.control.period)
        self.disturbance = disturbance
        self.ds_controller = ds_controller or NominalDsController(gait)
        self.ss = robot.single_support(CANONICAL_STANCE)
        self.mpc_settings = robot.params.mpc
        n_ds = gait.ds_duration / self.settings.control_period
        self.ds_samples = round(n_ds)
        if not math.isclose(n_ds, self.ds_samples, rel_tol=1e-9):
            raise ParameterError(
                f"the gait's DS duration {gait.ds_duration} s is not a whole number of control"
                f" periods ({self.settings.control_period} s): design the gait with a"
                " double_support.duration that is a multiple of the control period")

    # ----------------------------------------------------------------- plant
    def _rk4(self, q_s, v_s, u, duration, push=None):
        h = duration / self.settings.substeps
        forward = self.ss.forward_dynamics

        def acceleration(q, v):
            return forward(q, v, u, push)[0]

        for _ in range(self.settings.substeps):
            q_s, v_s = rk4_step(q_s, v_s, h, acceleration)
        return q_s, v_s

    def _swing_height(self, q_s) -> float:
        return float(self.ss.swing_foot_position(q_s)[1])

    # ----------------------------------------------------------------- frames
    def _physical(self, x: np.ndarray, stance: str, offset: float = 0.0) -> np.ndarray:
        """Canonical q or v (7) to physical coordinates; ``offset`` added to hip x."""
        out = x if stance == CANONICAL_STANCE else self.robot.swap_legs(x)
        out = out.copy()
        out[0] += offset
        return out

    def _physical_u(self, u: np.ndarray, stance: str) -> np.ndarray:
        return u.copy() if stance == CANONICAL_STANCE else self.robot.swap_inputs(u)

    def _log(self, log: WalkLog, t, phase, step, stance, foot_x, q_e, v_e, u, thrust,
             forces_canonical: dict[str, np.ndarray], s: float) -> None:
        log.t.append(t)
        log.phase.append(phase)
        log.step.append(step)
        log.stance.append(stance)
        log.stance_foot_x.append(foot_x)
        log.q.append(self._physical(q_e, stance, foot_x))
        log.v.append(self._physical(v_e, stance))
        log.u.append(self._physical_u(u, stance))
        log.thrust.append(thrust)
        physical = {stance: forces_canonical.get(CANONICAL_STANCE, np.zeros(2)),
                    other_leg(stance): forces_canonical.get(CANONICAL_SWING, np.zeros(2))}
        log.forces.append(np.concatenate([physical["left"], physical["right"]]))
        log.s.append(s)

    @staticmethod
    def _log_vlip(log: WalkLog, sample) -> None:
        if sample is None:
            return
        log.vlip.append((log.t[-1], sample.length, sample.reference, sample.governed,
                         sample.force, sample.standard_force, *sample.mapped_torques,
                         *sample.mapped_standard_torques, sample.force_bounds[0],
                         sample.force_bounds[1], float(sample.active)))

    def _check_fall(self, q_e, v_e) -> None:
        settings = self.settings
        if not (np.all(np.isfinite(q_e)) and np.all(np.isfinite(v_e))):
            raise FallError("non-finite state")
        if q_e[1] < settings.fall_hip_height:
            raise FallError(f"hip height {q_e[1]:.3f} m below {settings.fall_hip_height} m")
        if abs(q_e[2]) > settings.fall_torso_pitch:
            raise FallError(f"torso pitch {q_e[2]:.3f} rad beyond {settings.fall_torso_pitch} rad")

    # ----------------------------------------------------------------- phases
    def _single_support(self, log, report, q_s, v_s, t, foot_x):
        settings, period = self.settings, self.settings.control_period
        t_max = t + settings.max_ss_factor * self.gait.ss_duration
        t_start = t
        start = getattr(self.ss_controller, "start_single_support", None)
        if start is not None:
            start(q_s, v_s)
        vlip_first = len(log.vlip)
        while True:
            push, impulse = None, None
            if self.disturbance is not None:
                s_now = self.gait.phase(float(self.ss.embed(q_s)[0][0]))
                # World (x, z) vectors: relabelling the legs leaves them as they are.
                push, impulse = self.disturbance.at(t, report.index, s_now)
                if impulse is not None:
                    v_s = self.ss.torso_impulse(q_s, v_s, impulse)
            output = self.ss_controller.control(q_s, v_s)
            u = output.u
            _, force = self.ss.forward_dynamics(q_s, v_s, u, push)
            q_e, v_e = self.ss.embed(q_s, v_s)
            self._check_fall(q_e, v_e)
            self._log(log, t, PHASE_SS, report.index, report.stance, foot_x, q_e, v_e, u, 0.0,
                      {CANONICAL_STANCE: force}, output.terms.s)
            self._log_vlip(log, getattr(self.ss_controller, "last", None))
            if push is not None or impulse is not None:
                report.pushed = True
            report.peak_torque = max(report.peak_torque, float(np.abs(u).max()))
            report.peak_requested_torque = max(report.peak_requested_torque,
                                               float(np.abs(output.u_requested).max()))
            report.saturated_samples += int(output.saturated)
            if force[1] <= 0.0:
                raise FallError(f"stance foot lifted off (normal force {force[1]:.3f} N)")
            report.ss_min_normal_force = min(report.ss_min_normal_force, float(force[1]))
            report.ss_max_friction_ratio = max(report.ss_max_friction_ratio,
                                               friction_ratio(force))
            height = self._swing_height(q_s)
            report.max_swing_height = max(report.max_swing_height, height)
            if 0.1 < output.terms.s < 0.9:
                report.min_swing_height = min(report.min_swing_height, height)
            q_next, v_next = self._rk4(q_s, v_s, u, period, push)
            armed = output.terms.s > settings.touchdown_guard
            if armed and self._swing_height(q_next) <= 0.0:
                def height_after(tau, q_s=q_s, v_s=v_s, u=u, push=push):
                    return self._swing_height(self._rk4(q_s, v_s, u, tau, push)[0])

                tau = brentq(height_after, 1e-9, period, xtol=1e-12)
                q_s, v_s = self._rk4(q_s, v_s, u, tau, push)
                report.ss_duration = t + tau - t_start
                if len(log.vlip) > vlip_first:
                    report.erg_active_fraction = float(np.mean(
                        [row[-1] for row in log.vlip[vlip_first:]]))
                return q_s, v_s, t + tau
            if not armed and self._swing_height(q_next) < -1e-3:
                raise FallError("swing foot through the ground before mid-step")
            q_s, v_s, t = q_next, v_next, t + period
            if t > t_max:
                raise FallError(f"no touchdown within {settings.max_ss_factor} x the nominal SS")

    def _double_support(self, log, report, q, v, t, foot_x, stance):
        period = self.settings.control_period
        anchors = self.robot.double_support_contacts.positions(q)
        self.ds_controller.start(q, v)
        stats = getattr(self.ds_controller, "stats", None)
        first = (len(stats.step_us), len(stats.fallbacks)) if stats is not None else None
        minimum = {CANONICAL_STANCE: math.inf, CANONICAL_SWING: math.inf}
        ratio = {CANONICAL_STANCE: 0.0, CANONICAL_SWING: 0.0}
        for k in range(self.ds_samples):
            u, thrust = self.ds_controller.control(k * period, q, v)
            result = self.robot.double_support(q, v, u, thrust)
            self._log(log, t, PHASE_DS, report.index, stance, foot_x, q, v, u, thrust,
                      result.forces, math.nan)
            for foot in minimum:
                minimum[foot] = min(minimum[foot], float(result.forces[foot][1]))
                ratio[foot] = max(ratio[foot], friction_ratio(result.forces[foot]))
            report.peak_torque = max(report.peak_torque, float(np.abs(u).max()))
            report.peak_thrust = max(report.peak_thrust, abs(thrust))
            q, v = self.robot.double_support_step(q, v, u, thrust, period, anchors)
            t += period
            self._check_fall(q, v)
        if stats is not None:
            times = stats.step_us[first[0]:]
            report.mpc_step_us_median = float(np.median(times)) if times else math.nan
            report.mpc_step_us_max = float(np.max(times)) if times else math.nan
            report.mpc_fallbacks = len(stats.fallbacks) - first[1]
        names = {CANONICAL_STANCE: stance, CANONICAL_SWING: other_leg(stance)}
        report.ds_min_normal_force = {names[f]: value for f, value in minimum.items()}
        report.ds_max_friction_ratio = {names[f]: value for f, value in ratio.items()}
        if min(minimum.values()) <= 0.0:
            raise FallError(f"a foot lifted off in double support (normal force"
                       f" {min(minimum.values()):.3f} N)")
        return q, v, t

    def double_support_phase(self, q: np.ndarray, v: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, StepReport, WalkLog]:
        """One DS phase alone from a relabelled post-impact state (canonical, stance foot at
        the origin): the end state, its report and the samples. A fall raises FallError."""
        log, report = WalkLog(), StepReport(index=0, stance=CANONICAL_STANCE, t_start=0.0)
        report.post_impact_error = state_distance(q, v, self.gait.q0, self.gait.v0,
                                                  self.mpc_settings)
        q, v, _ = self._double_support(log, report, q, v, 0.0, 0.0, CANONICAL_STANCE)
        report.invariance_error = state_distance(q, v, self.gait.q0, self.gait.v0,
                                                 self.mpc_settings)
        return q, v, report, log

    # ----------------------------------------------------------------- walk
    def run(self, steps: int, q0: np.ndarray | None = None, v0: np.ndarray | None = None,
            progress=None) -> WalkLog:
        """Walk ``steps`` steps from the SS start (canonical, default the gait's x_s0)."""
        log = WalkLog()
        q_e = np.array(self.gait.q0 if q0 is None else q0, dtype=float)
        v_e = np.array(self.gait.v0 if v0 is None else v0, dtype=float)
        stance, foot_x, t = CANONICAL_STANCE, 0.0, 0.0
        log.section_states.append((q_e.copy(), v_e.copy()))
        for index in range(steps):
            report = StepReport(index=index, stance=stance, t_start=t)
            log.steps.append(report)
            try:
                q_s, v_s, t = self._single_support(log, report, q_e[2:], v_e[2:], t, foot_x)
                q_minus, v_minus = self.ss.embed(q_s, v_s)
                touchdown = touchdown_reset(self.robot, q_minus, v_minus)
                impact = touchdown.impact
                report.step_length = touchdown.step_length
                report.energy_lost = (self.robot.energy(q_minus, v_minus).kinetic
                                      - self.robot.energy(q_minus, impact.v_plus).kinetic)
                report.impulses = {stance: impact.impulses[CANONICAL_STANCE].tolist(),
                                   other_leg(stance): impact.impulses[CANONICAL_SWING].tolist()}
                foot_x += touchdown.step_length
                stance = other_leg(stance)
                report.post_impact_error = state_distance(touchdown.q, touchdown.v,
                                                          self.gait.q0, self.gait.v0,
                                                          self.mpc_settings)
                q_e, v_e, t = self._double_support(log, report, touchdown.q, touchdown.v, t,
                                                   foot_x, stance)
            except FallError as fall:
                log.fell, log.fall_reason, log.fall_step = True, str(fall), index
                break
            except (np.linalg.LinAlgError, SolverError) as failure:
                # A controller that cannot compute (a singular decoupling matrix, a solver
                # error) ends the walk as a result too.
                log.fell, log.fall_step = True, index
                log.fall_reason = f"controller failure: {failure}"
                break
            report.speed = report.step_length / (report.ss_duration + self.gait.ds_duration)
            report.invariance_error = state_distance(q_e, v_e, self.gait.q0, self.gait.v0,
                                                     self.mpc_settings)
            terms = self._output_terms(q_e[2:], v_e[2:])
            if terms is not None:
                report.invariance_y = float(np.abs(terms.y).max())
                report.invariance_dy = float(np.abs(terms.dy).max())
            report.completed = True
            log.section_states.append((q_e.copy(), v_e.copy()))
            if progress is not None:
                progress(index + 1, steps)
        return log

    def _output_terms(self, q_s, v_s):
        output_terms = getattr(self.ss_controller, "output_terms", None)
        return output_terms(q_s, v_s) if output_terms else None
