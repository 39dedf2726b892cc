"""CasADi transcription of a ``pin.Model`` (``pinocchio.casadi`` is not in the PyPI wheel).

The symbolic model is read off the Pinocchio model itself, joint placements, inertias, axes
and frames, never re-derived by hand, and evaluated with the recursive Newton-Euler
algorithm in each joint's local frame (Featherstone's RNEA, Pinocchio's conventions:
spatial vectors are (linear, angular), an SE3 (R, p) maps child to parent coordinates).
Then M(q) = d rnea / d a exactly, h(q, v) = rnea(q, v, 0), frame Jacobians by symbolic
differentiation of the frame positions, and dJ v = d(J v)/dq v.

Supported joints are the 1-DOF revolute and prismatic joints with an axis along x, y or z,
which is what Harpy's URDF builds (prismatic x -> prismatic z -> revolute y -> legs).

The bodies' inertias enter as Pinocchio's dynamic parameters (``Inertia.toDynamicParameters``:
mass, first moment m c, rotational inertia about the joint's origin), in which the
dynamics are linear. A ``parametric`` model takes them as an input, so that one compiled
function serves every body of the same kinematics (``inertia_parameters`` of a model).
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca
import numpy as np
import pinocchio as pin

from harpy.errors import ModelError, unknown_name

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
_SUPPORTED = [f"JointModel{kind}{axis}" for kind in "RP" for axis in "XYZ"]


def _rotation(axis: tuple[float, float, float], angle: ca.SX) -> ca.SX:
    """Rotation matrix about a unit coordinate axis (Rodrigues' formula)."""
    k = ca.SX(np.array(axis).reshape(3, 1))
    skew = ca.skew(k)
    return ca.SX.eye(3) + ca.sin(angle) * skew + (1.0 - ca.cos(angle)) * (skew @ skew)


class _SE3:
    """A rigid transform (R, p) from child to parent coordinates."""

    def __init__(self, rotation, translation):
        self.R = ca.SX(rotation)
        self.p = ca.SX(translation)

    def __mul__(self, other: _SE3) -> _SE3:
        return _SE3(self.R @ other.R, self.p + self.R @ other.p)

    def point(self, local_point) -> ca.SX:
        return self.p + self.R @ ca.SX(local_point)

    def inverse_motion(self, linear, angular) -> tuple[ca.SX, ca.SX]:
        """A motion given in the parent frame, expressed in the child frame."""
        return self.R.T @ (linear - ca.cross(self.p, angular)), self.R.T @ angular

    def force(self, linear, angular) -> tuple[ca.SX, ca.SX]:
        """A force given in the child frame, expressed in the parent frame."""
        f = self.R @ linear
        return f, self.R @ angular + ca.cross(self.p, f)


def _se3(placement: pin.SE3) -> _SE3:
    return _SE3(placement.rotation, placement.translation.reshape(3, 1))


PARAMETERS_PER_BODY = 10  # Pinocchio's dynamic parameters of one body


def inertia_parameters(model: pin.Model) -> np.ndarray:
    """The dynamic parameters of every joint's body, stacked (10 each, joint 1 first)."""
    return np.concatenate([model.inertias[i].toDynamicParameters()
                           for i in range(1, model.njoints)])


class SymbolicModel:
    """CasADi ``Function``s of a Pinocchio model: ``rnea``, ``mass_matrix``, ``bias``,
    ``frame_position``/``frame_jacobian``/``frame_drift`` (world, per named frame), ``com``,
    and ``frame_force_map`` (generalized force of a unit force fixed in a frame).

    With ``parametric``, ``rnea``, ``mass_matrix``, ``bias`` and ``com`` take the bodies'
    dynamic parameters (``inertia_parameters``) as their last input; else the model's own
    are constants of them."""

    def __init__(self, model: pin.Model, frames: Sequence[str] = (), parametric: bool = False):
        if model.nq != model.nv:
            raise ModelError("the symbolic model handles 1-DOF joints only (nq == nv); this"
                             f" model has nq = {model.nq}, nv = {model.nv}")
        self.model = model
        self._joint_axes = []
        for i in range(1, model.njoints):
            name = model.joints[i].shortname()
            if name not in _SUPPORTED:
                raise ModelError(f"joint {model.names[i]!r} is a {name}; the symbolic model"
                                 f" supports {', '.join(_SUPPORTED)}")
            self._joint_axes.append((name[len("JointModel")], _AXES[name[-1]]))
        self.q = ca.SX.sym("q", model.nq)
        self.v = ca.SX.sym("v", model.nv)
        self.a = ca.SX.sym("a", model.nv)
        self.parametric = parametric
        count = PARAMETERS_PER_BODY * (model.njoints - 1)
        self.inertia = (ca.SX.sym("inertia", count) if parametric
                        else ca.SX(inertia_parameters(model)))
        self._placements = self._forward_kinematics(self.q)
        # The inertia parameters are the functions' last input when parametric.
        extra, extra_name = ([self.inertia], ["inertia"]) if parametric else ([], [])

        def function(name, inputs, names, output, output_name):
            return ca.Function(name, inputs + extra, [output], names + extra_name,
                               [output_name])

        tau = self._rnea(self.q, self.v, self.a)
        self.rnea = function("rnea", [self.q, self.v, self.a], ["q", "v", "a"], tau, "tau")
        mass = ca.jacobian(tau, self.a)
        self.mass_matrix = function("mass_matrix", [self.q], ["q"], mass, "M")
        bias = ca.substitute(tau, self.a, ca.SX.zeros(model.nv))
        self.bias = function("bias", [self.q, self.v], ["q", "v"], bias, "h")
        self.com = function("com", [self.q], ["q"], self._com(), "com")

        self.frame_position: dict[str, ca.Function] = {}
        self.frame_jacobian: dict[str, ca.Function] = {}
        self.frame_drift: dict[str, ca.Function] = {}
        for frame in frames:
            self.add_frame(frame)

    def _frame_placement(self, name: str) -> _SE3:
        if not self.model.existFrame(name):
            raise unknown_name("frame", name, [f.name for f in self.model.frames])
        frame = self.model.frames[self.model.getFrameId(name)]
        return self._placements[frame.parentJoint] * _se3(frame.placement)

    def add_frame(self, name: str) -> None:
        """Adds position (3,), Jacobian (3, nv) and drift dJ v (3,) functions of a frame."""
        position = self._frame_placement(name).p
        jacobian = ca.jacobian(position, self.q)
        drift = ca.jacobian(jacobian @ self.v, self.q) @ self.v
        self.frame_position[name] = ca.Function(f"{name}_position", [self.q], [position])
        self.frame_jacobian[name] = ca.Function(f"{name}_jacobian", [self.q], [jacobian])
        self.frame_drift[name] = ca.Function(f"{name}_drift", [self.q, self.v], [drift])

    def frame_force_map(self, name: str, local_direction: Sequence[float]) -> ca.Function:
        """q -> generalized force (nv,) of a unit force along ``local_direction`` (frame
        axes) applied at the frame's origin: J_p^T R d."""
        placement = self._frame_placement(name)
        force = placement.R @ ca.SX(np.asarray(local_direction, dtype=float).reshape(3, 1))
        generalized = ca.jacobian(placement.p, self.q).T @ force
        return ca.Function(f"{name}_force_map", [self.q], [generalized])

    def _joint_transform(self, index: int, value: ca.SX) -> _SE3:
        kind, axis = self._joint_axes[index - 1]
        if kind == "R":
            return _SE3(_rotation(axis, value), ca.SX.zeros(3, 1))
        return _SE3(ca.SX.eye(3), ca.SX(np.array(axis).reshape(3, 1)) * value)

    def _motion_subspace(self, index: int) -> tuple[ca.SX, ca.SX]:
        kind, axis = self._joint_axes[index - 1]
        direction = ca.SX(np.array(axis).reshape(3, 1))
        zero = ca.SX.zeros(3, 1)
        return (zero, direction) if kind == "R" else (direction, zero)

    def _local_transforms(self, q: ca.SX) -> list[_SE3 | None]:
        model = self.model
        return [None] + [
            _se3(model.jointPlacements[i]) * self._joint_transform(i, q[model.joints[i].idx_q])
            for i in range(1, model.njoints)]

    def _forward_kinematics(self, q: ca.SX) -> list[_SE3]:
        local = self._local_transforms(q)
        world = [_SE3(ca.SX.eye(3), ca.SX.zeros(3, 1))]
        for i in range(1, self.model.njoints):
            world.append(world[self.model.parents[i]] * local[i])
        return world

    def _body(self, i: int) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Joint i's body: mass, first moment m c (3, 1) and rotational inertia about the
        joint's origin (3, 3), from the dynamic parameters."""
        p = self.inertia[PARAMETERS_PER_BODY * (i - 1):PARAMETERS_PER_BODY * i]
        xx, xy, yy, xz, yz, zz = (p[k] for k in range(4, 10))
        rotational = ca.vertcat(ca.horzcat(xx, xy, xz), ca.horzcat(xy, yy, yz),
                                ca.horzcat(xz, yz, zz))
        return p[0], p[1:4], rotational

    def total_mass(self) -> ca.SX:
        """The bodies' masses summed in joint order, as ``pin.computeTotalMass`` sums them."""
        mass = 0.0
        for i in range(1, self.model.njoints):
            mass += self._body(i)[0]
        return mass

    def _com(self) -> ca.SX:
        total = ca.SX.zeros(3, 1)
        for i in range(1, self.model.njoints):
            m, first_moment, _ = self._body(i)
            placement = self._placements[i]
            total += m * placement.p + placement.R @ first_moment
        return total / self.total_mass()

    def _rnea(self, q: ca.SX, v: ca.SX, a: ca.SX) -> ca.SX:
        model = self.model
        local = self._local_transforms(q)
        n = model.njoints
        velocity = [(ca.SX.zeros(3, 1), ca.SX.zeros(3, 1))] * n
        gravity = ca.SX(-model.gravity.linear.reshape(3, 1))
        acceleration = [(gravity, ca.SX.zeros(3, 1))] * n
        force = [None] * n
        for i in range(1, n):
            s_lin, s_ang = self._motion_subspace(i)
            index = model.joints[i].idx_v
            parent = model.parents[i]
            v_lin, v_ang = local[i].inverse_motion(*velocity[parent])
            v_lin, v_ang = v_lin + s_lin * v[index], v_ang + s_ang * v[index]
            a_lin, a_ang = local[i].inverse_motion(*acceleration[parent])
            # a_i = X a_parent + S a_q + v_i x (S v_q)
            j_lin, j_ang = s_lin * v[index], s_ang * v[index]
            a_lin = a_lin + s_lin * a[index] + ca.cross(v_ang, j_lin) + ca.cross(v_lin, j_ang)
            a_ang = a_ang + s_ang * a[index] + ca.cross(v_ang, j_ang)
            velocity[i], acceleration[i] = (v_lin, v_ang), (a_lin, a_ang)
            mass, first_moment, rotational = self._body(i)

            def spatial_inertia(lin, ang, mass=mass, h=first_moment, rotational=rotational):
                # About the joint's origin: (m lin - h x ang, I ang + h x lin), h = m c.
                return mass * lin - ca.cross(h, ang), rotational @ ang + ca.cross(h, lin)

            m_lin, m_ang = spatial_inertia(v_lin, v_ang)
            f_lin, f_ang = spatial_inertia(a_lin, a_ang)
            # f_i = I a_i + v_i x* (I v_i)
            force[i] = (f_lin + ca.cross(v_ang, m_lin),
                        f_ang + ca.cross(v_ang, m_ang) + ca.cross(v_lin, m_lin))
        tau = [None] * model.nv
        for i in range(n - 1, 0, -1):
            s_lin, s_ang = self._motion_subspace(i)
            f_lin, f_ang = force[i]
            tau[model.joints[i].idx_v] = ca.dot(s_lin, f_lin) + ca.dot(s_ang, f_ang)
            parent = model.parents[i]
            if parent > 0:
                p_lin, p_ang = local[i].force(f_lin, f_ang)
                force[parent] = (force[parent][0] + p_lin, force[parent][1] + p_ang)
        return ca.vertcat(*tau)


class HarpySymbolic:
    """Harpy's symbolic terms in the plane: M, h, B, feet (x, z), Jacobians, drift, thrust,
    the COM (x, z) with its Jacobian and drift, and the map of a world force at the torso COM.

    Built from ``robot.model``; every function takes and returns CasADi or numpy values.
    With ``parametric``, the bodies' inertias are the symbol ``inertia`` (the dynamic
    parameters, ``inertia_parameters``), free in every expression of the dynamics: a
    function of them lists it as an input. Else they are ``robot.model``'s, constants.
    """

    def __init__(self, robot, parametric: bool = False):
        from harpy.dynamics.robot import PLANE_ROWS, THRUSTER_FRAME, TORSO_COM_FRAME

        self.robot = robot
        frames = list(robot.foot_frames.values())
        self.model = SymbolicModel(robot.model, [*frames, TORSO_COM_FRAME], parametric)
        self.inertia = self.model.inertia if parametric else None
        extra = [self.model.inertia] if parametric else []
        q, v = self.model.q, self.model.v
        self.total_mass = self.model.total_mass()  # kg, of the inertia symbol when parametric
        # The dynamics with the inertia symbol put in, as functions of the state alone.
        self.rnea = lambda q, v, a: self.model.rnea(q, v, a, *extra)
        self.mass_matrix = lambda q: self.model.mass_matrix(q, *extra)
        self.bias = lambda q, v: self.model.bias(q, v, *extra)
        self.actuation_matrix = robot.actuation_matrix().copy()
        self.thrust_map = self.model.frame_force_map(THRUSTER_FRAME, (0.0, 0.0, 1.0))
        com = self.model.com(q, *extra)[PLANE_ROWS]
        com_jacobian = ca.jacobian(com, q)
        com_functions = [ca.Function(name, inputs + extra, [output]) for name, inputs, output in (
            ("com_xz", [q], com), ("com_jacobian", [q], com_jacobian),
            ("com_drift", [q, v], ca.jacobian(com_jacobian @ v, q) @ v))]
        self.com = lambda q: com_functions[0](q, *extra)
        self.com_jacobian = lambda q: com_functions[1](q, *extra)
        self.com_drift = lambda q, v: com_functions[2](q, v, *extra)
        torso = self.model.frame_jacobian[TORSO_COM_FRAME](q)[PLANE_ROWS, :]
        self.torso_force_map = ca.Function("torso_force_map", [q], [torso.T])
        self.foot_position, self.foot_jacobian, self.foot_drift = {}, {}, {}
        for foot, frame in robot.foot_frames.items():
            position = self.model.frame_position[frame](q)[PLANE_ROWS]
            jacobian = self.model.frame_jacobian[frame](q)[PLANE_ROWS, :]
            drift = self.model.frame_drift[frame](q, v)[PLANE_ROWS]
            self.foot_position[foot] = ca.Function(f"{foot}_foot_xz", [q], [position])
            self.foot_jacobian[foot] = ca.Function(f"{foot}_foot_jacobian", [q], [jacobian])
            self.foot_drift[foot] = ca.Function(f"{foot}_foot_drift", [q, v], [drift])

    def foot_momentum(self, q, v, foot: str):
        """The angular momentum (kg m^2/s, about +y) of the whole robot about ``foot``'s
        point: positive for a forward rotation over it. The torso pitch's generalized
        momentum is the angular momentum about the hip (the pitch turns the whole robot
        about it), moved to the foot with the linear momentum, the hip's generalized ones."""
        from harpy.dynamics.robot import COORDINATE_NAMES

        x, z, pitch = (COORDINATE_NAMES.index(name) for name in ("hip_x", "hip_z",
                                                                  "torso_pitch"))
        momentum = self.mass_matrix(q) @ v
        arm = q[[x, z]] - self.foot_position[foot](q)
        return momentum[pitch] + arm[1] * momentum[x] - arm[0] * momentum[z]

    def foot_rows(self, q, v=None):
        """Both feet stacked, left then right (x, z): the contact Jacobian J (4, nv) at q
        and, with v, the drift dJ v (4,)."""
        from harpy.dynamics.robot import FEET

        J = ca.vertcat(*(self.foot_jacobian[foot](q) for foot in FEET))
        if v is None:
            return J
        return J, ca.vertcat(*(self.foot_drift[foot](q, v) for foot in FEET))

    def double_support_residual(self, q, v, tau, a, forces, damping: float) -> ca.SX:
        """Eq. (6) with the damping of eq. (5), both feet held, as a residual (11,) that
        vanishes at the accelerations ``a`` (7,) and the feet's forces ``forces`` (4,: left
        then right, tangential and normal, N):
        ``[M a + h - tau - J^T forces;  J a + dJ v + damping J v]``."""
        J, drift = self.foot_rows(q, v)
        return ca.vertcat(self.rnea(q, v, a) - tau - J.T @ forces,
                          J @ a + drift + damping * (J @ v))

    def double_support(self, q, v, tau, damping: float) -> ca.SX:
        """[a (7,); forces (4,)] at which ``double_support_residual`` vanishes."""
        J, drift = self.foot_rows(q, v)
        a, forces = solve_kkt(self.mass_matrix(q), J, tau - self.bias(q, v),
                              -(drift + damping * (J @ v)))
        return ca.vertcat(a, forces)


# The linear solves of the kernels. CasADi's ``solve`` of SX matrices factorises A by
# Gram-Schmidt and then multiplies b by Q^T: on Harpy's matrices it is 10 to 100 times less
# accurate than LAPACK (relative errors 2e-14 on the mass matrix, 2e-13 on a decoupling
# matrix of condition 1e3, 3e-13 to 5e-12 on the DS KKT system). These are as accurate as
# LAPACK and Pinocchio (3e-15, 3e-14, 4e-15; tests/test_symbolic.py).


def solve_spd(A: ca.SX, b: ca.SX) -> ca.SX:
    """A^-1 b for a symmetric positive definite A, by its Cholesky factors (A = R^T R)."""
    R = ca.chol(A)
    return ca.solve(R, ca.solve(R.T, b))


def solve_square(A: ca.SX, b: ca.SX) -> tuple[ca.SX, ca.SX]:
    """A^-1 b for a general square A: ``ca.qr`` (modified Gram-Schmidt) of [A b], which
    orthogonalises b with A's columns, Bjorck's backward-stable use of it. Also the
    smallest over the largest |R_ii| of A's factor, 0 where A is singular (about 1/cond(A)):
    a symbolic solve cannot fail, so its caller checks this."""
    n, k = A.shape[0], b.shape[1]
    # ca.qr wants at least as many rows as columns; zero rows change nothing.
    _, R = ca.qr(ca.vertcat(ca.horzcat(A, b), ca.SX.zeros(k, n + k)))
    pivots = ca.fabs(ca.diag(R[:n, :n]))
    return ca.solve(R[:n, :n], R[:n, n:]), ca.mmin(pivots) / ca.mmax(pivots)


def _delassus_factors(M: ca.SX, J: ca.SX) -> tuple[ca.SX, ca.SX]:
    """R and W of M = R^T R and J M^-1 J^T = W^T W (W = R^-T J^T)."""
    R = ca.chol(M)
    return R, ca.solve(R.T, J.T)


def delassus(M: ca.SX, J: ca.SX) -> ca.SX:
    """The Delassus matrix J M^-1 J^T, formed as ``solve_kkt`` forms it: in one kernel the
    two share their factors (``ca.cse``)."""
    W = _delassus_factors(M, J)[1]
    return W.T @ W


def solve_kkt(M: ca.SX, J: ca.SX, r_1: ca.SX, r_2: ca.SX) -> tuple[ca.SX, ca.SX]:
    """x and y of ``[M -J^T; J 0] [x; y] = [r_1; r_2]`` (M positive definite, J of full row
    rank), by the Cholesky factors of M and of the Delassus matrix J M^-1 J^T, as
    Pinocchio's constraint dynamics: y = (J M^-1 J^T)^-1 (r_2 - J M^-1 r_1),
    x = M^-1 (r_1 + J^T y)."""
    R, W = _delassus_factors(M, J)   # M^-1 = R^-1 R^-T
    w = ca.solve(R.T, r_1)
    y = solve_spd(W.T @ W, r_2 - W.T @ w)
    return ca.solve(R, w + W @ y), y


def pick(values: ca.SX, place: ca.SX) -> ca.SX:
    """``values[place]`` of a row or column at a symbolic whole number ``place`` (0 outside
    the range), exactly: each entry is compared with it and the others are added as 0."""
    return ca.sum1(ca.vertcat(*(ca.if_else(place == k, values[k], 0.0)
                                for k in range(values.numel()))))


def interp(x: ca.SX, xp: ca.SX, fp: ca.SX) -> ca.SX:
    """``np.interp(x, xp, fp)`` at a CasADi symbol (``xp`` increasing), by numpy's
    arithmetic: fp[j] + slope (x - xp[j]) from the last xp[j] <= x, held beyond the ends."""
    size = xp.numel()
    j = ca.sum1(ca.vertcat(*(xp[k] <= x for k in range(size)))) - 1
    x_0, x_1, f_0, f_1 = pick(xp, j), pick(xp, j + 1), pick(fp, j), pick(fp, j + 1)
    inside = (f_1 - f_0) / (x_1 - x_0) * (x - x_0) + f_0
    return ca.if_else(j < 0, fp[0], ca.if_else(j >= size - 1, fp[size - 1], inside))
