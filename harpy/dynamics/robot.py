"""The Harpy model: a Pinocchio model from the URDF with named coordinates, feet and thruster.

``harpy.load()`` returns a ``Robot``; its methods are the public API for dynamics queries.
Coordinates are the extended model q_e of the paper (section II-B), in Pinocchio's order::

    hip_x, hip_z     hip position in the world (m)
    torso_pitch      absolute torso angle q_T (rad)
    left_hip         left femur angle relative to the torso q_1L (rad)
    left_knee        left virtual-tibia angle relative to the femur q_2L (rad)
    right_hip        q_1R (rad)
    right_knee       q_2R (rad)

Every angle is a rotation about +y. Feet positions, Jacobians and contact forces are in
``LOCAL_WORLD_ALIGNED`` and keep the x (tangential) and z (normal) rows of the plane.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import pinocchio as pin
from pinocchio import distance as configuration_distance

from harpy.dynamics.contact import (
    IMPACT_MODELS,
    ConstrainedDynamics,
    ContactDynamics,
    ImpactResult,
    PointContacts,
)
from harpy.dynamics.coulomb import Friction
from harpy.dynamics.integration import rk4_step
from harpy.dynamics.kernel import Kernel, KernelSymbols, cache_folder, compiler, make_kernel
from harpy.dynamics.symbolic import inertia_parameters
from harpy.dynamics.urdf import packaged_urdf_path, parameters_from_urdf, urdf_text
from harpy.dynamics.validation import (
    FAST_PATH_MISSES,
    FLOAT64,
    SPEED_BOUND,
    scalar,
    vector,
    velocity,
)
from harpy.errors import InputError, ModelError, unknown_name
from harpy.params import Parameters

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
LOCAL = pin.ReferenceFrame.LOCAL

COORDINATE_NAMES = ("hip_x", "hip_z", "torso_pitch",
                    "left_hip", "left_knee", "right_hip", "right_knee")
ACTUATED_JOINT_NAMES = ("left_hip", "left_knee", "right_hip", "right_knee")
BASE_COORDINATES = ("hip_x", "hip_z", "torso_pitch")  # the unactuated ones
FEET = ("left", "right")
# Gaits are written with the stance leg "right" (the HZD literature's labelling); every
# impact relabels the legs with R_s^d, so one gait serves both legs.
CANONICAL_STANCE = "right"
CANONICAL_SWING = "left"
# A foot higher than this above the ground is not on it (m): contact calls refuse it.
GROUND_TOLERANCE = 1e-6
FOOT_FRAMES = {foot: f"{foot}_foot" for foot in FEET}
PAPER_SYMBOLS = {"hip_x": "p_H,x", "hip_z": "p_H,z", "torso_pitch": "q_T",
                 "left_hip": "q_1L", "left_knee": "q_2L",
                 "right_hip": "q_1R", "right_knee": "q_2R"}
THRUSTER_FRAME = "thruster"
TORSO_COM_FRAME = "torso_com"  # where pushes are applied
PLANE_ROWS = slice(0, 3, 2)  # x and z of a 3-D vector: the sagittal plane


def check_structure(model: pin.Model, source: str) -> None:
    """ModelError unless ``model`` has Harpy's joints, in order, and its named frames."""
    names = tuple(model.names[1:])
    if names != COORDINATE_NAMES or model.nq != len(COORDINATE_NAMES):
        raise ModelError(
            f"the URDF {source} has joints {list(names)}; Harpy needs exactly"
            f" {list(COORDINATE_NAMES)} (one degree of freedom each), as written by"
            " urdf/generate.py"
        )
    for frame in (*FOOT_FRAMES.values(), THRUSTER_FRAME, TORSO_COM_FRAME):
        if not model.existFrame(frame):
            raise ModelError(f"the URDF {source} has no frame {frame!r}; regenerate it"
                             " with urdf/generate.py")


@dataclass(frozen=True)
class Energy:
    """Kinetic and potential energy (J); potential is zero at z = 0."""

    kinetic: float
    potential: float

    @property
    def total(self) -> float:
        return self.kinetic + self.potential


