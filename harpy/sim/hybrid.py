"""The hybrid walk: a plant (``harpy.sim.plant``) and the supervisor that runs on the robot
(``harpy.control.supervisor``), sample by sample, with the walk's records.

The supervisor's phases are the controllers' schedule (SS until the swing foot touches
down past mid-step, DS for its duration), not the plant's: the feet are unilateral Coulomb
contacts throughout, and a foot that slides, leaves or lands is recorded as an event of its
step. The walk ends at a fall (the hip low, the torso over, a joint at its mechanical stop,
no touchdown), at a contact or controller failure, or after the steps asked for.

Controllers run at a fixed rate (``control_period``) with zero-order hold, as on the robot.
Every logged sample is in the world frame and the physical legs.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from itertools import accumulate
from typing import Protocol

import numpy as np

from harpy.control.ds_mpc import NominalDsController
from harpy.control.gait import Gait, other_leg, warn_if_made_for_other_parameters
from harpy.control.interface import Measurement
from harpy.control.supervisor import (
    PHASE_DS,
    PHASE_SS,
    DsController,
    SsController,
    StepToStep,
    Supervisor,
    SupervisorSample,
    SupervisorSettings,
)
from harpy.control.vlip_erg import ROLLOUT_COLUMNS, SINGULAR_PIVOTS, VlipErgController
from harpy.dynamics.contact_model import AIR, MODE_CODES, NO_FORCE, ContactError, landing_level
from harpy.dynamics.coulomb import SLIDE, STICK
from harpy.dynamics.robot import ACTUATED_JOINT_NAMES, CANONICAL_STANCE, FEET
from harpy.errors import InputError, ParameterError, SolverError
from harpy.sim.plant import ContactPlant, ImpactRecord, Plant, PlantState, PlantStep
from harpy.sim.records import (
    SWING_CLEARANCE_PHASES,
    ContactEventRecord,
    ImpactReport,
    JointEvent,
    StepReport,
    VlipRecord,
    WalkLog,
    friction_ratio,
)
from harpy.sim.rollout import RolledOut, SsRollout

__all__ = ["PHASE_DS", "PHASE_SS", "FallError",
           "HybridSimulator", "SimulationSettings", "StepReport", "WalkLog"]


@dataclass(frozen=True)
class SimulationSettings:
    control_period: float | None = None  # s, zero-order hold; None: 1 / params.control.rate
    substeps: int = 2               # RK4 steps of the rigid plant per control period
    touchdown_guard: float = 0.5    # phase s before which a landing is not the touchdown
    max_ss_factor: float = 2.0      # an SS longer than this x nominal is "no touchdown"
    fall_hip_height: float = 0.25   # m, hip below this is a fall
    fall_torso_pitch: float = 1.0   # rad, |torso pitch| beyond this is a fall
    # SS periods rolled out in one evaluation between events (harpy.sim.rollout), where the
    # controller and the plant allow it; 0 walks every period by itself (the reference).
    # 64: the 5-step walk 13% faster than with 32 (the Python of a batch paid half as often)
    # and as fast as with 96 (more periods computed past a landing, then dropped).
    rollout_periods: int = 64


@dataclass(frozen=True)
class _JointTable:
    """The actuated joints' coordinates and mechanical ranges (rad), as the fall check reads
    them at every sample."""

    indices: tuple[int, ...]
    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    @classmethod
    def of(cls, robot) -> _JointTable:
        limits = robot.params.limits
        ranges = [(limits.hip_min, limits.hip_max) if name.endswith("hip")
                  else (limits.knee_min, limits.knee_max) for name in ACTUATED_JOINT_NAMES]
        return cls(indices=tuple(robot.index(name) for name in ACTUATED_JOINT_NAMES),
                   names=ACTUATED_JOINT_NAMES,
                   low=tuple(r[0] for r in ranges), high=tuple(r[1] for r in ranges))


class Disturbance(Protocol):
    """A push on the torso COM during SS: ``at`` returns the world force (x, z) in N held over
    the sample and an impulse (x, z) in N s applied at its start (None when absent).
    ``phase()`` is the sample's SS phase s, computed when asked (from the kinematics).
    A sample may be asked about more than once (a rollout asks ahead of the per-period
    path, which asks again where the push begins): the answers must agree. ``reset`` is
    called as each walk starts, so that a disturbance acts anew in every walk it is in."""

    def at(self, t: float, step: int, phase: Callable[[], float]
           ) -> tuple[np.ndarray | None, np.ndarray | None]: ...

    def reset(self) -> None: ...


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


class _Step:
    """The bookkeeping of the step being walked: its report and where its records start."""

    def __init__(self, log: WalkLog, index: int, stance: str, t: float):
        self.report = StepReport(index=index, stance=stance, t_start=t)
        log.steps.append(self.report)
        self.vlip_first = len(log.vlip)
        self.contact_x: dict[str, float] = {}  # each foot's x where its contact began
        self.ds_step_us: list[float] = []
        self.ds_minimum = {foot: math.inf for foot in FEET}
        self.ds_ratio = dict.fromkeys(FEET, 0.0)


class HybridSimulator:
    """Walks ``gait`` with an SS controller and a DS controller under a ``Supervisor``, on
    ``plant`` (default: the rigid ``ContactPlant`` of ``plant_robot``, the true body and
    floor, or of ``robot``, the controllers' model). The plant's robot must have the
    controllers' kinematics."""

    def __init__(self, robot, gait: Gait, ss_controller: SsController,
                 ds_controller: DsController | None = None,
                 settings: SimulationSettings | None = None,
                 disturbance: Disturbance | None = None, plant_robot=None,
                 plant: Plant | None = None, step_to_step: StepToStep | None = None):
        warn_if_made_for_other_parameters(gait, robot.params)
        self.robot = robot
        self.gait = gait
        self.settings = settings or SimulationSettings()
        if self.settings.control_period is None:
            self.settings = replace(self.settings, control_period=robot.params.control.period)
        self.disturbance = disturbance
        self.ss_controller = ss_controller
        self.ds_controller = ds_controller or NominalDsController(gait)
        if plant is None:
            plant = ContactPlant(plant_robot or robot, self.settings.substeps)
        if plant.robot is not robot:
            _check_same_kinematics(robot, plant.robot)
        self.plant = plant
        self.supervisor = Supervisor(robot, gait, ss_controller, self.ds_controller,
                                     self.settings.control_period,
                                     SupervisorSettings(self.settings.touchdown_guard),
                                     step_to_step)
        self.ds_samples = self.supervisor.ds_samples
        self._joints = _JointTable.of(robot)
        self._hip_z, self._pitch = robot.index("hip_z"), robot.index("torso_pitch")
        periods = self.settings.rollout_periods
        if not (type(periods) is int and periods >= 0):
            raise InputError(f"rollout_periods = {periods!r}: give a whole number of SS periods"
                             " (0 walks every period by itself)")
        # harpy's own controller only: a subclass's control is not its rollout_function.
        self.rollout = (SsRollout(ss_controller, plant, periods, self.settings.control_period)
                        if periods and type(ss_controller) is VlipErgController
                        and isinstance(plant, ContactPlant) else None)

    # ----------------------------------------------------------------- records
    def _log(self, log: WalkLog, t: float, sample: SupervisorSample, q: np.ndarray,
             v: np.ndarray, u: np.ndarray, thrust: float, step: PlantStep) -> None:
        log.t.append(t)
        log.phase.append(sample.phase)
        log.step.append(sample.step)
        log.stance.append(sample.stance)
        log.stance_foot_x.append(sample.stance_x)
        log.q.append(q)
        log.v.append(v)
        log.u.append(u.copy())
        log.thrust.append(thrust)
        forces, modes = step.forces, step.modes
        log.forces.append(tuple(forces.get(foot, NO_FORCE) for foot in FEET))
        log.modes.append(tuple(MODE_CODES[modes.get(foot, AIR)] for foot in FEET))
        log.s.append(sample.s)

    def _check_state(self, report: StepReport, t: float, q: np.ndarray,
                     v: np.ndarray) -> None:
        """A fall ends the walk: non-finite, hip low, torso over, a joint at its stop."""
        # Python floats: a few numbers are cheaper to check one by one than as arrays.
        settings, q, v = self.settings, q.tolist(), v.tolist()
        if not all(map(math.isfinite, q + v)):
            raise FallError("non-finite state", "non-finite state")
        height, pitch = q[self._hip_z], q[self._pitch]
        if height < settings.fall_hip_height:
            raise FallError(f"hip height {height:.3f} m below {settings.fall_hip_height} m",
                            "hip low")
        if abs(pitch) > settings.fall_torso_pitch:
            raise FallError(f"torso pitch {pitch:.3f} rad beyond"
                            f" {settings.fall_torso_pitch} rad", "torso over")
        joints, rate_limit = self._joints, self.robot.params.limits.joint_velocity_limit
        # The rates first: a sample that ends at a joint stop is reported whole.
        rates = [v[index] for index in joints.indices]
        fastest = max(map(abs, rates))
        report.max_joint_rate = max(report.max_joint_rate, fastest)
        if fastest > rate_limit:
            for name, rate in zip(joints.names, rates, strict=True):
                if abs(rate) > rate_limit and not any(e.joint == name
                                                      for e in report.joint_rate_events):
                    report.joint_rate_events.append(JointEvent(t, name, rate, rate_limit))
        for index, name, low, high in zip(joints.indices, joints.names, joints.low,
                                          joints.high, strict=True):
            angle = q[index]
            if not low <= angle <= high:
                bound = low if angle < low else high
                report.joint_limit_events.append(JointEvent(t, name, angle, bound))
                raise FallError(f"{name} joint at {angle:+.3f} rad reached its mechanical stop"
                                f" at {bound:+.3f} rad", "joint stop")

    def _record_contacts(self, current: _Step, t: float, events, q: np.ndarray,
                         ground) -> None:
        """Contact events and slip distances of one period."""
        report = current.report
        for event in events:
            report.contact_events.append(ContactEventRecord(t + event.t, event.foot,
                                                            event.before, event.after))
        for foot in FEET:
            if foot not in ground:
                current.contact_x.pop(foot, None)
                continue
            contact = ground[foot]
            # A sticking foot is at its anchor (the plant holds it there).
            x = float(contact.anchor[0] if contact.mode == STICK
                      else self.robot.foot_position(q, foot)[0])
            start = current.contact_x.setdefault(foot, x)
            report.slip[foot] = max(report.slip[foot], abs(x - start))

    def _touchdown(self, current: _Step, impact: ImpactRecord) -> None:
        """The step's impact at the swing foot's landing, where the plant reports one (a
        rigid plant; a soft one has none). The physical impact is the complementarity one
        the plant applied; eq. (3)'s two-point map is what the paper assumes, and it is
        admissible when both feet were down and its impulses are ones the ground can
        give."""
        report, robot = current.report, self.plant.robot
        both_down = len(impact.feet) == len(FEET)
        all_stick = robot.contacts(FEET).impact(impact.q, impact.v_minus) if both_down else None
        report.energy_lost = (robot.energy(impact.q, impact.v_minus).kinetic
                              - robot.energy(impact.q, impact.v_plus).kinetic)
        report.impact = ImpactReport(
            model="complementarity",
            admissible=bool(all_stick is not None and all_stick.admissible),
            impulses={f: p.tolist() for f, p in impact.impulses.items()},
            modes=dict(impact.modes),
            all_stick_impulses=({f: p.tolist() for f, p in all_stick.impulses.items()}
                                if all_stick is not None else None))

    # ----------------------------------------------------------------- the walk
    def run(self, steps: int, q0: np.ndarray | None = None, v0: np.ndarray | None = None,
            progress: Callable[[int, int], None] | None = None,
            stop: Callable[[], bool] | None = None) -> WalkLog:
        """Walk ``steps`` steps from the SS start (canonical, default the gait's x_s0): the
        stance foot put at the origin at rest, the swing foot on the ground or above it.
        ``progress(done, steps)`` is called after each step; ``stop()`` before each sample
        (twice for the sample at which a rollout stops): once true, the walk ends there,
        its fall cause "stopped"."""
        q_e = np.array(self.gait.q0 if q0 is None else q0, dtype=float)
        v_e = np.array(self.gait.v0 if v0 is None else v0, dtype=float)
        # The SS start: the stance foot at the origin and at rest, the joints as given.
        q_e, v_e = self.robot.single_support(CANONICAL_STANCE).embed(q_e[2:], v_e[2:])
        log = WalkLog()
        log.section_states.append((q_e.copy(), v_e.copy()))
        self._walk(log, self._start(q_e, v_e, PHASE_SS), steps, progress, stop)
        return log

    def double_support_phase(self, q: np.ndarray, v: np.ndarray
                             ) -> tuple[np.ndarray, np.ndarray, StepReport, WalkLog]:
        """One DS phase alone from a relabelled post-impact state (canonical, stance foot at
        the origin, both feet down): the end state, its report and the samples. A fall in
        it raises its FallError."""
        log = WalkLog()
        self._walk(log, self._start(q, v, PHASE_DS), 1)
        if log.fell:
            raise FallError(log.fall_reason, log.fall_cause)
        report = log.steps[0]
        state = self.plant.state
        return state.q.copy(), state.v.copy(), report, log

    def _start(self, q: np.ndarray, v: np.ndarray, phase: int) -> Measurement:
        """The plant, the supervisor and the disturbance reset for a walk from (q, v) at t = 0
        in ``phase``; the plant's first measurement."""
        measurement = self.plant.reset(q, v)
        self.supervisor.reset(0.0, measurement, phase=phase)
        if self.disturbance is not None:
            self.disturbance.reset()
        return measurement

    def _walk(self, log: WalkLog, measurement: Measurement, steps: int,
              progress: Callable[[int, int], None] | None = None,
              stop: Callable[[], bool] | None = None) -> None:
        supervisor, settings = self.supervisor, self.settings
        period = settings.control_period
        t = 0.0
        # A step is reported by its SS stance leg; a walk that starts in DS, by the leg the
        # arriving one relieves.
        current = _Step(log, 0, supervisor.stance if supervisor.phase == PHASE_SS
                        else other_leg(supervisor.stance), t)
        roll = True  # False: a rollout stopped at this period's event, which runs by itself
        try:
            while True:
                if stop is not None and stop():
                    raise FallError("stopped by the user", "stopped")
                upcoming, step_index = supervisor.upcoming(measurement)
                push = None
                if upcoming == PHASE_SS and self.disturbance is not None:
                    # World (x, z) vectors: relabelling the legs leaves them as they are.
                    push, impulse = self.disturbance.at(
                        t, step_index, partial(supervisor.phase_of, measurement))
                    if impulse is not None:
                        measurement, events = self.plant.push(impulse)
                        self._record_contacts(current, t, events, measurement.q,
                                              self.plant.state.ground)
                    if push is not None or impulse is not None:
                        current.report.pushed = True
                if (roll and push is None and upcoming == PHASE_SS and self.rollout is not None
                        and supervisor.running_ss and self.rollout.applies(supervisor.stance)):
                    measurement, t, kept, roll = self._roll_out(current, log, measurement, t,
                                                                stop)
                    if kept:
                        continue
                roll = True  # after a period by itself, the next may be rolled out
                command = supervisor.control(t, measurement)
                sample = command.diagnostics
                if sample.started:
                    current.contact_x.clear()  # slips count from the phase's start
                    if sample.phase == PHASE_DS:
                        current.report.post_impact_error = supervisor.invariance(
                            measurement).error
                    else:  # a step's gait is chosen at the touchdown before its SS
                        current.report.gait_speed = sample.gait.speed
                if sample.phase == PHASE_SS:
                    self._check_state(current.report, t, measurement.q, measurement.v)
                q, v, ground = measurement.q, measurement.v, self.plant.state.ground
                try:
                    result = self.plant.advance(command, period, push)
                except ContactError as failure:
                    raise FallError(f"contact: {failure}", "contact failure") from None
                self._log(log, t, sample, q, v, command.u, command.thrust, result)
                self._record_sample(current, log, sample, command, result, ground)
                measurement = result.measurement
                self._record_contacts(current, t, result.events, measurement.q,
                                      self.plant.state.ground)
                if result.touchdown:
                    arriving = other_leg(sample.stance)
                    report = current.report
                    report.step_length = (float(self.robot.foot_position(measurement.q,
                                                                         arriving)[0])
                                          - supervisor.stance_x)
                    for impact in result.impacts:
                        if impact.landing == arriving:
                            self._touchdown(current, impact)
                t += result.duration
                report = current.report
                if sample.phase == PHASE_SS:
                    if result.touchdown:
                        report.ss_duration = t - report.t_start
                        vlip = log.vlip[current.vlip_first:]
                        if vlip:
                            report.erg_active_fraction = float(np.mean(
                                [record.sample.active for record in vlip]))
                    elif sample.phase_time + result.duration > (
                            settings.max_ss_factor * sample.gait.ss_duration):
                        raise FallError(f"no touchdown within {settings.max_ss_factor} x the"
                                        " nominal SS", "no touchdown")
                    continue
                self._check_state(report, t, measurement.q, measurement.v)
                if not sample.ends:
                    continue
                self._end_step(current, sample, measurement)
                end = supervisor.canonical(measurement)
                log.section_states.append((end.q, end.v.copy()))
                if progress is not None:
                    progress(report.index + 1, steps)
                if report.index + 1 == steps:
                    return
                current = _Step(log, report.index + 1, sample.stance, t)
        except FallError as fall:
            log.fell, log.fall_reason, log.fall_step = True, str(fall), current.report.index
            log.fall_cause = fall.cause
        except (np.linalg.LinAlgError, SolverError) as failure:
            # A controller that cannot compute (a singular decoupling matrix, a solver
            # error) ends the walk as a result too.
            log.fell, log.fall_step = True, current.report.index
            log.fall_reason = f"controller failure: {failure}"
            log.fall_cause = "controller failure"

    def _roll_out(self, current: _Step, log: WalkLog, measurement: Measurement, t: float,
                  stop: Callable[[], bool] | None) -> tuple[Measurement, float, int, bool]:
        """SS periods from ``measurement`` at ``t`` rolled out in one evaluation, and kept up
        to the first one in which anything happens: a state the per-period path would check
        closer (a fall, a joint's first rate over its limit in the step), a singular
        decoupling matrix, a stance force out of the cone, a landing, the SS too long, a
        push, a stop. That period is left to the per-period path. Returns the measurement
        and time after the periods kept, how many (0: none), and whether all were."""
        supervisor, plant, settings = self.supervisor, self.plant, self.settings
        stance, stance_x, period = supervisor.stance, supervisor.stance_x, settings.control_period
        ground = plant.state.ground
        anchor = ground[stance].anchor
        rolled = self.rollout(stance, stance_x, anchor, measurement.q, measurement.v)
        q = np.vstack([measurement.q, rolled.q[:-1]])  # each period's start
        v = np.vstack([measurement.v, rolled.v[:-1]])
        record = rolled.record
        s = record[:, ROLLOUT_COLUMNS["s"]].ravel()
        times = list(accumulate([period] * len(s), initial=t))  # as the loop adds them
        joints, report = self._joints, current.report
        rates = np.abs(v[:, joints.indices])
        angles = q[:, joints.indices]
        # A joint's rate over its limit is an event once a step (the first is recorded).
        unrecorded = [not any(event.joint == name for event in report.joint_rate_events)
                      for name in joints.names]
        longest = settings.max_ss_factor * supervisor.gait.ss_duration
        heights = rolled.heights
        events = (~np.isfinite(np.hstack([q, v])).all(axis=1)
                  | (q[:, self._hip_z] < settings.fall_hip_height)
                  | (np.abs(q[:, self._pitch]) > settings.fall_torso_pitch)
                  | ((angles < joints.low) | (angles > joints.high)).any(axis=1)
                  | ((rates > self.robot.params.limits.joint_velocity_limit)
                     & unrecorded).any(axis=1)
                  | (record[:, ROLLOUT_COLUMNS["decoupling_pivots"]].ravel() < SINGULAR_PIVOTS)
                  | ~plant.contact.inside_cone(rolled.forces).all(axis=1)
                  | (heights[:, -1] <= landing_level(heights[:, 0]))
                  | (supervisor.phase_time(np.array(times[:-1])) + period > longest))
        kept = int(np.argmax(events)) if events.any() else len(s)
        complete = kept == len(s)
        contact = tuple(foot in ground for foot in FEET)
        for k in range(1, kept):  # the first period's push and stop were asked already
            if stop is not None and stop():
                kept, complete = k, False
                break
            if self.disturbance is not None:
                phase = partial(supervisor.phase_of, Measurement(q[k], v[k], contact))
                push, impulse = self.disturbance.at(times[k], supervisor.step, phase)
                if push is not None or impulse is not None:
                    kept, complete = k, False
                    break
        if kept == 0:
            return measurement, t, 0, complete
        self._log_rolled_out(current, log, rolled, kept, q, v, times, s, anchor)
        report.max_joint_rate = max(report.max_joint_rate, float(rates[:kept].max()))
        plant.state = PlantState(rolled.q[kept - 1].copy(), rolled.v[kept - 1].copy(), ground)
        measurement = plant.measure(plant.state)
        self._record_contacts(current, times[kept - 1], [], measurement.q, ground)
        self.ss_controller.resume(rolled.controller_state[kept - 1])
        supervisor.ran_ss(float(s[kept - 1]))
        return measurement, times[kept], kept, complete

    def _log_rolled_out(self, current: _Step, log: WalkLog, rolled: RolledOut, kept: int,
                        q: np.ndarray, v: np.ndarray, times: list[float], s: np.ndarray,
                        anchor: np.ndarray) -> None:
        """``_log`` and ``_record_sample`` of the first ``kept`` rolled-out periods, the
        stance foot sticking at ``anchor``."""
        supervisor, report = self.supervisor, current.report
        stance = supervisor.stance
        record, forces = rolled.record[:kept], rolled.forces[:kept, 0]
        log.t.extend(times[:kept])
        log.phase.extend([PHASE_SS] * kept)
        log.step.extend([supervisor.step] * kept)
        log.stance.extend([stance] * kept)
        log.stance_foot_x.extend([supervisor.stance_x] * kept)
        log.q.extend(q[:kept])
        log.v.extend(v[:kept])
        log.u.extend(rolled.u[:kept])
        log.thrust.extend(rolled.thrust[:kept].tolist())
        place = FEET.index(stance)  # the other feet are in the air
        before, after = (NO_FORCE,) * place, (NO_FORCE,) * (len(FEET) - place - 1)
        log.forces.extend([(*before, force, *after) for force in forces])
        modes = tuple(MODE_CODES[STICK if foot == stance else AIR] for foot in FEET)
        log.modes.extend([modes] * kept)
        log.s.extend(s[:kept].tolist())
        samples = self.ss_controller.rolled_out_samples(record)
        log.vlip.extend(VlipRecord(time, sample, applied) for time, sample, applied in zip(
            times[:kept], samples, rolled.u_canonical[:kept], strict=True))
        columns = ROLLOUT_COLUMNS
        report.peak_torque = max(report.peak_torque, float(np.abs(rolled.u[:kept]).max()))
        report.peak_requested_torque = max(report.peak_requested_torque, float(
            np.abs(record[:, columns["u_requested"]]).max()))
        report.saturated_samples += int(record[:, columns["saturated"]].sum())
        report.peak_ss_thrust = max(report.peak_ss_thrust,
                                    float(np.abs(rolled.thrust[:kept]).max()))
        report.ss_min_normal_force = min(report.ss_min_normal_force, float(forces[:, 1].min()))
        report.ss_max_friction_ratio = max(report.ss_max_friction_ratio,
                                           *map(friction_ratio, forces.tolist()))
        # The swing foot's height in the world: above the stance foot, which is at its anchor.
        height = rolled.heights[:kept, 0] + anchor[1]
        report.max_swing_height = max(report.max_swing_height, float(height.max()))
        low, high = SWING_CLEARANCE_PHASES
        middle = (s[:kept] > low) & (s[:kept] < high)
        if middle.any():
            report.min_swing_height = min(report.min_swing_height, float(height[middle].min()))

    def _record_sample(self, current: _Step, log: WalkLog, sample: SupervisorSample,
                       command, result: PlantStep, ground) -> None:
        """The sample's part of its step's report."""
        report, u = current.report, command.u
        if SLIDE in result.modes.values():
            report.slid = True
        if sample.phase == PHASE_SS:
            output = sample.controller.output
            if sample.controller.vlip is not None:
                log.vlip.append(VlipRecord(log.t[-1], sample.controller.vlip, output.u))
            report.peak_torque = max(report.peak_torque, *map(abs, u.tolist()))
            report.peak_requested_torque = max(report.peak_requested_torque,
                                               *map(abs, output.u_requested.tolist()))
            report.saturated_samples += int(output.saturated)
            report.peak_ss_thrust = max(report.peak_ss_thrust, abs(command.thrust))
            if sample.stance in ground:
                force = result.forces[sample.stance].tolist()
                report.ss_min_normal_force = min(report.ss_min_normal_force, force[1])
                report.ss_max_friction_ratio = max(report.ss_max_friction_ratio,
                                                   friction_ratio(force))
            height = float(self.robot.foot_position(log.q[-1], other_leg(sample.stance))[1])
            report.max_swing_height = max(report.max_swing_height, height)
            low, high = SWING_CLEARANCE_PHASES
            if low < sample.s < high:
                report.min_swing_height = min(report.min_swing_height, height)
            return
        for foot in FEET:
            if foot in ground:
                current.ds_minimum[foot] = min(current.ds_minimum[foot],
                                               float(result.forces[foot][1]))
                current.ds_ratio[foot] = max(current.ds_ratio[foot],
                                             friction_ratio(result.forces[foot]))
        report.peak_torque = max(report.peak_torque, float(np.abs(u).max()))
        report.peak_thrust = max(report.peak_thrust, abs(command.thrust))
        step_us = sample.controller.step_us
        if not math.isnan(step_us):
            current.ds_step_us.append(step_us)
        report.mpc_fallbacks += sample.controller.fallback is not None

    def _end_step(self, current: _Step, sample: SupervisorSample,
                  measurement: Measurement) -> None:
        """The step's last numbers at the end of its DS: hybrid invariance."""
        report, times = current.report, current.ds_step_us
        report.mpc_step_us_median = float(np.median(times)) if times else math.nan
        report.mpc_step_us_max = float(np.max(times)) if times else math.nan
        report.ds_min_normal_force = dict(current.ds_minimum)
        report.ds_max_friction_ratio = dict(current.ds_ratio)
        report.speed = report.step_length / (report.ss_duration + sample.gait.ds_duration)
        invariance = self.supervisor.invariance(measurement)
        report.invariance_error = invariance.error
        report.invariance_y, report.invariance_dy = invariance.y, invariance.dy
        report.completed = True

