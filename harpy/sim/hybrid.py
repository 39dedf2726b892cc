"""The hybrid walk: SS -> impact -> relabel -> DS -> SS -> ..., run on the contact-faithful
plant (``harpy.sim.plant``).

The phases are the controllers' schedule, not the plant's: the SS controller runs from the
end of DS until the swing foot lands past ``touchdown_guard``, then the DS controller for
the gait's DS duration, whatever the feet do. The feet are unilateral Coulomb contacts
throughout; a foot that slides, leaves or lands is recorded as an event of its step.

The state is kept in the canonical labels of the gait (stance = right, stance foot at the
origin at the start of the step) and relabelled with R_s^d at every touchdown; the physical
stance leg and the stance foot's world x are carried beside it, and every logged sample is
in physical coordinates.

Controllers run at a fixed rate (``control_period``) with zero-order hold, as on the robot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from harpy.control.ds_mpc import MpcStats, state_distance
from harpy.control.gait import Gait, other_leg, warn_if_made_for_other_parameters
from harpy.control.hzd import ControlOutput, OutputTerms
from harpy.control.vlip_erg import VlipSample
from harpy.dynamics.coulomb import STICK
from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, CANONICAL_STANCE, CANONICAL_SWING, FEET
from harpy.errors import ParameterError, SolverError
from harpy.sim.plant import (
    AIR,
    MODE_CODES,
    NO_FORCE,
    ContactError,
    ContactPlant,
    PeriodResult,
    PlantState,
    ground_after_impact,
    initial_ground,
)
from harpy.sim.records import (
    PHASE_DS,
    PHASE_SS,
    ContactEventRecord,
    ImpactReport,
    JointEvent,
    StepReport,
    VlipRecord,
    WalkLog,
    friction_ratio,
)

__all__ = ["PHASE_DS", "PHASE_SS", "FallError",
           "HybridSimulator", "SimulationSettings", "StepReport", "WalkLog"]


@dataclass(frozen=True)
class SimulationSettings:
    control_period: float | None = None  # s, zero-order hold; None: 1 / params.control.rate
    substeps: int = 2               # RK4 steps of the plant per control period
    touchdown_guard: float = 0.5    # phase s before which a landing is not the touchdown
    max_ss_factor: float = 2.0      # an SS longer than this x nominal is "no touchdown"
    fall_hip_height: float = 0.25   # m, hip below this is a fall
    fall_torso_pitch: float = 1.0   # rad, |torso pitch| beyond this is a fall


def physical_foot(foot: str, stance: str) -> str:
    """The physical leg of canonical ``foot`` while the physical ``stance`` leg is in stance."""
    return foot if stance == CANONICAL_STANCE else other_leg(foot)


@dataclass(frozen=True)
class _JointTable:
    """The actuated joints' coordinates, mechanical ranges (rad) and physical names with
    either leg in stance, as the fall check reads them at every sample."""

    indices: tuple[int, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    physical_names: dict[str, tuple[str, ...]]  # by the physical stance leg

    @classmethod
    def of(cls, robot) -> _JointTable:
        limits = robot.params.limits
        ranges = [(limits.hip_min, limits.hip_max) if name.endswith("hip")
                  else (limits.knee_min, limits.knee_max) for name in ACTUATED_JOINT_NAMES]
        names = {stance: tuple(name.replace(leg, physical_foot(leg, stance))
                               for name in ACTUATED_JOINT_NAMES
                               for leg in [name.split("_")[0]]) for stance in FEET}
        return cls(indices=tuple(robot.index(name) for name in ACTUATED_JOINT_NAMES),
                   low=tuple(r[0] for r in ranges), high=tuple(r[1] for r in ranges),
                   physical_names=names)


class SsController(Protocol):
    """What the simulator asks of an SS controller (``HzdController`` and its kind)."""

    last: VlipSample | None  # the VLIP quantities of the last sample, if it has them

    def start_single_support(self, q_s: np.ndarray, v_s: np.ndarray) -> None: ...

    def control(self, q_s: np.ndarray, v_s: np.ndarray) -> ControlOutput: ...

    def output_terms(self, q_s: np.ndarray, v_s: np.ndarray) -> OutputTerms: ...


class Disturbance(Protocol):
    """A push on the torso COM during SS: ``at`` returns the world force (x, z) in N held over
    the sample and an impulse (x, z) in N s applied at its start (None when absent)."""

    def at(self, t: float, step: int, s: float) -> tuple[np.ndarray | None,
                                                         np.ndarray | None]: ...


class DsController(Protocol):
    stats: MpcStats | None  # timings and fallbacks of a predictive controller

    def start(self, q: np.ndarray, v: np.ndarray) -> None: ...

    def control(self, t: float, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float]: ...


class NominalDsController:
    """The gait's nominal DS inputs, open loop (held, as the gait design assumed)."""

    stats = None

    def __init__(self, gait: Gait):
        self.gait = gait

    def start(self, q: np.ndarray, v: np.ndarray) -> None:
        pass

    def control(self, t: float, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, float]:
        return self.gait.nominal_ds_input(t)


