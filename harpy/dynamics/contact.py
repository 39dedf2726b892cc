"""Point contacts of any ``pin.Model``: inelastic impact (eq. 3) and constrained dynamics (eq. 6).

Nothing here knows about Harpy. A ``PointContacts`` names the contact frames of a model and
the world axes along which each contact point is held still (all three for a 3-D robot such
as Bolt; x and z for the planar Harpy, whose Jacobian has an identically zero y row). All
Jacobians and forces are expressed in ``LOCAL_WORLD_ALIGNED``: the contact point's origin,
the world's axes, so a planar contact force reads (tangential x, normal z).

Sign convention (Pinocchio's): ``M a + h = tau + J^T lambda``, with ``lambda`` the force the
ground applies to the robot, so a supporting foot has a positive normal force.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from harpy.dynamics.coulomb import (
    STICK,
    ContactMode,
    Friction,
    solve_contacts,
    solve_modes,
)
from harpy.dynamics.ncp import contact_modes, solve_coulomb_ncp
from harpy.dynamics.validation import scalar, vector, velocity
from harpy.errors import InputError, unknown_name

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# The axis choices, as slices of a 3-vector (slices keep the hot paths free of fancy indexing).
AXES = {"x": slice(0, 1), "y": slice(1, 2), "z": slice(2, 3), "xy": slice(0, 2),
        "yz": slice(1, 3), "xz": slice(0, 3, 2), "xyz": slice(0, 3)}


# A contact point moving slower than this along the ground is at rest (m/s).
REST_SPEED = 1e-6
IMPACT_MODELS = ("all_stick", "complementarity")


@dataclass(frozen=True)
class ImpactResult:
    """Post-impact velocity and contact impulses (N s), one array per contact frame.

    ``modes[label]`` is what the contact does after the impact (stick, slide, separate);
    ``admissible`` says whether the all-stick answer of eq. (3) is one the ground can give
    (every normal impulse >= 0 and inside the static cone), None without a friction law.
    """

    v_plus: np.ndarray
    impulses: dict[str, np.ndarray]
    model: str = "all_stick"
    modes: dict[str, str] | None = None
    admissible: bool | None = None


def friction_cone(tangential, normal, mu):
    """The force-constraint rows of a planar contact, eq. (15): ``[lambda_N, lambda_T - mu
    lambda_N, -lambda_T - mu lambda_N]``. The force is in the cone with lambda_N >= lambda_min
    when the first row is >= lambda_min and the other two are <= 0 (``CONE_UPPER``). Takes
    numbers, numpy rows (to build a constraint matrix) or CasADi symbols."""
    return [normal, tangential - mu * normal, -tangential - mu * normal]


CONE_UPPER = (np.inf, 0.0, 0.0)  # the upper bounds of the friction_cone rows


@dataclass(frozen=True)
class ConstrainedDynamics:
    """Accelerations and contact forces (N), one array per contact frame, of eq. (6).
    ``off_ground`` names the held contacts that are not on the ground (z = 0) where the
    caller knows the ground (``Robot.double_support``): their forces are those of a foot
    held in the air, not ones a floor gives."""

    a: np.ndarray
    forces: dict[str, np.ndarray]
    off_ground: tuple[str, ...] = ()


@dataclass(frozen=True)
class ContactDynamics:
    """Accelerations, contact forces (N) and modes of unilateral Coulomb contacts."""

    a: np.ndarray
    forces: dict[str, np.ndarray]
    modes: dict[str, str]


@dataclass(frozen=True)
class ContactProblem:
    """The contact problem at one state, ``sigma = G lambda + b`` (coulomb.py), with what
    maps its forces back: ``a = a_free + Minv_JT lambda``. Rows: tangential, normal per
    contact, ``LOCAL_WORLD_ALIGNED``."""

    G: np.ndarray           # (2n, 2n) Delassus matrix J M^-1 J^T
    b: np.ndarray           # (2n,) contact response without contact force
    a_free: np.ndarray      # (nv,) accelerations without contact force (or v^- + M^-1 ...)
    Minv_JT: np.ndarray     # (nv, 2n)
    jacobian: np.ndarray    # (2n, nv)

    def response(self, forces: np.ndarray) -> np.ndarray:
        """Accelerations (or velocities) under contact forces (or impulses) ``forces``."""
        return self.a_free + self.Minv_JT @ forces


def is_admissible(impulses: np.ndarray, mu_s: float, per_contact: int = 2) -> bool:
    """Each contact's impulse in ``impulses`` (tangential rows, then the normal one, per
    contact) with normal >= 0 and inside the static cone: the ground can give it."""
    rows = impulses.reshape(-1, per_contact)
    tangential = np.linalg.norm(rows[:, :-1], axis=1)
    return bool(np.all(rows[:, -1] >= 0.0) and np.all(tangential <= mu_s * rows[:, -1]))


@dataclass(frozen=True)
class ConstrainedDynamicsDerivatives:
    """Partial derivatives of eq. (6), stacked: ``jacobian`` is d(a, forces)/d(q, v, tau),
    rows a (nv) then the forces (frame after frame, each with the contact's axes in order),
    columns q (nv, in the tangent space), v (nv), tau (nv). The named blocks are views."""

    jacobian: np.ndarray
    nv: int

    @property
    def da_dq(self) -> np.ndarray:
        return self.jacobian[:self.nv, :self.nv]

    @property
    def da_dv(self) -> np.ndarray:
        return self.jacobian[:self.nv, self.nv:2 * self.nv]

    @property
    def da_dtau(self) -> np.ndarray:
        return self.jacobian[:self.nv, 2 * self.nv:]

    @property
    def dforces_dq(self) -> np.ndarray:
        return self.jacobian[self.nv:, :self.nv]

    @property
    def dforces_dv(self) -> np.ndarray:
        return self.jacobian[self.nv:, self.nv:2 * self.nv]

    @property
    def dforces_dtau(self) -> np.ndarray:
        return self.jacobian[self.nv:, 2 * self.nv:]


class PointContacts:
    """Point contacts at named frames, each constrained along ``axes`` of the world.

    ``damping`` is the velocity-level (Baumgarte) coefficient d of eq. (5), in 1/s:
    ``J a + dJ v + d J v = 0``. Results are keyed by ``labels`` (default: the frame names).
    Each instance owns its ``pin.Data``.

    ``impact`` and ``dynamics`` hold every contact still (eq. 3 and 6). With a ``friction``
    law, ``complementarity_impact`` and ``complementarity_dynamics`` treat each contact as
    unilateral Coulomb (stick, slide or separate): by exact enumeration of the modes for
    planar contacts ("xz", coulomb.py), by Pinocchio's ADMM on 3-D cones ("xyz", ncp.py).
    """

    def __init__(self, model: pin.Model, frames: Sequence[str], axes: str = "xyz",
                 damping: float = 0.0, labels: Sequence[str] | None = None,
                 friction: Friction | None = None):
        valid = [f.name for f in model.frames]
        for name in frames:
            if not model.existFrame(name):
                raise unknown_name("frame", name, valid)
        if axes not in AXES:
            raise InputError(f"unknown contact axes {axes!r}; valid axes: {', '.join(AXES)}")
        labels = tuple(labels) if labels is not None else tuple(frames)
        if len(labels) != len(frames):
            raise InputError(f"{len(labels)} labels for {len(frames)} contact frames")
        if not frames:
            raise InputError("no contact points given: name at least one frame (or foot)")
        # A point held twice makes the KKT system of eq. (3) and (6) singular.
        for names, kind in ((frames, "frame"), (labels, "label")):
            repeated = sorted({n for n in names if list(names).count(n) > 1})
            if repeated:
                raise InputError(f"contact {kind}(s) {repeated} given more than once; each"
                                 " contact point is held once")
        damping = scalar(damping, "damping")
        if damping < 0.0:
            raise InputError(f"damping = {damping} 1/s is negative; use 0 or a positive value")
        self.model = model
        self.data = model.createData()
        self.friction = friction
        self.frames = tuple(frames)
        self.labels = labels
        self.axes = axes
        self.damping = damping
        self.frame_ids = [model.getFrameId(name) for name in frames]
        self._below = np.tril_indices(model.nv, -1)  # M^-1's strictly lower triangle
        self._rows = AXES[axes]
        self.size = len(frames) * len(axes)
        # Rows of a vector stacked 3 per contact that the chosen axes keep.
        self._stacked_rows = np.array([3 * k + r for k in range(len(frames))
                                       for r in range(3)[self._rows]])

        self.constraint_models = pin.StdVec_RigidConstraintModel()
        for frame_id in self.frame_ids:
            frame = model.frames[frame_id]
            constraint = pin.RigidConstraintModel(
                pin.ContactType.CONTACT_3D, model, frame.parentJoint, frame.placement, LWA)
            gains = constraint.m_baumgarte_parameters
            gains.Kp, gains.Kd = 0.0, self.damping
            constraint.setBaumgarteCorrectorParameters(gains)
            self.constraint_models.append(constraint)
        self.constraint_datas = pin.StdVec_RigidConstraintData()
        for constraint in self.constraint_models:
            self.constraint_datas.append(constraint.createData())
        pin.initConstraintDynamics(model, self.data, self.constraint_models,
                                   self.constraint_datas)
        # mu > 0 is required: the proximal solver also absorbs the zero rows of a planar
        # model's 3-D contacts. 1e-10 regularisation, solved to 1e-12 in a few iterations.
        self.settings = pin.ProximalSettings(1e-12, 1e-12, 1e-10, 50)

    def _split(self, stacked: np.ndarray) -> dict[str, np.ndarray]:
        """Per-contact views of ``stacked``, a vector stacked contact after contact (pass a
        fresh array: the views share its memory)."""
        per_frame = len(self.axes)
        return {label: stacked[per_frame * k:per_frame * (k + 1)]
                for k, label in enumerate(self.labels)}

    def _kept_rows(self, stacked: np.ndarray) -> np.ndarray:
        """The chosen axes' rows (a copy) of an array stacked 3 rows per contact."""
        return stacked[self._stacked_rows]

    def positions(self, q: np.ndarray) -> dict[str, np.ndarray]:
        """World position (m) of each contact point, along the contact's axes."""
        q = vector(q, self.model.nq, "q")
        pin.framesForwardKinematics(self.model, self.data, q)
        return {label: self.data.oMf[fid].translation[self._rows].copy()
                for label, fid in zip(self.labels, self.frame_ids, strict=True)}

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Stacked contact Jacobian J, (size, nv), ``LOCAL_WORLD_ALIGNED`` linear rows."""
        q = vector(q, self.model.nq, "q")
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        return np.vstack([pin.getFrameJacobian(self.model, self.data, fid, LWA)[self._rows]
                          for fid in self.frame_ids])

    def drift(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """dJ v, the contact points' classical acceleration at zero joint acceleration."""
        q = vector(q, self.model.nq, "q")
        v = velocity(v, self.model.nv)
        pin.forwardKinematics(self.model, self.data, q, v, np.zeros(self.model.nv))
        return np.hstack([
            pin.getFrameClassicalAcceleration(self.model, self.data, fid, LWA).linear[self._rows]
            for fid in self.frame_ids])

    def impact(self, q: np.ndarray, v: np.ndarray) -> ImpactResult:
        """Inelastic impact, eq. (3): ``[M -J^T; J 0] [v+; Lambda] = [M v-; 0]``, every
        contact held; ``admissible`` when a friction law is set."""
        jacobian = self.jacobian(q)
        v = velocity(v, self.model.nv)
        v_plus = pin.impulseDynamics(self.model, self.data, q, v, jacobian, 0.0, 0.0).copy()
        impulses = self.data.impulse_c.copy()
        admissible = (None if self.friction is None or self.axes not in ("xz", "xyz")
                      else is_admissible(impulses, self.friction.mu_s, len(self.axes)))
        return ImpactResult(v_plus=v_plus, impulses=self._split(impulses),
                            modes={label: STICK for label in self.labels},
                            admissible=admissible)

    # ----------------------------------------------------------------- unilateral contacts
    @property
    def _planar(self) -> bool:
        return self.axes == "xz"

    def _friction(self, planar_only: bool = False) -> Friction:
        axes = ("xz",) if planar_only else ("xz", "xyz")
        if self.friction is None or self.axes not in axes:
            raise InputError(
                "unilateral Coulomb contacts need a friction law and contact axes"
                f" {' or '.join(map(repr, axes))}: build PointContacts(..., axes="
                f"{axes[-1]!r}, friction=Friction(mu_s, mu_k)); these have axes"
                f" {self.axes!r} and friction {self.friction}")
        return self.friction

    def _solve(self, problem: ContactProblem, slips: tuple[int, ...]
               ) -> tuple[np.ndarray, tuple[str, ...]]:
        """Forces and modes: exact enumeration for planar contacts; Pinocchio's ADMM on the
        3-D cones otherwise, with mu_s for a contact at rest and mu_k for one that slides
        (Pinocchio's cone has one coefficient; a contact starting to slide in this solve
        meets mu_s)."""
        friction = self._friction()
        if self._planar:
            solution = solve_contacts(problem.G, problem.b, friction, slips)
            return solution.forces, tuple(m.mode for m in solution.modes)
        mu = [friction.mu_k if slip else friction.mu_s for slip in slips]
        forces = solve_coulomb_ncp(problem.G, problem.b, mu)
        return forces, contact_modes(forces, problem.G @ forces + problem.b)

    def contact_problem(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                        impulse: bool = False) -> ContactProblem:
        """``sigma = G lambda + b`` at (q, v) under generalized force ``tau``: contact
        accelerations (b = J a_free + dJ v + d J v) or, with ``impulse``, post-impact contact
        velocities for an impact at velocity v (b = J v, ``tau`` then an impulse in N s)."""
        model, data = self.model, self.data
        q = vector(q, model.nq, "q")
        v = vector(v, model.nv, "v")
        tau = vector(tau, model.nv, "tau")
        Minv = pin.computeMinverse(model, data, q)  # a new array, not data.Minv
        Minv[self._below] = Minv.T[self._below]  # Pinocchio fills the upper triangle
        jacobian = self.jacobian(q)
        Minv_JT = Minv @ jacobian.T
        if impulse:
            a_free = v + Minv @ tau
            b = jacobian @ a_free
        else:
            a_free = pin.aba(model, data, q, v, tau).copy()
            b = jacobian @ (a_free + self.damping * v) + self.drift(q, v)
        return ContactProblem(G=jacobian @ Minv_JT, b=b, a_free=a_free, Minv_JT=Minv_JT,
                              jacobian=jacobian)

    def slips(self, q: np.ndarray, v: np.ndarray) -> tuple[int, ...]:
        """Sign of each planar contact's tangential velocity (0 below ``REST_SPEED``); for
        3-D contacts, 1 for a contact sliding in any direction."""
        contact_velocity = (self.jacobian(q) @ velocity(v, self.model.nv)).reshape(
            len(self.labels), len(self.axes))
        if self._planar:
            return tuple(0 if abs(x) < REST_SPEED else int(np.sign(x))
                         for x in contact_velocity[:, 0])
        return tuple(int(np.linalg.norm(x[:-1]) >= REST_SPEED) for x in contact_velocity)

    def complementarity_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                                 slips: tuple[int, ...] | None = None) -> ContactDynamics:
        """Forward dynamics with each contact unilateral Coulomb: the mode (stick, slide,
        separate) of each contact found by exact enumeration. ``slips`` (default: from v)
        gives the sign of each contact's present slip."""
        self._friction()
        problem = self.contact_problem(q, v, tau)
        forces, modes = self._solve(problem, self.slips(q, v) if slips is None else slips)
        return ContactDynamics(a=problem.response(forces), forces=self._split(forces.copy()),
                               modes=dict(zip(self.labels, modes, strict=True)))

    def mode_acceleration(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                          modes: tuple[ContactMode, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Accelerations and forces (2n,) with each contact held in the given mode (the
        integrator's dynamics between two mode decisions)."""
        problem = self.contact_problem(q, v, tau)
        forces = solve_modes(problem.G, problem.b, modes, self._friction(planar_only=True))
        return problem.response(forces), forces

    def complementarity_impact(self, q: np.ndarray, v: np.ndarray,
                               impulse: np.ndarray | None = None) -> ImpactResult:
        """Inelastic impact with unilateral Coulomb contacts: each contact sticks, slides or
        separates, whichever the impulses allow. ``impulse`` is an optional external
        generalized impulse (N s) applied at the same instant (a push). When eq. (3)'s
        answer is admissible it is the solution, and this returns Pinocchio's."""
        friction = self._friction()
        v = velocity(v, self.model.nv)
        if impulse is None:
            held = self.impact(q, v)
            # Pinocchio's KKT solve is exact unless contacts repeat rows (a rigid body on two
            # points), where it returns a regularised answer that leaves them moving.
            at_rest = np.abs(self.jacobian(q) @ held.v_plus).max() <= 1e-9 * (
                1.0 + np.abs(v).max())
            if held.admissible and at_rest:
                return ImpactResult(v_plus=held.v_plus, impulses=held.impulses,
                                    model="complementarity", modes=held.modes,
                                    admissible=True)
            impulse = np.zeros(self.model.nv)
        problem = self.contact_problem(q, v, impulse, impulse=True)
        forces, modes = self._solve(problem, tuple(0 for _ in self.labels))
        all_stick = np.linalg.lstsq(problem.G, -problem.b, rcond=1e-12)[0]
        return ImpactResult(
            v_plus=problem.response(forces), impulses=self._split(forces.copy()),
            model="complementarity", modes=dict(zip(self.labels, modes, strict=True)),
            admissible=is_admissible(all_stick, friction.mu_s, len(self.axes)))

    def dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> ConstrainedDynamics:
        """Constrained forward dynamics, eq. (6), with the damping of eq. (5)."""
        q = vector(q, self.model.nq, "q")
        v = velocity(v, self.model.nv)
        tau = vector(tau, self.model.nv, "tau")
        a = pin.constraintDynamics(self.model, self.data, q, v, tau, self.constraint_models,
                                   self.constraint_datas, self.settings)
        return ConstrainedDynamics(a=a, forces=self._split(self._kept_rows(self.data.lambda_c)))

    def dynamics_derivatives(self, q: np.ndarray, v: np.ndarray,
                             tau: np.ndarray) -> tuple[ConstrainedDynamics,
                                                       ConstrainedDynamicsDerivatives]:
        """Eq. (6) and its analytical derivatives (Pinocchio's constraint-dynamics derivatives)."""
        result = self.dynamics(q, v, tau)
        da_dq, da_dv, da_dtau, dl_dq, dl_dv, dl_dtau = pin.computeConstraintDynamicsDerivatives(
            self.model, self.data, self.constraint_models, self.constraint_datas, self.settings)
        # The outputs alias Data's memory, which the next call overwrites: stack them into a
        # fresh array (the force rows keep the contact axes only).
        nv = self.model.nv
        jacobian = np.empty((nv + self.size, 3 * nv))
        np.concatenate((da_dq, da_dv, da_dtau), axis=1, out=jacobian[:nv])
        jacobian[nv:] = np.concatenate((dl_dq, dl_dv, dl_dtau), axis=1)[self._stacked_rows]
        return result, ConstrainedDynamicsDerivatives(jacobian=jacobian, nv=nv)
