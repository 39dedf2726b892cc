"""MuJoCo as Harpy's plant: the ``Plant`` protocol of ``harpy.sim.plant`` on a second
physics engine, whose contact is soft (``pip install 'harpy[mujoco]'``).

The MuJoCo model is built from the robot's ``pin.Model`` (its joint placements, axes,
inertias and frames), so that a perturbed body (a campaign sample's) is MuJoCo's body too:

- the planar base: the torso body with slide x, slide z and a hinge about y, in harpy's
  coordinate order, so that MuJoCo's qpos and qvel are harpy's q and v;
- a body per leg joint, its range a joint limit, a torque motor on it (ctrlrange the
  torque limit), and the thrust a site actuator along the torso axis at the thruster frame;
- each foot a small sphere centred on harpy's foot frame, the floor a plane one radius
  below z = 0, so that the sphere touches the floor where harpy's foot would; friction
  ``mu_s`` (MuJoCo has one coefficient), solref and solimp from ``params.mujoco``.

A period is ``timestep``-long MuJoCo steps with the command held, each as ``mj_step`` does
it (the forward dynamics, then the integrator) with the feet read in between: their forces,
modes (air, stick or slide by the contact and its slip speed) and switches (a normal force
above ``switch_force``). The period ends early at the step where the armed foot's switch
closes. A soft contact has no impulse: ``PlantStep.impacts`` stays empty.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
import pinocchio as pin

from harpy.control.interface import Command, Measurement
from harpy.dynamics.contact_model import (
    AIR,
    NO_FORCE,
    ContactEvent,
    FootContact,
    initial_ground,
)
from harpy.dynamics.coulomb import SLIDE, STICK
from harpy.dynamics.robot import (
    ACTUATED_JOINT_NAMES,
    BASE_COORDINATES,
    COORDINATE_NAMES,
    FEET,
    FOOT_FRAMES,
    THRUSTER_FRAME,
    TORSO_COM_FRAME,
    Robot,
)
from harpy.errors import InputError, ModelError
from harpy.params import MujocoSettings
from harpy.sim.plant import PlantState, PlantStep

FLOOR = "floor"
THRUSTER = "thruster"
TORSO_COM = "torso_com"
INTEGRATORS = {"Euler": mujoco.mjtIntegrator.mjINT_EULER,
               "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
               "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
               "RK4": mujoco.mjtIntegrator.mjINT_RK4}
SOLVERS = {"PGS": mujoco.mjtSolver.mjSOL_PGS, "CG": mujoco.mjtSolver.mjSOL_CG,
           "Newton": mujoco.mjtSolver.mjSOL_NEWTON}
CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL,
         "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}
# Pinocchio's one-DOF joint models as MuJoCo joints: (type, axis).
_JOINTS = {f"{kind}{axis}": (mujoco_type, tuple(np.eye(3)[k]))
           for kind, mujoco_type in (("P", mujoco.mjtJoint.mjJNT_SLIDE),
                                     ("R", mujoco.mjtJoint.mjJNT_HINGE))
           for k, axis in enumerate("XYZ")}
PITCH_AXIS = 1  # y, the axis of every hinge of the plane


def _joint(model: pin.Model, joint: int) -> tuple[mujoco.mjtJoint, tuple[float, ...]]:
    """The MuJoCo type and axis of a one-DOF Pinocchio joint."""
    kind = model.joints[joint].shortname().removeprefix("JointModel")
    if kind not in _JOINTS:
        raise ModelError(f"joint {model.names[joint]!r} is a {kind} joint; the MuJoCo plant"
                         " builds prismatic and revolute joints about x, y or z")
    return _JOINTS[kind]


def _set_inertia(body, inertia: pin.Inertia) -> None:
    """The body's mass, its centre and its moment about the pitch axis. The moments about
    the other axes do not enter a planar model's dynamics (every angular velocity is along
    y), and a rod's (I, I, 0) about its centre is at the edge of what MuJoCo accepts (it
    asks A + B >= C of the principal moments, which round-off breaks): MuJoCo gets the
    pitch moment about every axis."""
    body.mass = inertia.mass
    body.ipos = inertia.lever
    body.inertia = [inertia.inertia[PITCH_AXIS, PITCH_AXIS]] * 3
    body.explicitinertial = True


def build_model(robot: Robot) -> mujoco.MjModel:
    """The MuJoCo model of ``robot`` (its ``pin.Model`` and ``params``)."""
    model, params = robot.model, robot.params
    settings, limits = params.mujoco, params.limits
    spec = mujoco.MjSpec()
    spec.modelname = "harpy"
    spec.compiler.degree = False  # angles in radians, as harpy gives them
    option = spec.option
    option.timestep = settings.timestep
    option.gravity = [0.0, 0.0, -params.body.gravity]
    option.integrator = INTEGRATORS[settings.integrator]
    option.solver = SOLVERS[settings.solver]
    option.cone = CONES[settings.cone]
    option.impratio = settings.impratio
    radius = settings.foot_radius
    spec.worldbody.add_geom(name=FLOOR, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1],
                            pos=[0.0, 0.0, -radius], contype=0, conaffinity=0)

    # The base joints carry massless sliders in Pinocchio: MuJoCo puts all three on the
    # torso's body, at its origin, in the same order.
    bodies = {}
    base = spec.worldbody.add_body(name="torso")
    for name in BASE_COORDINATES:
        joint = model.getJointId(name)
        if not model.jointPlacements[joint].isIdentity() or (
                model.inertias[joint].mass > 0.0 and name != BASE_COORDINATES[-1]):
            raise ModelError(f"base joint {name!r} is not at the origin of a massless slider,"
                             " as urdf/generate.py writes it; the MuJoCo plant needs that")
        kind, axis = _joint(model, joint)
        base.add_joint(name=name, type=kind, axis=axis)
        bodies[joint] = base
    _set_inertia(base, model.inertias[model.getJointId(BASE_COORDINATES[-1])])
    for name in ACTUATED_JOINT_NAMES:
        joint = model.getJointId(name)
        placement = model.jointPlacements[joint]
        kind, axis = _joint(model, joint)
        body = bodies[model.parents[joint]].add_body(
            name=name, pos=placement.translation,
            quat=pin.Quaternion(placement.rotation).coeffs()[[3, 0, 1, 2]])  # w first
        index = model.idx_qs[joint]
        body.add_joint(name=name, type=kind, axis=axis,
                       limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                       range=[model.lowerPositionLimit[index], model.upperPositionLimit[index]])
        _set_inertia(body, model.inertias[joint])
        bodies[joint] = body
        motor = spec.add_actuator(name=name, target=name,
                                  trntype=mujoco.mjtTrn.mjTRN_JOINT)
        motor.set_to_motor()
        motor.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        motor.ctrlrange = [-limits.torque_limit, limits.torque_limit]

    def site(name: str, frame: str):
        placement = model.frames[model.getFrameId(frame)]
        return bodies[placement.parentJoint].add_site(name=name,
                                                      pos=placement.placement.translation)

    for foot, frame in FOOT_FRAMES.items():
        sphere = site(foot, frame)
        bodies[model.frames[model.getFrameId(frame)].parentJoint].add_geom(
            name=foot, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0],
            pos=sphere.pos, contype=0, conaffinity=0)
        spec.add_pair(
            name=foot, geomname1=FLOOR, geomname2=foot, condim=3,
            friction=[limits.mu_s, limits.mu_s, 0.0, 0.0, 0.0],
            solref=[settings.contact_time_constant, settings.contact_damping_ratio],
            solimp=[settings.impedance_min, settings.impedance_max, settings.impedance_width,
                    settings.impedance_midpoint, settings.impedance_power])
    site(TORSO_COM, TORSO_COM_FRAME)
    site(THRUSTER, THRUSTER_FRAME)
    thrust = spec.add_actuator(name=THRUSTER, target=THRUSTER,
                               trntype=mujoco.mjtTrn.mjTRN_SITE,
                               gear=[0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # along the torso axis
    thrust.set_to_motor()
    thrust.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    thrust.ctrlrange = [limits.thrust_min, limits.thrust_max]
    return spec.compile()


class FootReading(NamedTuple):
    """What MuJoCo says of a foot at one instant."""

    force: np.ndarray  # N, (tangential, normal) on the foot, NO_FORCE in the air
    mode: str          # AIR, STICK or SLIDE
    direction: int     # of a slide: the sign of the slip
    switch: bool       # its contact switch is closed


class MujocoPlant:
    """Harpy on MuJoCo (``Plant``): the true body ``robot`` with its floor (mu_s) and the
    engine settings of ``robot.params.mujoco``."""

    def __init__(self, robot: Robot):
        self.robot = robot
        self.settings: MujocoSettings = robot.params.mujoco
        self.model = build_model(robot)
        self.data = mujoco.MjData(self.model)
        model = self.model
        self._qpos = np.array([model.joint(name).qposadr[0] for name in COORDINATE_NAMES])
        self._dof = np.array([model.joint(name).dofadr[0] for name in COORDINATE_NAMES])
        self._motors = np.array([model.actuator(name).id for name in ACTUATED_JOINT_NAMES])
        self._thruster = model.actuator(THRUSTER).id
        self._foot_geom_ids = {foot: model.geom(foot).id for foot in FEET}
        self._foot_geoms = {geom: foot for foot, geom in self._foot_geom_ids.items()}
        self._foot_sites = {foot: model.site(foot).id for foot in FEET}
        self._torso_com = model.site(TORSO_COM).id
        self._torso = model.site(TORSO_COM).bodyid[0]
        self._integrate = {"Euler": mujoco.mj_Euler, "implicit": mujoco.mj_implicit,
                           "implicitfast": mujoco.mj_implicit,
                           "RK4": lambda m, d: mujoco.mj_RungeKutta(m, d, 4)}[
                               self.settings.integrator]
        self._wrench = np.zeros(6)
        self._velocity = np.zeros(6)  # of a geom: angular, then linear (world)
        self._in_the_air = {foot: FootReading(NO_FORCE, AIR, 0, False) for foot in FEET}
        self._no_torque = np.zeros(3)
        self.state: PlantState | None = None
        self._feet: dict[str, FootReading] = {}

    # ----------------------------------------------------------------- Plant
    def reset(self, q: np.ndarray, v: np.ndarray) -> Measurement:
        q, v = np.array(q, dtype=float), np.array(v, dtype=float)
        initial_ground(self.robot, q)  # the rigid plant's rule: no foot below the ground
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qpos] = q
        self.data.qvel[self._dof] = v
        self._forward(None)
        return self._observe()

    def advance(self, command: Command, duration: float,
                push: np.ndarray | None = None) -> PlantStep:
        """``duration`` in MuJoCo steps with the command and the push force held, the feet
        read at every step; the period ends at the step where the armed foot's switch
        closes (``touchdown``)."""
        steps = duration / self.settings.timestep
        if not (steps >= 1.0 and math.isclose(steps, round(steps), rel_tol=1e-9)):
            raise InputError(f"a period of {duration:g} s is not a whole number of MuJoCo steps"
                             f" of {self.settings.timestep:g} s (mujoco.timestep)")
        steps = round(steps)
        self.data.ctrl[self._motors] = command.u
        self.data.ctrl[self._thruster] = command.thrust
        result = PlantStep(measurement=None, state=None, forces={}, duration=0.0)
        for k in range(steps + 1):
            previous = self._feet
            self._forward(push)
            t = result.duration = k * self.settings.timestep
            if k == 0:  # the sample's: at its start, with its command
                result.forces = {foot: reading.force for foot, reading in self._feet.items()}
                result.modes = {foot: reading.mode for foot, reading in self._feet.items()
                                if reading.mode != AIR}
            result.events += self._mode_changes(t, previous)
            arm = command.arm
            if k > 0 and arm is not None and self._feet[arm].switch and not previous[arm].switch:
                result.touchdown = True
                break
            if k < steps:
                self._integrate(self.model, self.data)
        result.measurement = self._observe()
        result.state = self.state
        return result

    def push(self, impulse: np.ndarray) -> tuple[Measurement, list[ContactEvent]]:
        """An impulse (x, z; N s) on the torso COM, now: the velocity changes by M^-1 J^T p,
        the free body's answer, and the feet's soft contacts take up what it gives them
        over their time constant, as they take up a landing."""
        model, data = self.model, self.data
        previous = self._feet
        mujoco.mj_fwdPosition(model, data)
        generalized = self._torso_force(impulse).reshape(1, model.nv)
        change = np.zeros_like(generalized)
        mujoco.mj_solveM(model, data, change, generalized)
        data.qvel += change[0]
        self._forward(None)
        return self._observe(), self._mode_changes(0.0, previous)

    # ----------------------------------------------------------------- MuJoCo
    def _torso_force(self, force: np.ndarray) -> np.ndarray:
        """The generalized force (or impulse) of a world (x, z) force at the torso COM."""
        data = self.data
        generalized = np.zeros(self.model.nv)
        world = np.array([force[0], 0.0, force[1]])
        mujoco.mj_applyFT(self.model, data, world, self._no_torque,
                          data.site_xpos[self._torso_com], self._torso, generalized)
        return generalized

    def _forward(self, push: np.ndarray | None) -> None:
        """MuJoCo's forward dynamics at the current state with the held command and the
        ``push`` force (the part of ``mj_step`` before the integrator), then the feet."""
        model, data = self.model, self.data
        mujoco.mj_fwdPosition(model, data)
        data.qfrc_applied[:] = 0.0 if push is None else self._torso_force(push)
        mujoco.mj_forwardSkip(model, data, mujoco.mjtStage.mjSTAGE_POS, 0)
        self._feet = self._read_feet()

    def _read_feet(self) -> dict[str, FootReading]:
        """Each foot's force, mode and switch from MuJoCo's contacts: the foot is its
        pair's second geom, and the force (in the contact frame, the normal from the floor
        into the foot first) is the floor's on it."""
        readings = dict(self._in_the_air)
        count = self.data.ncon
        if count == 0:
            return readings
        model, data, settings = self.model, self.data, self.settings
        contacts = data.contact
        # Python floats: a few numbers are cheaper one by one than as small arrays.
        geoms, frames = contacts.geom2.tolist(), contacts.frame.tolist()
        points, centres = contacts.pos.tolist(), data.geom_xpos.tolist()
        wrench, velocity = self._wrench, self._velocity
        for i in range(count):
            geom = geoms[i]
            mujoco.mj_contactForce(model, data, i, wrench)
            frame, (f_n, f_1, f_2) = frames[i], wrench[:3].tolist()
            # The contact frame's rows are the normal and two tangents, in world axes.
            normal = f_n * frame[2] + f_1 * frame[5] + f_2 * frame[8]
            if normal <= 0.0:
                continue
            tangential = f_n * frame[0] + f_1 * frame[3] + f_2 * frame[6]
            # The slip: the velocity of the foot's point at the contact, its sphere's plus
            # its spin (angular, then linear, in world axes).
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_GEOM, geom, velocity, 0)
            spin_y, spin_z, speed_x = velocity[1], velocity[2], velocity[3]
            point, centre = points[i], centres[geom]
            slip = speed_x + spin_y * (point[2] - centre[2]) - spin_z * (point[1] - centre[1])
            sliding = abs(slip) > settings.stick_speed
            readings[self._foot_geoms[geom]] = FootReading(
                np.array([tangential, normal]), SLIDE if sliding else STICK,
                (1 if slip > 0.0 else -1) if sliding else 0, normal > settings.switch_force)
        return readings

    def _mode_changes(self, t: float, previous: dict[str, FootReading]
                      ) -> list[ContactEvent]:
        return [ContactEvent(t, foot, previous[foot].mode, reading.mode)
                for foot, reading in self._feet.items() if reading.mode != previous[foot].mode]

    def _observe(self) -> Measurement:
        """The sensors: the state in harpy's coordinates and each foot's switch; the true
        state (``self.state``) beside them."""
        data = self.data
        q, v = data.qpos[self._qpos].copy(), data.qvel[self._dof].copy()
        ground = {}
        for foot, reading in self._feet.items():
            if reading.mode != AIR:
                anchor = data.site_xpos[self._foot_sites[foot]][[0, 2]].copy()
                ground[foot] = FootContact(reading.mode, anchor, reading.direction)
        self.state = PlantState(q, v, ground)
        return Measurement(q=q.copy(), v=v.copy(),
                           contact=tuple(self._feet[foot].switch for foot in FEET))


__all__ = ["FootReading", "MujocoPlant", "build_model"]