# Why a walk ended early, the category of its ``fall_reason`` (for tables of many walks).
FALL_CAUSES = ("non-finite state", "hip low", "torso over", "joint stop", "contact failure",
               "no touchdown", "controller failure", "stopped")


class FallError(Exception):
    """Raised inside the simulation loop to end the walk; the walk log records it with its
    ``cause``, one of FALL_CAUSES."""

    def __init__(self, message: str, cause: str):
        if cause not in FALL_CAUSES:
            raise ValueError(f"fall cause {cause!r} is not one of {FALL_CAUSES}")
        super().__init__(message)
        self.cause = cause


def _check_same_kinematics(robot, plant_robot) -> None:
    """ParameterError unless the two models place every joint and frame alike."""
    models = robot.model, plant_robot.model
    same = (all(a.isApprox(b) for a, b in zip(models[0].jointPlacements,
                                              models[1].jointPlacements, strict=True))
            and all(a.placement.isApprox(b.placement) for a, b in zip(models[0].frames,
                                                                      models[1].frames,
                                                                      strict=True)))
    if not same:
        raise ParameterError("the plant's robot has other lengths than the controllers'"
                             " robot; perturb only masses, inertias and the floor")


class HybridSimulator:
    """Walks ``gait`` on ``robot`` with an SS controller and a DS controller.

    The plant is ``plant_robot`` if given: the true body and floor (``params.limits.mu_s``,
    ``mu_k``) against the controllers' model ``robot``. It must have the same kinematics,
    since states are relabelled and measured with ``robot``."""

    def __init__(self, robot, gait: Gait, ss_controller: SsController,
                 ds_controller: DsController | None = None,
                 settings: SimulationSettings | None = None,
                 disturbance: Disturbance | None = None, plant_robot=None):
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
        if plant_robot is not None:
            _check_same_kinematics(robot, plant_robot)
        self.plant = ContactPlant(plant_robot or robot, self.settings.substeps)
        self.mpc_settings = robot.params.mpc
        self._joints = _JointTable.of(robot)
        n_ds = gait.ds_duration / self.settings.control_period
        self.ds_samples = round(n_ds)
        if not math.isclose(n_ds, self.ds_samples, rel_tol=1e-9):
            raise ParameterError(
                f"the gait's DS duration {gait.ds_duration} s is not a whole number of control"
                f" periods ({self.settings.control_period} s): design the gait with a"
                " double_support.duration that is a multiple of the control period")

    # ----------------------------------------------------------------- frames
    def _physical(self, x: np.ndarray, stance: str, offset: float = 0.0) -> np.ndarray:
        """Canonical q or v (7) to physical coordinates, a copy; ``offset`` added to hip x."""
        out = x.copy() if stance == CANONICAL_STANCE else x[self.robot.swap_permutation]
        out[0] += offset
        return out

    def _log(self, log: WalkLog, t, phase, report: StepReport, foot_x, state: PlantState,
             u, thrust, period: PeriodResult, s: float) -> None:
        stance = report.stance if phase == PHASE_SS else other_leg(report.stance)
        log.t.append(t)
        log.phase.append(phase)
        log.step.append(report.index)
        log.stance.append(stance)
        log.stance_foot_x.append(foot_x)
        log.q.append(self._physical(state.q, stance, foot_x))
        log.v.append(self._physical(state.v, stance))
        log.u.append(u.copy() if stance == CANONICAL_STANCE else self.robot.swap_inputs(u))
        log.thrust.append(thrust)
        # The canonical feet in the order of the physical ones, left and right.
        left, right = FEET if stance == CANONICAL_STANCE else FEET[::-1]
        forces, modes = period.forces, period.modes
        log.forces.append((forces.get(left, NO_FORCE), forces.get(right, NO_FORCE)))
        log.modes.append((MODE_CODES[modes.get(left, AIR)], MODE_CODES[modes.get(right, AIR)]))
        log.s.append(s)

    def _check_state(self, report: StepReport, t: float, state: PlantState,
                     stance: str) -> None:
        """A fall ends the walk: non-finite, hip low, torso over, a joint at its stop."""
        # Python floats: a few numbers are cheaper to check one by one than as arrays.
        settings, q, v = self.settings, state.q.tolist(), state.v.tolist()
        if not all(map(math.isfinite, q + v)):
            raise FallError("non-finite state", "non-finite state")
        if q[1] < settings.fall_hip_height:
            raise FallError(f"hip height {q[1]:.3f} m below {settings.fall_hip_height} m",
                            "hip low")
        if abs(q[2]) > settings.fall_torso_pitch:
            raise FallError(f"torso pitch {q[2]:.3f} rad beyond"
                            f" {settings.fall_torso_pitch} rad", "torso over")
        joints, rate_limit = self._joints, self.robot.params.limits.joint_velocity_limit
        names = joints.physical_names[stance]
        # The rates first: a sample that ends at a joint stop is reported whole.
        rates = [v[index] for index in joints.indices]
        fastest = max(map(abs, rates))
        report.max_joint_rate = max(report.max_joint_rate, fastest)
        if fastest > rate_limit:
            for name, rate in zip(names, rates, strict=True):
                if abs(rate) > rate_limit and not any(e.joint == name
                                                      for e in report.joint_rate_events):
                    report.joint_rate_events.append(JointEvent(t, name, rate, rate_limit))
        for index, name, low, high in zip(joints.indices, names, joints.low, joints.high,
                                          strict=True):
            angle = q[index]
            if not low <= angle <= high:
                bound = low if angle < low else high
                report.joint_limit_events.append(JointEvent(t, name, angle, bound))
                raise FallError(f"{name} joint at {angle:+.3f} rad reached its mechanical stop"
                                f" at {bound:+.3f} rad", "joint stop")

    def _record_contacts(self, report: StepReport, t: float, period: PeriodResult,
                         stance: str, contact_x: dict[str, float], state: PlantState) -> None:
        """Contact events, slip distances and sliding of one period, physical feet."""
        for event in period.events:
            report.contact_events.append(ContactEventRecord(
                t + event.t, physical_foot(event.foot, stance), event.before,
                event.after))
        for foot in FEET:
            physical = physical_foot(foot, stance)
            if foot not in state.ground:
                contact_x.pop(foot, None)
                continue
            contact = state.ground[foot]
            # A sticking foot is at its anchor (the plant holds it there).
            x = float(contact.anchor[0] if contact.mode == STICK
                      else self.robot.foot_position(state.q, foot)[0])
            start = contact_x.setdefault(foot, x)
            report.slip[physical] = max(report.slip[physical], abs(x - start))
            if period.modes.get(foot) == "slide":
                report.slid = True

    # ----------------------------------------------------------------- phases
    def _single_support(self, log, report, state: PlantState, t, foot_x):
        settings, period = self.settings, self.settings.control_period
        t_max = t + settings.max_ss_factor * self.gait.ss_duration
        t_start = t
        self.ss_controller.start_single_support(state.q[2:], state.v[2:])
        vlip_first = len(log.vlip)
        contact_x: dict[str, float] = {}
        while True:
            push, impulse = None, None
            if self.disturbance is not None:
                s_now = self.gait.phase(float(state.q[0] - self._stance_x(state)))
                # World (x, z) vectors: relabelling the legs leaves them as they are.
                push, impulse = self.disturbance.at(t, report.index, s_now)
                if impulse is not None:
                    events = self.plant.push(state, impulse)
                    self._record_contacts(report, t, PeriodResult(state, {}, 0.0,
                                                                  events=events),
                                          report.stance, contact_x, state)
            output = self.ss_controller.control(state.q[2:], state.v[2:])
            u = output.u
            self._check_state(report, t, state, report.stance)
            armed = output.terms.s > settings.touchdown_guard
            try:
                result = self.plant.period(state, u, 0.0, period, push,
                                           stop_foot=CANONICAL_SWING if armed else None)
            except ContactError as failure:
                raise FallError(f"contact: {failure}", "contact failure") from None
            self._log(log, t, PHASE_SS, report, foot_x, state, u, 0.0, result,
                      output.terms.s)
            if self.ss_controller.last is not None:
                log.vlip.append(VlipRecord(t, self.ss_controller.last, u))
            if push is not None or impulse is not None:
                report.pushed = True
            report.peak_torque = max(report.peak_torque, *map(abs, u.tolist()))
            report.peak_requested_torque = max(report.peak_requested_torque,
                                               *map(abs, output.u_requested.tolist()))
            report.saturated_samples += int(output.saturated)
            stance_force = result.forces[CANONICAL_STANCE]
            if CANONICAL_STANCE in state.ground:
                report.ss_min_normal_force = min(report.ss_min_normal_force,
                                                 float(stance_force[1]))
                report.ss_max_friction_ratio = max(report.ss_max_friction_ratio,
                                                   friction_ratio(stance_force))
            height = self._swing_height(state)
            report.max_swing_height = max(report.max_swing_height, height)
            if 0.1 < output.terms.s < 0.9:
                report.min_swing_height = min(report.min_swing_height, height)
            state = result.state
            self._record_contacts(report, t, result, report.stance, contact_x, state)
            t += result.duration
            if result.touchdown:
                report.ss_duration = t - t_start
                if len(log.vlip) > vlip_first:
                    report.erg_active_fraction = float(np.mean(
                        [record.sample.active for record in log.vlip[vlip_first:]]))
                return state, t
            if t > t_max:
                raise FallError(f"no touchdown within {settings.max_ss_factor} x the nominal SS",
                                "no touchdown")

    def _stance_x(self, state: PlantState) -> float:
        return float(self.robot.foot_position(state.q, CANONICAL_STANCE)[0])

    def _swing_height(self, state: PlantState) -> float:
        return float(self.robot.foot_position(state.q, CANONICAL_SWING)[1])

    def _touchdown(self, report: StepReport, state: PlantState) -> PlantState:
        """The step's impact at the swing foot's landing, then R_s^d. The physical impact is
        the complementarity one; eq. (3)'s two-point map is what the paper assumes, and it is
        admissible when both feet are down and its impulses are ones the ground can give."""
        robot, stance = self.plant.robot, report.stance
        q_minus, v_minus = state.q, state.v
        both_down = CANONICAL_STANCE in state.ground
        all_stick = robot.contacts(FEET).impact(q_minus, v_minus) if both_down else None
        feet = FEET if both_down else (CANONICAL_SWING,)
        impact = robot.contacts(feet).complementarity_impact(q_minus, v_minus)
        report.step_length = float(robot.foot_position(q_minus, CANONICAL_SWING)[0])
        report.energy_lost = (robot.energy(q_minus, v_minus).kinetic
                              - robot.energy(q_minus, impact.v_plus).kinetic)

        def physical(values: dict) -> dict:
            return {physical_foot(f, stance): value for f, value in values.items()}

        report.impact = ImpactReport(
            model=impact.model, admissible=bool(all_stick is not None and all_stick.admissible),
            impulses=physical({f: p.tolist() for f, p in impact.impulses.items()}),
            modes=physical(impact.modes),
            all_stick_impulses=(physical({f: p.tolist() for f, p in all_stick.impulses.items()})
                                if all_stick is not None else None))
        # Relabel: the arriving foot becomes the stance foot, at the origin.
        q_plus = robot.swap_legs(q_minus)
        q_plus[0] -= report.step_length
        v_plus = robot.swap_legs(impact.v_plus)
        ground = ground_after_impact(robot, q_plus, v_plus, tuple(other_leg(f) for f in feet))
        when = report.t_start + report.ss_duration
        for foot in FEET:
            before = state.mode(foot)
            after = ground[other_leg(foot)].mode if other_leg(foot) in ground else AIR
            if before != after:
                report.contact_events.append(ContactEventRecord(
                    when, physical_foot(foot, stance), before, after))
        return PlantState(q_plus, v_plus, ground)

    def _double_support(self, log, report, state: PlantState, t, foot_x):
        period = self.settings.control_period
        self.ds_controller.start(state.q, state.v)
        stats = self.ds_controller.stats
        first = (len(stats.step_us), len(stats.fallbacks)) if stats is not None else None
        minimum = {CANONICAL_STANCE: math.inf, CANONICAL_SWING: math.inf}
        ratio = {CANONICAL_STANCE: 0.0, CANONICAL_SWING: 0.0}
        contact_x: dict[str, float] = {}
        ds_stance = other_leg(report.stance)  # the arriving leg, canonical stance now
        for k in range(self.ds_samples):
            u, thrust = self.ds_controller.control(k * period, state.q, state.v)
            try:
                result = self.plant.period(state, u, thrust, period)
            except ContactError as failure:
                raise FallError(f"contact: {failure}", "contact failure") from None
            self._log(log, t, PHASE_DS, report, foot_x, state, u, thrust, result, math.nan)
            for foot in minimum:
                if foot in state.ground:
                    minimum[foot] = min(minimum[foot], float(result.forces[foot][1]))
                    ratio[foot] = max(ratio[foot], friction_ratio(result.forces[foot]))
            report.peak_torque = max(report.peak_torque, float(np.abs(u).max()))
            report.peak_thrust = max(report.peak_thrust, abs(thrust))
            state = result.state
            self._record_contacts(report, t, result, ds_stance, contact_x, state)
            t += period
            self._check_state(report, t, state, ds_stance)
        if stats is not None:
            times = stats.step_us[first[0]:]
            report.mpc_step_us_median = float(np.median(times)) if times else math.nan
            report.mpc_step_us_max = float(np.max(times)) if times else math.nan
            report.mpc_fallbacks = len(stats.fallbacks) - first[1]
        names = {CANONICAL_STANCE: ds_stance, CANONICAL_SWING: other_leg(ds_stance)}
        report.ds_min_normal_force = {names[f]: value for f, value in minimum.items()}
        report.ds_max_friction_ratio = {names[f]: value for f, value in ratio.items()}
        return state, t

    def double_support_phase(self, q: np.ndarray, v: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, StepReport, WalkLog]:
        """One DS phase alone from a relabelled post-impact state (canonical, stance foot at
        the origin, both feet down): the end state, its report and the samples."""
        log = WalkLog()
        report = StepReport(index=0, stance=CANONICAL_SWING, t_start=0.0)
        report.post_impact_error = state_distance(q, v, self.gait.q0, self.gait.v0,
                                                  self.mpc_settings)
        state = PlantState(np.array(q, dtype=float), np.array(v, dtype=float),
                           initial_ground(self.robot, q, FEET))
        state, _ = self._double_support(log, report, state, 0.0, 0.0)
        report.invariance_error = state_distance(state.q, state.v, self.gait.q0,
                                                 self.gait.v0, self.mpc_settings)
        return state.q, state.v, report, log

    # ----------------------------------------------------------------- walk
    def run(self, steps: int, q0: np.ndarray | None = None, v0: np.ndarray | None = None,
            progress=None) -> WalkLog:
        """Walk ``steps`` steps from the SS start (canonical, default the gait's x_s0): the
        stance foot put at the origin at rest, the swing foot on the ground or above it."""
        log = WalkLog()
        q_e = np.array(self.gait.q0 if q0 is None else q0, dtype=float)
        v_e = np.array(self.gait.v0 if v0 is None else v0, dtype=float)
        # The SS start: the stance foot at the origin and at rest, the joints as given.
        q_e, v_e = self.ss.embed(q_e[2:], v_e[2:])
        state = PlantState(q_e, v_e, initial_ground(self.robot, q_e, FEET))
        stance, foot_x, t = CANONICAL_STANCE, 0.0, 0.0
        log.section_states.append((q_e.copy(), v_e.copy()))
        for index in range(steps):
            report = StepReport(index=index, stance=stance, t_start=t)
            log.steps.append(report)
            try:
                state, t = self._single_support(log, report, state, t, foot_x)
                state = self._touchdown(report, state)
                foot_x += report.step_length
                stance = other_leg(stance)
                report.post_impact_error = state_distance(state.q, state.v, self.gait.q0,
                                                          self.gait.v0, self.mpc_settings)
                state, t = self._double_support(log, report, state, t, foot_x)
            except FallError as fall:
                log.fell, log.fall_reason, log.fall_step = True, str(fall), index
                log.fall_cause = fall.cause
                break
            except (np.linalg.LinAlgError, SolverError) as failure:
                # A controller that cannot compute (a singular decoupling matrix, a solver
                # error) ends the walk as a result too.
                log.fell, log.fall_step = True, index
                log.fall_reason = f"controller failure: {failure}"
                log.fall_cause = "controller failure"
                break
            report.speed = report.step_length / (report.ss_duration + self.gait.ds_duration)
            report.invariance_error = state_distance(state.q, state.v, self.gait.q0,
                                                     self.gait.v0, self.mpc_settings)
            terms = self.ss_controller.output_terms(state.q[2:], state.v[2:])
            report.invariance_y = float(np.abs(terms.y).max())
            report.invariance_dy = float(np.abs(terms.dy).max())
            report.completed = True
            log.section_states.append((state.q.copy(), state.v.copy()))
            if progress is not None:
                progress(index + 1, steps)
        return log