@dataclass(frozen=True)
class DoubleSupportDerivatives:
    """Derivatives of the DS accelerations and forces, stacked: ``jacobian`` is
    d(a, forces)/d(q, v, u, thrust), (11, 19), rows a (7) then the forces
    ``[left tangential, left normal, right tangential, right normal]``, columns q (7, tangent
    space), v (7), u (4), thrust (1). The named blocks are views."""

    jacobian: np.ndarray

    @property
    def da_dq(self) -> np.ndarray:
        return self.jacobian[:7, :7]

    @property
    def da_dv(self) -> np.ndarray:
        return self.jacobian[:7, 7:14]

    @property
    def da_du(self) -> np.ndarray:
        return self.jacobian[:7, 14:18]

    @property
    def da_dthrust(self) -> np.ndarray:
        return self.jacobian[:7, 18]

    @property
    def dforces_dq(self) -> np.ndarray:
        return self.jacobian[7:, :7]

    @property
    def dforces_dv(self) -> np.ndarray:
        return self.jacobian[7:, 7:14]

    @property
    def dforces_du(self) -> np.ndarray:
        return self.jacobian[7:, 14:18]

    @property
    def dforces_dthrust(self) -> np.ndarray:
        return self.jacobian[7:, 18]


class Robot:
    """Harpy's dynamics: mass matrix, bias, feet, COM, energy, impact and double support."""

    def __init__(self, model: pin.Model, params: Parameters, source: str):
        self.model = model
        self.data = model.createData()
        self.params = params
        self.source = source
        self.coordinate_names = COORDINATE_NAMES
        self.actuated_joint_names = ACTUATED_JOINT_NAMES
        self.feet = FEET
        self.foot_frames = dict(FOOT_FRAMES)
        check_structure(model, source)
        self.nq = model.nq
        self._foot_ids = {foot: model.getFrameId(frame) for foot, frame in self.foot_frames.items()}
        self._thruster_id = model.getFrameId(THRUSTER_FRAME)
        self._torso_com_id = model.getFrameId(TORSO_COM_FRAME)
        self.actuated_indices = np.array([self.index(name) for name in ACTUATED_JOINT_NAMES])
        self._base_indices = np.array([self.index(name) for name in BASE_COORDINATES])
        self._B = np.eye(self.nq)[:, self.actuated_indices]
        self._B.flags.writeable = False
        self._zero_v = np.zeros(self.nq)
        swapped = [n.replace("left", "#").replace("right", "left").replace("#", "right")
                   for n in COORDINATE_NAMES]
        # R_s^d as an index array: q_physical = q[swap_permutation] (read-only).
        self.swap_permutation = np.array([self.index(n) for n in swapped])
        self.swap_permutation.flags.writeable = False
        # ... and on the torques: u_physical = u[input_swap_permutation] (read-only).
        self.input_swap_permutation = np.array([ACTUATED_JOINT_NAMES.index(COORDINATE_NAMES[i])
                                                for i in
                                                self.swap_permutation[self.actuated_indices]])
        self.input_swap_permutation.flags.writeable = False
        # A unit thrust as a force on the torso joint, in its local frame (for derivatives).
        thruster = model.frames[self._thruster_id]
        self._unit_thrust_forces = pin.StdVec_Force()
        for _ in range(model.njoints):
            self._unit_thrust_forces.append(pin.Force.Zero())
        self._unit_thrust_forces[thruster.parentJoint] = thruster.placement.act(
            pin.Force(np.array([0.0, 0.0, 1.0]), np.zeros(3)))
        self._weightless_model = pin.Model(model)
        self._weightless_model.gravity.linear = np.zeros(3)
        self._weightless_data = self._weightless_model.createData()
        self.friction = Friction(mu_s=params.limits.mu_s, mu_k=params.limits.mu_k)
        self._contacts: dict[tuple[str, ...], PointContacts] = {}
        self._symbolic = None
        self._kernels: dict[tuple, Kernel] = {}
        self._kinematics_text: str | None = None  # the model without its inertias, serialised
        # The bodies' dynamic parameters, the kernels' last input (read-only).
        self.inertia = inertia_parameters(model)
        self.inertia.flags.writeable = False
        self.double_support_contacts = self.contacts(FEET, params.double_support.damping)

    # ----------------------------------------------------------------- names and helpers
    def index(self, coordinate: str) -> int:
        """Position of a named coordinate in q (and v)."""
        try:
            return COORDINATE_NAMES.index(coordinate)
        except ValueError:
            raise unknown_name("coordinate", coordinate, COORDINATE_NAMES) from None

    def named(self, q: np.ndarray) -> dict[str, float]:
        """``{coordinate name: value}`` for a configuration or velocity."""
        q = vector(q, self.nq, "q")
        return dict(zip(COORDINATE_NAMES, q.tolist(), strict=True))

    def _foot_id(self, foot: str) -> int:
        try:
            return self._foot_ids[foot]
        except (KeyError, TypeError):  # TypeError: an unhashable name, such as a list
            raise unknown_name("foot", foot, FEET) from None

    def contacts(self, feet: str | tuple[str, ...], damping: float = 0.0) -> PointContacts:
        """The (cached) planar point contacts at ``feet`` (a foot or a tuple of distinct
        feet), with DS damping ``damping`` (1/s)."""
        feet = (feet,) if isinstance(feet, str) else tuple(feet)
        for foot in feet:
            self._foot_id(foot)
        key = (*feet, repr(damping))
        if key not in self._contacts:
            self._contacts[key] = PointContacts(
                self.model, [self.foot_frames[f] for f in feet], axes="xz", damping=damping,
                labels=feet, friction=self.friction)
        return self._contacts[key]

    def _state(self, q: object, v: object) -> tuple[np.ndarray, np.ndarray]:
        return vector(q, self.nq, "q"), velocity(v, self.nq)

    def _inputs(self, u: object, thrust: object) -> tuple[np.ndarray, float]:
        return vector(u, len(ACTUATED_JOINT_NAMES), "u"), scalar(thrust, "thrust")

    def _input_force(self, unit_thrust: np.ndarray, u: np.ndarray, thrust: float
                     ) -> np.ndarray:
        """B_e u + unit_thrust F_th, eq. (4), for checked inputs."""
        tau = unit_thrust * thrust
        tau[self.actuated_indices] += u
        return tau

    # ----------------------------------------------------------------- configurations
    def neutral(self, stance_width: float = 0.16, hip_height: float = 0.44) -> np.ndarray:
        """A standing configuration: torso upright, both feet on the ground (z = 0),
        ``stance_width`` apart (m), centred under the hip, knees bent forward."""
        return self.configuration_from_feet(
            hip=(0.0, hip_height), torso_pitch=0.0,
            feet={"left": (stance_width / 2, 0.0), "right": (-stance_width / 2, 0.0)})

    def configuration_from_feet(self, hip: tuple[float, float], torso_pitch: float,
                                feet: dict[str, tuple[float, float]]) -> np.ndarray:
        """The configuration with the hip at ``hip`` (x, z), the torso at ``torso_pitch``
        (rad) and each foot at ``feet[foot]`` (x, z), knees bent forward (inverse kinematics)."""
        from harpy.dynamics.kinematics import leg_inverse_kinematics

        q = np.zeros(self.nq)
        q[self.index("hip_x")], q[self.index("hip_z")] = hip
        q[self.index("torso_pitch")] = torso_pitch
        for foot, position in feet.items():
            self._foot_id(foot)
            offset = np.asarray(position, dtype=float) - np.asarray(hip, dtype=float)
            hip_angle, knee_angle = leg_inverse_kinematics(self.params.body, offset, torso_pitch)
            q[self.index(f"{foot}_hip")] = hip_angle
            q[self.index(f"{foot}_knee")] = knee_angle
        return q

    # ----------------------------------------------------------------- dynamics terms
    # The three cheapest calls take a fast path, so that the checks cost less than half the
    # Pinocchio call: a native float64 array whose distance to itself is 0, that is, with
    # no NaN or inf (validation.py says why each test). Every Harpy joint is one-DOF and
    # Euclidean (nq = nv, difference = subtraction), so the same test serves v. What the
    # fast path does not take goes through the full check, which names the problem.
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """D_e(q), (7, 7), symmetric positive definite (kg, kg m, kg m^2)."""
        try:
            if q.dtype is FLOAT64 and not configuration_distance(self.model, q, q):
                return pin.crba(self.model, self.data, q)  # pin 4 returns a fresh array
        except FAST_PATH_MISSES:
            pass
        return pin.crba(self.model, self.data, vector(q, self.nq, "q"))

    def bias(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """H_e(q, v) = Coriolis + gravity, (7,) generalized forces (N, N m)."""
        # The distance of v from 0 is |v|: NaN or inf fail the bound too, at the same cost.
        try:
            if (q.dtype is v.dtype is FLOAT64 and not configuration_distance(self.model, q, q)
                    and configuration_distance(self.model, self._zero_v, v) < SPEED_BOUND):
                return pin.nonLinearEffects(self.model, self.data, q, v)
        except FAST_PATH_MISSES:
            pass
        q, v = self._state(q, v)
        return pin.nonLinearEffects(self.model, self.data, q, v)

    def actuation_matrix(self) -> np.ndarray:
        """B_e, (7, 4): columns are the torques of ``actuated_joint_names`` (read-only)."""
        return self._B

    def thrust_map(self, q: np.ndarray) -> np.ndarray:
        """Generalized force (7,) of a unit thrust (1 N) along the torso axis, hip to head."""
        q = vector(q, self.nq, "q")
        # The thrust is fixed in the torso frame: its LOCAL z row is the force direction.
        return pin.computeFrameJacobian(self.model, self.data, q, self._thruster_id, LOCAL)[2]

    def torso_force_map(self, q: np.ndarray) -> np.ndarray:
        """(7, 2): generalized force of a world force (x, z) in N applied at the torso COM."""
        q = vector(q, self.nq, "q")
        return pin.computeFrameJacobian(self.model, self.data, q, self._torso_com_id,
                                        LWA)[PLANE_ROWS].T

    def generalized_force(self, q: np.ndarray, u: np.ndarray, thrust: float) -> np.ndarray:
        """B_e u + thrust_map(q) F_th: the generalized input force of eq. (4)."""
        u, thrust = self._inputs(u, thrust)
        return self._input_force(self.thrust_map(q), u, thrust)

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, u: np.ndarray,
                         thrust: float = 0.0) -> np.ndarray:
        """Accelerations of the free (flight) 7-DOF model, no contact."""
        q, v = self._state(q, v)
        tau = self.generalized_force(q, u, thrust)
        return pin.aba(self.model, self.data, q, v, tau)

    # ----------------------------------------------------------------- kinematics
    def foot_position(self, q: np.ndarray, foot: str) -> np.ndarray:
        """World (x, z) of a foot (m)."""
        frame_id = self._foot_id(foot)
        return self._foot_position(vector(q, self.nq, "q"), frame_id)

    def _foot_position(self, q: np.ndarray, frame_id: int) -> np.ndarray:
        """``foot_position`` unchecked, by frame id (inner loops)."""
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, frame_id).translation[PLANE_ROWS]

    def foot_jacobian(self, q: np.ndarray, foot: str) -> np.ndarray:
        """d(x, z)/dq of a foot, (2, 7), ``LOCAL_WORLD_ALIGNED``."""
        try:
            if q.dtype is FLOAT64 and not configuration_distance(self.model, q, q):
                return self._foot_jacobian(q, self._foot_ids[foot])
        except FAST_PATH_MISSES:
            pass
        frame_id, q = self._foot_id(foot), vector(q, self.nq, "q")
        return self._foot_jacobian(q, frame_id)

    def _foot_jacobian(self, q: np.ndarray, frame_id: int) -> np.ndarray:
        """``foot_jacobian`` unchecked, by frame id (inner loops)."""
        return pin.computeFrameJacobian(self.model, self.data, q, frame_id, LWA)[PLANE_ROWS]

    def foot_drift(self, q: np.ndarray, v: np.ndarray, foot: str) -> np.ndarray:
        """dJ/dt v of a foot (m/s^2): its classical acceleration when the joints do not
        accelerate. (The spatial acceleration is a different quantity.)"""
        frame_id = self._foot_id(foot)
        q, v = self._state(q, v)
        pin.forwardKinematics(self.model, self.data, q, v, self._zero_v)
        return pin.getFrameClassicalAcceleration(self.model, self.data, frame_id,
                                                 LWA).linear[PLANE_ROWS]

    def foot_velocity(self, q: np.ndarray, v: np.ndarray, foot: str) -> np.ndarray:
        """World (dx, dz) of a foot (m/s)."""
        return self.foot_jacobian(q, foot) @ vector(v, self.nq, "v")

    def com(self, q: np.ndarray) -> np.ndarray:
        """Centre of mass (x, z), m."""
        q = vector(q, self.nq, "q")
        return pin.centerOfMass(self.model, self.data, q, False)[PLANE_ROWS]

    def velocity_with_feet_at_rest(self, q: np.ndarray, base_velocity: np.ndarray
                                   ) -> np.ndarray:
        """v (7,) with the hip and torso rates ``base_velocity`` (hip_x, hip_z, torso_pitch;
        m/s, m/s, rad/s) and both feet at rest: the joint rates solve J v = 0."""
        q = vector(q, self.nq, "q")
        base_velocity = vector(base_velocity, len(BASE_COORDINATES), "base_velocity")
        jacobian = np.vstack([self.foot_jacobian(q, foot) for foot in FEET])
        v = np.zeros(self.nq)
        v[self._base_indices] = base_velocity
        v[self.actuated_indices] = np.linalg.solve(
            jacobian[:, self.actuated_indices], -jacobian[:, self._base_indices] @ base_velocity)
        return v

    def com_jacobian(self, q: np.ndarray) -> np.ndarray:
        """d(COM x, z)/dq, (2, 7)."""
        q = vector(q, self.nq, "q")
        return pin.jacobianCenterOfMass(self.model, self.data, q, False)[PLANE_ROWS]

    def com_drift(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """d(J_com)/dt v (m/s^2): the COM acceleration when the joints do not accelerate."""
        q, v = self._state(q, v)
        pin.centerOfMass(self.model, self.data, q, v, self._zero_v, False)
        return self.data.acom[0][PLANE_ROWS].copy()

    def foot_momentum(self, q: np.ndarray, v: np.ndarray, foot: str) -> float:
        """The angular momentum (kg m^2/s, about +y) of the whole robot about ``foot``'s
        point, positive for a forward rotation over it: in single support, the zero
        dynamics' momentum coordinate, which only gravity (and thrust, and pushes) change."""
        q, v = self._state(q, v)
        hip = self._base_indices
        momentum = self.mass_matrix(q) @ v
        arm = q[hip[:2]] - self.foot_position(q, foot)
        return float(momentum[hip[2]] + arm[1] * momentum[hip[0]] - arm[0] * momentum[hip[1]])

    def energy(self, q: np.ndarray, v: np.ndarray) -> Energy:
        """Kinetic and potential energy (J)."""
        q, v = self._state(q, v)
        kinetic = pin.computeKineticEnergy(self.model, self.data, q, v)
        potential = pin.computePotentialEnergy(self.model, self.data, q)
        return Energy(kinetic=float(kinetic), potential=float(potential))

    def total_mass(self) -> float:
        return float(pin.computeTotalMass(self.model))

    # ----------------------------------------------------------------- contact
    def _feet_on_ground(self, q: np.ndarray, feet: tuple[str, ...], call: str) -> None:
        for foot in feet:
            height = float(self.foot_position(q, foot)[1])
            if abs(height) > GROUND_TOLERANCE:
                raise InputError(
                    f"{call}: the {foot} foot is {height:+.6f} m from the ground, not on it;"
                    f" give a configuration with the feet {list(feet)} at z = 0 (for"
                    " example from robot.configuration_from_feet) or leave that foot out")

    def impact(self, q: np.ndarray, v: np.ndarray, feet: str | tuple[str, ...] = FEET,
               model: str = "all_stick") -> ImpactResult:
        """Inelastic impact of ``feet`` (on the ground), ``impulses[foot]`` = (tangential,
        normal) in N s.

        ``model="all_stick"``: eq. (3), every given foot stays where it is (the paper's
        two-point impact with both feet, the default); ``.admissible`` says whether the
        ground can give those impulses (normal >= 0, inside mu_s). ``"complementarity"``:
        each foot sticks, slides or separates (``.modes``), as a real ground decides.
        ``feet="right"`` is the one-point impact of the arriving foot only.
        """
        contacts = self.contacts(feet)
        q, v = self._state(q, v)
        self._feet_on_ground(q, contacts.labels, "impact")
        if model == "all_stick":
            return contacts.impact(q, v)
        if model == "complementarity":
            return contacts.complementarity_impact(q, v)
        raise unknown_name("impact model", model, IMPACT_MODELS)

    def contact_dynamics(self, q: np.ndarray, v: np.ndarray, u: np.ndarray, thrust: float,
                         feet: str | tuple[str, ...] = FEET) -> ContactDynamics:
        """Forward dynamics with ``feet`` (on the ground) unilateral Coulomb point contacts:
        ``.a`` (7,), ``.forces[foot]`` = (tangential, normal) in N and ``.modes[foot]`` in
        stick, slide, separate (mu_s, mu_k of ``params.limits``; a foot moving along the
        ground slides against its slip). With every foot sticking, this is eq. (6)
        without its damping."""
        contacts = self.contacts(feet)
        q, v = self._state(q, v)
        self._feet_on_ground(q, contacts.labels, "contact_dynamics")
        return contacts.complementarity_dynamics(q, v, self.generalized_force(q, u, thrust))

    def double_support(self, q: np.ndarray, v: np.ndarray, u: np.ndarray,
                       thrust: float) -> ConstrainedDynamics:
        """The DS DAE, eq. (6), with the damping of eq. (5): accelerations ``a`` (7,) and
        ``forces[foot]`` = (tangential, normal) in N, both feet held where they are;
        ``off_ground`` names a foot that is not on the ground (z = 0), whose force is then
        no ground's."""
        q, v = self._state(q, v)
        contacts = self.double_support_contacts
        result = contacts.dynamics(q, v, self.generalized_force(q, u, thrust))
        off_ground = tuple(foot for foot, position in contacts.positions(q).items()
                           if abs(position[1]) > GROUND_TOLERANCE)
        if off_ground:
            return ConstrainedDynamics(a=result.a, forces=result.forces, off_ground=off_ground)
        return result

    def double_support_derivatives(
        self, q: np.ndarray, v: np.ndarray, u: np.ndarray, thrust: float
    ) -> tuple[ConstrainedDynamics, DoubleSupportDerivatives]:
        """Eq. (6) and its analytical derivatives with respect to q, v, u and thrust."""
        q, v = self._state(q, v)
        u, thrust = self._inputs(u, thrust)
        unit_thrust, unit_thrust_dq = self._thrust_map_and_derivative(q)
        result, raw = self.double_support_contacts.dynamics_derivatives(
            q, v, self._input_force(unit_thrust, u, thrust))
        # Chain rule through tau = B u + thrust_map(q) F_th: d tau/d(q, u, thrust) =
        # [F_th d(thrust map)/dq, B, thrust map], one product with the tau columns.
        dtau = np.empty((7, 12))  # columns q (7), u (4), thrust (1), as the result's
        np.multiply(unit_thrust_dq, thrust, out=dtau[:, :7])
        dtau[:, 7:11] = self._B
        dtau[:, 11] = unit_thrust
        through_tau = raw.jacobian[:, 14:] @ dtau
        jacobian = np.empty((11, 19))
        np.add(raw.jacobian[:, :7], through_tau[:, :7], out=jacobian[:, :7])
        jacobian[:, 7:14] = raw.jacobian[:, 7:14]
        jacobian[:, 14:] = through_tau[:, 7:]
        return result, DoubleSupportDerivatives(jacobian=jacobian)

    def _thrust_map_and_derivative(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """thrust_map(q) and its derivative d/dq, (7, 7), from one call of Pinocchio's
        static-torque derivatives.

        The static torque is g(q) - sum J^T f_ext; on a copy of the model without gravity it
        is minus the thrust's generalized force, which the call leaves in ``data.tau``.
        """
        derivative = pin.computeStaticTorqueDerivatives(
            self._weightless_model, self._weightless_data, q, self._unit_thrust_forces)
        return -self._weightless_data.tau, -derivative

    def double_support_step(self, q: np.ndarray, v: np.ndarray, u: np.ndarray, thrust: float,
                            dt: float, anchors: dict[str, np.ndarray] | None = None
                            ) -> tuple[np.ndarray, np.ndarray]:
        """One DS step of ``dt`` seconds with inputs held: RK4 on eq. (6), then the state is
        projected back on the contact manifold (feet at ``anchors``, default where they are
        at the start; feet at rest) so that the feet stay on the ground to round-off."""
        from harpy.dynamics.kinematics import project_on_contacts

        q, v = self._state(q, v)
        dt = scalar(dt, "dt")
        if dt <= 0.0:
            raise InputError(f"dt = {dt} s must be positive")
        contacts = self.double_support_contacts
        if anchors is None:
            anchors = contacts.positions(q)
        u, thrust = self._inputs(u, thrust)

        def acceleration(qk: np.ndarray, vk: np.ndarray) -> np.ndarray:
            return contacts.dynamics(qk, vk, self.generalized_force(qk, u, thrust)).a

        q_next, v_next = rk4_step(q, v, dt, acceleration, partial(pin.integrate, self.model))
        return project_on_contacts(self.model, contacts, q_next, v_next, anchors)

    def double_support_step_kernel(self) -> Kernel:
        """``double_support_step`` as one CasADi evaluation (``harpy.dynamics.kernel``):
        ``(q, v, u, thrust, anchors, dt, inertia) -> (forces, q, v, delassus)``, with
        ``anchors`` (4,) the feet's (x, z) in m, left then right, ``inertia`` the bodies'
        (``Robot.inertia``), ``forces`` (4,) theirs at the start of the step (tangential
        and normal, N), (q, v) after it, and the Delassus matrix J M^-1 J^T (4, 4) at the
        start, whose conditioning says whether the forces mean anything.
        Eq. (6) is solved exactly where Pinocchio's solver stops at its accuracy (1e-12 on
        the constraints); the projection takes ``PROJECTION_STEPS`` Gauss-Newton steps."""
        damping = self.params.double_support.damping
        return self.kernel(("double_support_step", damping),
                           lambda: self._double_support_step_symbols(damping))

    def _double_support_step_symbols(self, damping: float) -> KernelSymbols:
        import casadi as ca

        from harpy.dynamics.kinematics import PROJECTION_STEPS
        from harpy.dynamics.symbolic import delassus, solve_kkt, solve_spd

        sym = self.symbolic()
        q, v = ca.SX.sym("q", self.nq), ca.SX.sym("v", self.nq)
        u, thrust = ca.SX.sym("u", len(ACTUATED_JOINT_NAMES)), ca.SX.sym("thrust")
        anchors, dt = ca.SX.sym("anchors", 2 * len(FEET)), ca.SX.sym("dt")
        B = ca.DM(self.actuation_matrix())

        def solution(q, v):
            return sym.double_support(q, v, B @ u + sym.thrust_map(q) * thrust, damping)

        start = solution(q, v)
        q_next, v_next = rk4_step(q, v, dt, lambda q, v: solution(q, v)[:self.nq],
                                  a0=start[:self.nq])
        # project_on_contacts: least-norm steps onto the anchors, then the impact map.
        for _ in range(PROJECTION_STEPS):
            J = sym.foot_rows(q_next)
            residual = ca.vertcat(*(sym.foot_position[foot](q_next) for foot in FEET)) - anchors
            q_next = q_next - J.T @ solve_spd(J @ J.T, residual)
        # The impact map: [M -J^T; J 0] [v+; impulses] = [M v; 0].
        M = sym.mass_matrix(q_next)
        v_next = solve_kkt(M, sym.foot_rows(q_next), M @ v_next, ca.SX.zeros(anchors.shape[0]))[0]
        return KernelSymbols([q, v, u, thrust, anchors, dt, sym.inertia],
                             [start[self.nq:], q_next, v_next,
                              delassus(sym.mass_matrix(q), sym.foot_rows(q))],
                             ["q", "v", "u", "thrust", "anchors", "dt", "inertia"],
                             ["forces", "q", "v", "delassus"])

    # ----------------------------------------------------------------- legs
    def swap_legs(self, x: np.ndarray) -> np.ndarray:
        """R_s^d of section II-C on q or v: exchanges the left and right leg coordinates."""
        x = vector(x, self.nq, "q or v")
        return x[self.swap_permutation]

    def swap_inputs(self, u: np.ndarray) -> np.ndarray:
        """R_s^d on the joint torques u (B_e column order): left and right exchanged."""
        u = vector(u, len(ACTUATED_JOINT_NAMES), "u")
        return u[self.input_swap_permutation]

    def relabeling_matrix(self) -> np.ndarray:
        """R_s^d as a (14, 14) permutation acting on the state [q; v]."""
        permutation = np.eye(self.nq)[self.swap_permutation]
        return np.kron(np.eye(2), permutation)

    def symbolic(self):
        """The CasADi transcription of this model with its inertias a symbol (``HarpySymbolic``
        of ``parametric``), built once: what the kernels are made of, their last input
        ``self.inertia``."""
        if self._symbolic is None:
            from harpy.dynamics.symbolic import HarpySymbolic

            self._symbolic = HarpySymbolic(self, parametric=True)
        return self._symbolic

    def kernel(self, key: tuple, symbols: Callable[[], KernelSymbols],
               cached: bool = True) -> Kernel:
        """The kernel of ``symbols()`` (``harpy.dynamics.kernel``), made once per ``key`` and
        shared by every simulator and controller of this robot. The symbols are those of
        ``symbolic()``, their last input the inertia parameters (a call passes
        ``self.inertia``, or another body's), so a kernel depends on the model's kinematics
        only: the key's first entry is the kernel's name; with the kinematics, the whole
        key is what the symbols depend on besides harpy's code, which names a compiled
        kernel in the disk cache, shared by every body (``cached``: False where that does
        not hold, e.g. a user's subclass builds the symbols)."""
        if key not in self._kernels:
            if self._kinematics_text is None:
                self._kinematics_text = _kinematics_text(self.model)
            content = f"{key!r} {self._kinematics_text}" if cached else None
            if content is None:
                self._kernels[key] = make_kernel(key[0], symbols)
            else:
                # One kernel a process for every robot of these kinematics (a campaign's
                # bodies), compiler and cache: made once, its buffers shared (calls are
                # sequential).
                shared = (content, tuple(compiler() or ()), cache_folder())
                if shared not in _PROCESS_KERNELS:
                    _PROCESS_KERNELS[shared] = make_kernel(key[0], symbols, content=content)
                self._kernels[key] = _PROCESS_KERNELS[shared]
        return self._kernels[key]

    def single_support(self, stance: str):
        """The SS model pinned at ``stance`` foot (5 DOF), derived from this 7-DOF model."""
        from harpy.dynamics.single_support import SingleSupportModel

        self._foot_id(stance)
        return SingleSupportModel(self, stance)

    # ----------------------------------------------------------------- summary
    def __repr__(self) -> str:
        body, limits, ds = self.params.body, self.params.limits, self.params.double_support
        frames = [f.name for f in self.model.frames if f.type == pin.FrameType.BODY]
        lines = [
            f"Harpy planar biped, {self.total_mass():.3f} kg, from {self.source}",
            f"  bodies: torso {body.m_T} kg (length {2 * body.l_T} m), hip {body.m_h} kg"
            f" (point), femur {body.femur_mass} kg x {body.l_1} m, virtual tibia"
            f" {body.tibia_mass} kg x {body.tibia_length} m",
            "  coordinates q (nq = nv = 7): "
            + ", ".join(f"{n} ({PAPER_SYMBOLS[n]})" for n in COORDINATE_NAMES),
            f"  actuated joints (B_e columns): {', '.join(ACTUATED_JOINT_NAMES)}",
            f"  feet: {', '.join(f'{k} -> {v}' for k, v in self.foot_frames.items())};"
            f" thruster frame: {THRUSTER_FRAME} (thrust along the torso axis)",
            f"  body frames: {', '.join(frames)}",
            f"  limits: |u| <= {limits.torque_limit} N m, thrust in [{limits.thrust_min},"
            f" {limits.thrust_max}] N, mu_s = {limits.mu_s}, mu_k = {limits.mu_k},"
            f" hip in [{limits.hip_min}, {limits.hip_max}] rad,"
            f" knee in [{limits.knee_min}, {limits.knee_max}] rad",
            f"  double support: {ds.duration * 1e3:g} ms, damping d = {ds.damping:g} 1/s",
        ]
        return "\n".join(lines)


_PROCESS_KERNELS: dict[tuple, Kernel] = {}


def _kinematics_text(model: pin.Model) -> str:
    """``model`` serialised with every inertia zero: what its kernels depend on."""
    kinematics = pin.Model(model)
    for i in range(kinematics.njoints):
        kinematics.inertias[i] = pin.Inertia.Zero()
    for i, frame in enumerate(kinematics.frames):  # a body's frame keeps its inertia too
        frame.inertia = pin.Inertia.Zero()
        kinematics.frames[i] = frame
    return kinematics.saveToString()


def robot_from_urdf_text(text: str, params: Parameters, source: str) -> Robot:
    """The Robot of a URDF ``text`` of urdf_text's form, whose body is ``params.body``."""
    try:
        model = pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as error:
        raise ModelError(f"could not build the model from the {source}: {error}") from None
    model.gravity.linear = np.array([0.0, 0.0, -params.body.gravity])
    return Robot(model, params, source)


def load(urdf: str | Path | None = None, params: Parameters | None = None) -> Robot:
    """Load Harpy.

    With no arguments: the packaged URDF (made from the default parameters). With
    ``params`` only: a URDF generated in memory from them. With ``urdf``: that file, which
    must be of the form ``harpy urdf`` writes (its joints, frames, uniform rods); the masses
    and lengths in ``robot.params.body`` are the file's, and ``params`` supplies the rest.

    Every call checks the size of its arrays and that they are finite, and raises an
    InputError naming the argument otherwise.
    """
    if urdf == "":
        raise ModelError("urdf is an empty path; pass the path of a URDF, or none for the"
                         " packaged model")
    if urdf is not None and not isinstance(urdf, str | Path):
        raise InputError(f"urdf must be the path of a URDF file (str or Path), got {urdf!r}")
    if params is not None and not isinstance(params, Parameters):
        raise InputError(f"params must be a harpy.Parameters, got {params!r}; build one with"
                         " Parameters.from_dict or Parameters.from_toml")
    params = params or Parameters()
    packaged = urdf is None and params == Parameters()
    if packaged:
        urdf = packaged_urdf_path()
    if urdf is None:
        return robot_from_urdf_text(urdf_text(params), params,
                                    "parameters (generated in memory)")
    path = Path(urdf)
    source = str(path)
    if path.is_dir():
        raise ModelError(f"URDF file {path} is a directory; pass the path of a URDF file")
    if not path.is_file():
        raise ModelError(f"URDF file {path} does not exist; pass the path of a URDF, or"
                         " no path for the packaged model")
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as error:
        raise ModelError(f"URDF file {path} is malformed: {error}") from None
    check_structure(model, source)
    if not packaged:  # the packaged file is urdf_text() of the defaults (test_model)
        params = parameters_from_urdf(path, model, params)
    model.gravity.linear = np.array([0.0, 0.0, -params.body.gravity])
    return Robot(model, params, source)
