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

from harpy.dynamics.validation import vector
from harpy.errors import InputError, unknown_name

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# The axis choices, as slices of a 3-vector (slices keep the hot paths free of fancy indexing).
AXES = {"x": slice(0, 1), "y": slice(1, 2), "z": slice(2, 3), "xy": slice(0, 2),
        "yz": slice(1, 3), "xz": slice(0, 3, 2), "xyz": slice(0, 3)}


@dataclass(frozen=True)
class ImpactResult:
    """Post-impact velocity and contact impulses (N s), one array per contact frame."""

    v_plus: np.ndarray
    impulses: dict[str, np.ndarray]


def friction_cone(tangential, normal, mu):
    """The force-constraint rows of a planar contact, eq. (15): ``[lambda_N, lambda_T - mu
    lambda_N, -lambda_T - mu lambda_N]``. The force is in the cone with lambda_N >= lambda_min
    when the first row is >= lambda_min and the other two are <= 0 (``CONE_UPPER``). Takes
    numbers, numpy rows (to build a constraint matrix) or CasADi symbols."""
    return [normal, tangential - mu * normal, -tangential - mu * normal]


CONE_UPPER = (np.inf, 0.0, 0.0)  # the upper bounds of the friction_cone rows


@dataclass(frozen=True)
class ConstrainedDynamics:
    """Accelerations and contact forces (N), one array per contact frame, of eq. (6)."""

    a: np.ndarray
    forces: dict[str, np.ndarray]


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
    """

    def __init__(self, model: pin.Model, frames: Sequence[str], axes: str = "xyz",
                 damping: float = 0.0, labels: Sequence[str] | None = None):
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
        if damping < 0.0:
            raise InputError(f"damping = {damping} 1/s is negative; use 0 or a positive value")
        self.model = model
        self.data = model.createData()
        self.frames = tuple(frames)
        self.labels = labels
        self.axes = axes
        self.damping = float(damping)
        self.frame_ids = [model.getFrameId(name) for name in frames]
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
        v = vector(v, self.model.nv, "v")
        pin.forwardKinematics(self.model, self.data, q, v, np.zeros(self.model.nv))
        return np.hstack([
            pin.getFrameClassicalAcceleration(self.model, self.data, fid, LWA).linear[self._rows]
            for fid in self.frame_ids])

    def impact(self, q: np.ndarray, v: np.ndarray) -> ImpactResult:
        """Inelastic impact, eq. (3): ``[M -J^T; J 0] [v+; Lambda] = [M v-; 0]``."""
        jacobian = self.jacobian(q)
        v = vector(v, self.model.nv, "v")
        v_plus = pin.impulseDynamics(self.model, self.data, q, v, jacobian, 0.0, 0.0).copy()
        return ImpactResult(v_plus=v_plus, impulses=self._split(self.data.impulse_c.copy()))

    def dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> ConstrainedDynamics:
        """Constrained forward dynamics, eq. (6), with the damping of eq. (5)."""
        q = vector(q, self.model.nq, "q")
        v = vector(v, self.model.nv, "v")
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
