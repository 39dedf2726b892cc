"""Offline design of a periodic gait with CasADi + IPOPT on the transcribed model.

One step, in canonical labels (stance = right, at the origin; swing = left):

1. SS, ``ss_intervals`` intervals of the pinned 5-DOF model (minimal coordinates q_s), its
   dynamics imposed implicitly: Phi^T (rnea(q_e, v_e, a_e) - B u) = 0, with the stance
   force read off the hip rows. The virtual constraints q_b = h_d(s(theta)) hold at every
   node, so the SS trajectory is the zero dynamics of the Bezier coefficients found.
2. The two-point impact (eq. 3) at touchdown, swing foot at (step_length, 0).
3. Relabelling R_s^d and the nominal DS phase: the DAE of eq. (6) on its manifold, the
   3-DOF double-support model (hip x, hip z, torso pitch, legs by inverse kinematics),
   integrated by RK4 over ``ds_intervals`` intervals with the inputs u and thrust held
   over each (zero-order hold, as the simulator applies them). The RK4 stage accelerations
   are decision variables meeting the DAE in residual form, which is cheaper to
   differentiate twice than the explicit solve.
4. Periodicity: the state at the end of DS is the SS start x_s0, which therefore has both
   feet down and the rear foot at rest.

Integration between nodes assumes a piecewise-linear acceleration (exact cubic positions).
Constraints: joint and velocity limits, |u| <= torque limit, friction cone and lambda_N >=
lambda_min at the stance foot in SS and at both feet in DS, both impact impulses in the
cone with a least normal impulse (so that eq. (3) is admissible), thrust bounds in DS (no
thrust in SS), swing-foot clearance, a touchdown moving down inside a wedge of directions.
Cost: integrated squared torque (plus a small thrust term in DS).

Each node's and RK4 stage's terms are one ``ca.Function`` mapped over them, so the NLP is
built (and differentiated by CasADi) once per kind of node, not once per node. Where a C
compiler exists they are compiled with their first and second derivatives (the same
numbers, five times faster), once per machine: the first design takes about 20 s more.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, replace
from typing import NamedTuple

import casadi as ca
import numpy as np

from harpy.control.bezier import Bezier, bezier_value, derivative_coefficients
from harpy.control.ds_model import DoubleSupportModel
from harpy.control.gait import GAIT_SECTIONS, Gait
from harpy.dynamics.contact import CONE_UPPER, friction_cone
from harpy.dynamics.integration import rk4_step
from harpy.dynamics.kernel import compiled_all
from harpy.dynamics.robot import CANONICAL_STANCE, CANONICAL_SWING, Robot
from harpy.dynamics.symbolic import HarpySymbolic
from harpy.errors import InputError, SolverError
from harpy.params import DesignSettings

STANCE, SWING = CANONICAL_STANCE, CANONICAL_SWING
# The NLP differentiates each node function in as many directions as its Jacobian or
# Hessian has colours (about 30). Multiplying the seeds by the node's symbolic Jacobian
# (of the function, and of its gradient for the Hessian), which CasADi simplifies with unit
# seeds, costs half as much as forward mode; "cse" evaluates shared kinematics once.
NODE_OPTIONS = {"cse": True, "enable_forward": False,
                "reverse_options": {"enable_forward": False}}
IMPULSE_SCALE = 1e-3  # N s, impact impulses and momenta: the NLP sees them in mN s
MOMENTUM_SCALE = 0.1  # kg m^2/s, the angular momentum about the stance foot (~0.25)
# m/s, where design_gait's continuation starts: from the inverse-kinematics guess, IPOPT
# finds the gait without reserves at 0.45 m/s in 60 iterations and fails at 0.55 (restoration
# failed after 2900).
GUESS_SPEED = 0.45


@dataclass(frozen=True)
class GaitTargets:
    """What the user asks of a gait."""

    step_length: float = 0.30   # m: admissible two-point impacts need a long step and a
    #                             crouched posture (DESIGN.md, "Contact physics")
    speed: float = 0.55         # m/s: Froude number v^2 / (g l) = 0.07 for l = 0.44 m. With
    #                             [design]'s reserves no gait was found at 0.45 m/s (the torques
    #                             of its crouched stance hit 0.8 of the limit); at 0.55 the
    #                             same margins leave a stall margin of 0.15
    clearance: float = 0.02     # m, swing-foot height at mid-step (at least)
    touchdown_speed: float = 0.05  # m/s, least downward foot speed at touchdown
    torso_pitch_bound: float = 0.2  # rad, |torso pitch| during the step: an upright torso
    joint_speed_bound: float = 8.0  # rad/s: a swing without a whip at touchdown
    bezier_degree: int = 5
    ss_intervals: int = 80
    ds_intervals: int | None = None  # default: one per control period (control.rate)
    thrust_weight: float = 0.05  # cost of 1 N^2 of thrust relative to 1 (N m)^2 of torque
    impulse_margin: float = 1e-4  # N s, least normal impulse of each foot at the two-point
    #                               impact: > 0 so that the rear foot is pushed, small because
    #                               the rear foot's can only be small (the tibia is massless:
    #                               at most 2e-4 to 2e-3 N s at arriving-foot speeds of 0.5
    #                               to 2 m/s and 8 rad/s joint rates, by linear programming)
    guess_hip_height: float = 0.30  # m, hip height of the initial guess: a crouch, where
    #                               admissible impacts are
    guess_hip_behind: float = 0.10  # m, hip behind the midpoint of the feet at touchdown in
    #                               the initial guess, as in the admissible postures
    touchdown_directions: tuple[float, float] = (-150.0, -85.0)  # deg from +x, the range of
    #                               the arriving foot's velocity: a foot moving down and back
    #                               loads the rear foot at the impact (DESIGN.md)

    def ds_interval_count(self, params) -> int:
        """The DS's intervals: ``ds_intervals``, else one per control period."""
        return self.ds_intervals or round(params.double_support.duration * params.control.rate)

    def validate(self, ds_duration: float) -> None:
        for name in ("step_length", "speed", "clearance", "touchdown_speed"):
            if not getattr(self, name) > 0:
                raise InputError(f"gait target {name} = {getattr(self, name)} must be > 0")
        if not 0.05 <= self.step_length <= 0.45:
            raise InputError(f"step length {self.step_length} m is outside 0.05 to 0.45 m, the"
                             " range the 0.5 m legs can reach")
        if self.step_length / self.speed <= 2.0 * ds_duration:
            raise InputError(f"speed {self.speed} m/s is too high for a {self.step_length} m"
                             " step: the single-support phase would vanish")
        if self.bezier_degree < 3:
            raise InputError("bezier_degree must be at least 3")


class _Model:
    """The symbolic SS node, impact and DS interval terms the NLP is made of, each a
    ``ca.Function`` of one node or interval (mapped over them)."""

    def __init__(self, robot, step_length: float, degree: int, ds_step: float):
        sym = HarpySymbolic(robot)
        B = ca.DM(robot.actuation_matrix())

        # --- SS: q_s -> q_e with the stance foot at the origin.
        q_s, v_s = ca.SX.sym("q_s", 5), ca.SX.sym("v_s", 5)
        q_e = ca.vertcat(-sym.foot_position[STANCE](ca.vertcat(0, 0, q_s)), q_s)
        phi = ca.jacobian(q_e, q_s)
        phi_dot_v = ca.jacobian(phi @ v_s, q_s) @ v_s
        embed = ca.Function("embed", [q_s, v_s], [q_e, phi, phi_dot_v])

        # On the zero-dynamics manifold the SS state is (s, s', s'') and the torso angle:
        # q_b = h_d(s), and the torso rate and acceleration follow from theta = theta_start
        # + s (theta_end - theta_start), theta being the hip x (stance foot at the origin).
        s, ds, dds, torso = (ca.SX.sym(n) for n in ("s", "ds", "dds", "torso"))
        u = ca.SX.sym("u", 4)
        alpha = ca.SX.sym("alpha", 4, degree + 1)
        theta_start, theta_end = ca.SX.sym("theta_start"), ca.SX.sym("theta_end")
        width = theta_end - theta_start
        first = derivative_coefficients(alpha)
        second = derivative_coefficients(derivative_coefficients(alpha))
        q_b = bezier_value(alpha, s)
        v_b = bezier_value(first, s) * ds
        a_b = bezier_value(second, s) * ds**2 + bezier_value(first, s) * dds
        q_node = ca.vertcat(torso, q_b)
        q_e_node, phi_node, _ = embed(q_node, ca.SX.zeros(5))
        v_torso = (ds * width - phi_node[0, 1:] @ v_b) / phi_node[0, 0]
        v_node = ca.vertcat(v_torso, v_b)
        _, _, drift = embed(q_node, v_node)
        a_torso = (dds * width - phi_node[0, 1:] @ a_b - drift[0]) / phi_node[0, 0]
        a_node = ca.vertcat(a_torso, a_b)
        v_e = phi_node @ v_node
        a_e = phi_node @ a_node + drift
        tau = sym.rnea(q_e_node, v_e, a_e)
        residual = phi_node.T @ (tau - B @ u)
        phase_residual = q_e_node[0] - (theta_start + s * width)
        swing = sym.foot_position[SWING](q_e_node)
        swing_velocity = sym.foot_jacobian[SWING](q_e_node) @ v_e
        self.ss = _Node(
            "ss", [s, ds, dds, torso, u, alpha, theta_start, theta_end],
            [residual, phase_residual, tau[:2], q_e_node, v_e, swing, swing_velocity,
             sym.foot_momentum(q_e_node, v_e, STANCE)])

        # --- impact at q_e^-.
        q_minus, v_minus, v_plus, impulse = (ca.SX.sym(n, k) for n, k in (
            ("q_minus", 7), ("v_minus", 7), ("v_plus", 7), ("impulse", 4)))
        jacobian = ca.vertcat(sym.foot_jacobian[STANCE](q_minus),
                              sym.foot_jacobian[SWING](q_minus))
        impact_residual = ca.vertcat(
            sym.mass_matrix(q_minus) @ (v_plus - v_minus) - jacobian.T @ impulse,
            jacobian @ v_plus)
        self.impact = _Node("impact", [q_minus, v_minus, v_plus, impulse], [impact_residual])

        # --- DS, the minimal model with the rear foot at rear_x (one step behind the stance
        # foot; an input, so that the compiled nodes serve every step length): the DAE in
        # residual form at an RK4 stage, its acceleration given (a decision variable); the
        # contact forces at the first stage of an interval, where its inputs start.
        ds_model = DoubleSupportModel(robot, sym)
        p, dp, ddp = ca.SX.sym("p", 3), ca.SX.sym("dp", 3), ca.SX.sym("ddp", 3)
        thrust, rear_x = ca.SX.sym("thrust"), ca.SX.sym("rear_x")
        ds_residual, forces = ds_model.implicit(p, dp, ddp, u, thrust, rear_x)
        self.ds_first_stage = _Node("ds_first_stage", [p, dp, ddp, u, thrust, rear_x],
                                    [ds_residual, forces])
        self.ds_stage = _Node("ds_stage", [p, dp, ddp, u, thrust, rear_x], [ds_residual])
        _Node.compile([self.ss, self.impact, self.ds_first_stage, self.ds_stage])
        explicit = []

        def explicit_stage(p_stage, dp_stage):
            explicit.append(ds_model.dynamics(p_stage, dp_stage, u, thrust, -step_length)[0])
            return explicit[-1]

        rk4_step(p, dp, ds_step, explicit_stage)
        # The stage accelerations of the explicit RK4 step, for the initial guess.
        self.ds_stages = ca.Function("ds_stages", [p, dp, u, thrust], [ca.horzcat(*explicit)])
        self.ds_configuration = ca.Function("ds_configuration", [p], [
            ds_model.configuration(p, -step_length)])


class _Node:
    """A node function of the NLP, evaluated at one node or mapped over several: an SX
    function of all its inputs stacked in one column, returning all its outputs stacked in
    one, so that the NLP's derivatives multiply one Jacobian block a node rather than one
    for each pair of an input and an output (whose bookkeeping in MX cost more than the
    compiled node). ``compile`` compiles nodes with their first and second derivatives
    where a C compiler exists."""

    def __init__(self, name: str, inputs: list[ca.SX], outputs: list[ca.SX]):
        self.inputs = [symbol.shape for symbol in inputs]
        self.outputs = [expression.shape for expression in outputs]
        stacked = ca.vertcat(*(ca.vec(symbol) for symbol in inputs))
        self.function = ca.Function(name, [stacked], [ca.vertcat(*(ca.vec(expression)
                                                                    for expression in outputs))],
                                    NODE_OPTIONS)

    @staticmethod
    def compile(nodes: list[_Node]) -> None:
        """The nodes' functions compiled side by side (``compiled_all``), each left to the
        virtual machine where that fails."""
        for node, function in zip(nodes, compiled_all([node.function for node in nodes],
                                                      derivatives=True), strict=True):
            node.function = function or node.function

    def __call__(self, *arguments):
        """The outputs at ``count`` nodes, node k's in the k-th block of columns; an argument
        has the input's shape (shared by the nodes) or ``count`` blocks of its columns."""
        count = max(argument.shape[1] // shape[1]
                    for argument, shape in zip(arguments, self.inputs, strict=True))
        stacked = ca.vertcat(*(
            ca.repmat(ca.vec(argument), 1, count) if argument.shape == shape
            else ca.reshape(argument, shape[0] * shape[1], count)
            for argument, shape in zip(arguments, self.inputs, strict=True)))
        result = (self.function.map(count) if count > 1 else self.function)(stacked)
        ends = np.cumsum([0] + [rows * columns for rows, columns in self.outputs])
        return [ca.reshape(result[start:end, :], shape[0], shape[1] * count)
                for start, end, shape in zip(ends[:-1], ends[1:], self.outputs, strict=True)]


def _integrate(q, v, a, q_next, v_next, a_next, h):
    """Defects of a piecewise-linear acceleration between two nodes, divided by h so that
    their entries are of the order of the velocities."""
    return ca.vertcat((q_next - q) / h - v - h / 6 * (2 * a + a_next),
                      (v_next - v) / h - (a + a_next) / 2)


class _Guess(NamedTuple):
    """The NLP's starting point: the virtual constraints and one member's SS (nodes
    along the columns), impact and DS."""

    alpha: np.ndarray        # (4, M + 1)
    theta: tuple[float, float]
    s: np.ndarray            # (n + 1,)
    ds: np.ndarray           # (n + 1,) 1/s
    dds: np.ndarray          # (n + 1,) 1/s^2
    torso: np.ndarray        # (n + 1,) rad
    u: np.ndarray            # (4, n + 1) N m
    ss_duration: float       # s
    v_plus: np.ndarray       # (7,) pre-impact labels
    impulse: np.ndarray      # (4,) [stance t, n, swing t, n], N s
    p: np.ndarray            # (3, m + 1) DS hip x, z, torso pitch
    dp: np.ndarray           # (3, m + 1)
    u_ds: np.ndarray         # (4, m)
    thrust: np.ndarray       # (m,)


def _heuristic_guess(robot, targets: GaitTargets, n: int, m: int, ss_duration: float
                     ) -> _Guess:
    """Hip moving forward at constant height, swing foot on a smooth arc, legs by IK, the
    DS at rest at the SS start."""
    q_guess = _initial_configurations(robot, targets, n + 1)
    s = np.linspace(0.0, 1.0, n + 1)
    v_guess = np.zeros(7)
    v_guess[0] = (q_guess[-1, 0] - q_guess[0, 0]) / ss_duration
    return _Guess(alpha=Bezier.fit(s, q_guess[:, 3:].T, targets.bezier_degree).coefficients,
                  theta=(q_guess[0, 0], q_guess[-1, 0]), s=s,
                  ds=np.full(n + 1, 1.0 / ss_duration), dds=np.zeros(n + 1),
                  torso=np.zeros(n + 1), u=np.zeros((4, n + 1)), ss_duration=ss_duration,
                  v_plus=0.6 * v_guess, impulse=np.array([0.0, 0.05, 0.0, 0.05]),
                  p=np.tile(q_guess[0, :3, None], (1, m + 1)),
                  dp=np.tile(v_guess[:3, None], (1, m + 1)), u_ds=np.zeros((4, m)),
                  thrust=np.zeros(m))


def _gait_guess(robot, gait: Gait, targets: GaitTargets, n: int, m: int) -> _Guess | None:
    """A designed gait as the starting point (a continuation: nearby targets or margins
    converge in a few iterations from it), None if it has other nodes than the NLP."""
    from harpy.dynamics.touchdown import touchdown_reset

    if (len(gait.ss_q) != n + 1 or len(gait.ds_u) != m
            or gait.bezier.degree != targets.bezier_degree):
        return None
    width = gait.theta_range
    ds = gait.ss_v[:, 0] / width
    touchdown = touchdown_reset(robot, gait.ss_q[-1], gait.ss_v[-1])
    impulses = touchdown.impact.impulses
    fraction = np.linspace(0.0, 1.0, m + 1)[None, :]
    return _Guess(alpha=gait.bezier.coefficients, theta=(gait.theta_start, gait.theta_end),
                  s=np.clip(gait.phase(gait.ss_q[:, 0]), 0.0, 1.0), ds=ds,
                  dds=np.gradient(ds, gait.ss_times), torso=gait.ss_q[:, 2], u=gait.ss_u.T,
                  ss_duration=gait.ss_duration, v_plus=touchdown.impact.v_plus,
                  impulse=np.concatenate([impulses[STANCE], impulses[SWING]]),
                  p=touchdown.q[:3, None] + fraction * (gait.q0[:3] - touchdown.q[:3])[:, None],
                  dp=touchdown.v[:3, None] + fraction * (gait.v0[:3] - touchdown.v[:3])[:, None],
                  u_ds=gait.ds_u.T, thrust=gait.ds_thrust)


def _initial_configurations(robot, targets: GaitTargets, nodes: int) -> np.ndarray:
    """Hip moving forward at constant height, swing foot on a smooth arc, legs by IK;
    configurations (nodes, 7)."""
    step = targets.step_length
    tau = np.linspace(0.0, 1.0, nodes)
    theta = -0.5 * step - targets.guess_hip_behind + step * tau
    smooth = 3 * tau**2 - 2 * tau**3
    swing_x = -step + 2 * step * smooth
    swing_z = 2.5 * targets.clearance * 16 * tau**2 * (1 - tau) ** 2
    q = np.array([robot.configuration_from_feet(
        hip=(theta[k], targets.guess_hip_height), torso_pitch=0.0,
        feet={STANCE: (0.0, 0.0), SWING: (swing_x[k], swing_z[k])}) for k in range(nodes)])
    return q


class _Problem:
    """The NLP under construction: blocks of decision variables (the NLP sees them divided by
    a scale, their typical size), constraints (likewise), bounds and the initial guess."""

    def __init__(self):
        self.variables, self.lower, self.upper, self.guess = [], [], [], []
        self.constraints, self.c_lower, self.c_upper = [], [], []

    def variable(self, name, shape, low, high, start, scale=1.0):
        """A (rows, columns) block of variables in physical units."""
        symbol = ca.MX.sym(name, *shape)
        scale = _rows(scale, shape)
        self.variables.append(ca.vec(symbol))
        for store, value in ((self.lower, low), (self.upper, high), (self.guess, start)):
            store.append(_column(_rows(value, shape) / scale))
        return symbol * ca.DM(scale)

    def constrain(self, expression, low=0.0, high=0.0, scale=1.0):
        """low <= expression <= high."""
        shape = expression.shape
        scale = _rows(scale, shape)
        self.constraints.append(ca.vec(expression / ca.DM(scale)))
        for store, value in ((self.c_lower, low), (self.c_upper, high)):
            store.append(_column(_rows(value, shape) / scale))

    def friction(self, tangential, normal, mu, least_normal, scale=1.0):
        """lambda_N >= least_normal and |lambda_T| <= mu lambda_N, at each column."""
        self.constrain(ca.vertcat(*friction_cone(tangential, normal, mu)),
                       [least_normal, -np.inf, -np.inf], CONE_UPPER, scale)


def _inside(low: float, high: float, margin: float) -> tuple[float, float]:
    """[low, high] shrunk at both ends by ``margin`` of its width."""
    width = high - low
    return low + margin * width, high - margin * width


def _rows(value, shape) -> np.ndarray:
    """``value`` broadcast to ``shape``; a 1-D sequence holds one value per row."""
    value = np.asarray(value, dtype=float)
    return np.broadcast_to(value.reshape(-1, 1) if value.ndim == 1 else value, shape)


def _column(array: np.ndarray) -> np.ndarray:
    return array.ravel(order="F")  # the order of ca.vec


@dataclass(frozen=True)
class DesignMember:
    """A plant the design holds its virtual constraints for: a body (``robot``, with the
    controllers' kinematics) on a floor of static friction ``mu_s``."""

    name: str
    robot: Robot
    mu_s: float


def ensemble_members(robot) -> tuple[DesignMember, ...]:
    """The ensemble of ``robot.params.design``, its first ``ensemble_size`` of: the nominal
    plant; the two mass distributions and torso COMs at the ends of the ranges that change
    the zero dynamics the most (a top-heavy body leaning forward, a leg-heavy one leaning
    back); the nominal body on the most slippery floor."""
    from harpy.dynamics.robot import robot_from_urdf_text
    from harpy.dynamics.urdf import urdf_text

    params, design = robot.params, robot.params.design
    error, offset = design.ensemble_mass_error, design.ensemble_com_offset
    members = [DesignMember("nominal", robot, params.limits.mu_s)]
    for name, sign in (("heavy torso, COM forward", 1.0), ("heavy legs, COM back", -1.0)):
        body = replace(params.body, m_T=params.body.m_T * (1 + sign * error),
                       m_h=params.body.m_h * (1 + sign * error),
                       m_k=params.body.m_k * (1 - sign * error))
        body_params = replace(params, body=body)
        text = urdf_text(body_params, torso_com_offset=(sign * offset, 0.0))
        members.append(DesignMember(name, robot_from_urdf_text(text, body_params, name),
                                    params.limits.mu_s))
    members.append(DesignMember("slippery floor", robot, design.ensemble_mu_s))
    return tuple(members[:design.ensemble_size])


class _Shared(NamedTuple):
    """The NLP's variables that every member of the ensemble shares: the virtual
    constraints (and so x_s0's configuration; each member's orbit has its own rates)."""

    alpha: ca.MX
    theta_start: ca.MX
    theta_end: ca.MX


class _Block(NamedTuple):
    """One member's part of the NLP: its cost and the values a gait is made of."""

    cost: ca.MX
    q_e: ca.MX
    v_e: ca.MX
    u: ca.MX
    u_ds: ca.MX
    thrust: ca.MX
    ss_duration: ca.MX


def design_gait(robot, targets: GaitTargets | None = None, verbose: bool = False,
                max_iterations: int = 3000,
                members: tuple[DesignMember, ...] | None = None,
                initial: Gait | None = None) -> Gait:
    """Solve the gait NLP; raise SolverError if IPOPT does not converge. With ``members``
    (``ensemble_members``; the first the nominal plant, whose gait is returned), one set of
    virtual constraints for every member, each with its own periodic orbit (SS, impact and
    DS), all admissible: the zero dynamics the controllers impose are periodic for each
    plant of the ensemble. ``initial``: a gait to start from (of the same nodes). Without
    one, a continuation: the nominal plant's gait without the reserves and the stall margin
    (the thruster's and the torques' whole range) at GUESS_SPEED, from a crouched walk
    guessed by inverse kinematics; the same at the targets' speed; then with the reserves;
    then this design, each from the one before: the tight reserves make the feasible set
    narrow, which IPOPT rarely finds from the guess."""
    started = time.perf_counter()
    targets = targets or GaitTargets()
    reserve = robot.params.design
    without_stall = replace(reserve, stall_margin=0.0)
    relaxed = replace(without_stall, thrust_fraction=1.0, ss_torque_fraction=1.0,
                      ds_torque_fraction=1.0)
    if initial is None:
        stages = ((replace(targets, speed=GUESS_SPEED), relaxed), (targets, relaxed),
                  (targets, without_stall))
        for stage_targets, stage_reserve in dict.fromkeys(stages):
            if (stage_targets, stage_reserve) != (targets, reserve):
                initial = _solve_gait(robot, stage_targets, verbose, max_iterations, None,
                                      initial, stage_reserve)
    gait = _solve_gait(robot, targets, verbose, max_iterations, members, initial, reserve)
    return replace(gait, design={**gait.design, "wall_time_s": time.perf_counter() - started})


def _solve_gait(robot, targets: GaitTargets, verbose: bool, max_iterations: int,
                members: tuple[DesignMember, ...] | None, initial: Gait | None,
                reserve: DesignSettings) -> Gait:
    """``design_gait`` with the margins of ``reserve``."""
    members = members or (DesignMember("nominal", robot, robot.params.limits.mu_s),)
    params = robot.params
    ds_duration = params.double_support.duration
    targets.validate(ds_duration)
    started = time.perf_counter()
    step = targets.step_length
    ss_duration = step / targets.speed - ds_duration
    n, degree = targets.ss_intervals, targets.bezier_degree
    nlp = _Problem()
    m = targets.ds_interval_count(params)
    guess = ((initial is not None and _gait_guess(robot, initial, targets, n, m))
             or _heuristic_guess(robot, targets, n, m, ss_duration))
    shared = _Shared(
        alpha=nlp.variable("alpha", (4, degree + 1), -np.inf, np.inf, guess.alpha),
        theta_start=nlp.variable("theta_start", (1, 1), -step, 0.0, guess.theta[0]),
        theta_end=nlp.variable("theta_end", (1, 1), 0.0, step, guess.theta[1]))
    blocks = [_member_block(nlp, member, shared, targets, guess,
                            ss_duration if k == 0 else None, reserve)
              for k, member in enumerate(members)]
    # The nominal plant's torques, and the others' at a tenth: the ensemble bounds the
    # gait, the nominal cycle sets its cost.
    cost = blocks[0].cost + sum(0.1 * block.cost for block in blocks[1:])

    x = ca.vertcat(*nlp.variables)
    problem = {"x": x, "f": cost, "g": ca.vertcat(*nlp.constraints)}
    # No gradient-based scaling: the NLP is scaled by hand (units, rows divided by h), and
    # IPOPT's factors only slow it down. A trial point whose constraints are NaN (a torso
    # rate divided by a vanishing phase rate) is one IPOPT backs off from: no warning.
    options = {"ipopt.max_iter": max_iterations, "ipopt.tol": 1e-8,
               "show_eval_warnings": verbose,
               "ipopt.print_level": 5 if verbose else 0, "print_time": verbose,
               "ipopt.mu_strategy": "adaptive", "ipopt.nlp_scaling_method": "none",
               "ipopt.sb": "yes"}
    solver = ca.nlpsol("gait", "ipopt", problem, options)
    solution = solver(x0=np.concatenate(nlp.guess), lbx=np.concatenate(nlp.lower),
                      ubx=np.concatenate(nlp.upper), lbg=np.concatenate(nlp.c_lower),
                      ubg=np.concatenate(nlp.c_upper))
    stats = solver.stats()
    wall = time.perf_counter() - started
    if not stats["success"]:
        raise SolverError(f"gait design did not converge: IPOPT says {stats['return_status']}"
                          f" after {stats['iter_count']} iterations ({wall:.1f} s); try another"
                          " step length or speed")
    nominal = blocks[0]
    values = ca.Function("values", [x], [
        shared.alpha, nominal.q_e, nominal.v_e, nominal.u, nominal.u_ds, nominal.thrust,
        ca.vertcat(shared.theta_start, shared.theta_end),
        ca.vertcat(*(block.ss_duration for block in blocks)),
        ca.horzcat(*(block.q_e[:, -1] for block in blocks)),
        ca.horzcat(*(block.v_e[:, -1] for block in blocks))])(solution["x"])
    (alpha_value, ss_q, ss_v, ss_u, ds_u, ds_thrust, theta_range, durations, touchdown_q,
     touchdown_v) = map(np.array, values)
    ss_q, ss_v, ss_u = ss_q.T, ss_v.T, ss_u.T
    h_ss, m = ss_duration / n, ds_u.shape[1]
    ss_times = np.linspace(0.0, ss_duration, n + 1)
    work = np.sum(np.abs(ss_u * ss_v[:, 3:]).sum(axis=1)[:-1] * h_ss)
    cost_of_transport = work / (robot.total_mass() * params.body.gravity * step)
    return Gait(
        bezier=Bezier(alpha_value), theta_start=float(theta_range[0, 0]),
        theta_end=float(theta_range[1, 0]), step_length=step, speed=targets.speed,
        ss_duration=ss_duration, ds_duration=ds_duration, q0=ss_q[0], v0=ss_v[0],
        ds_times=np.arange(m) * (ds_duration / m), ds_u=ds_u.T, ds_thrust=ds_thrust[0],
        ss_times=ss_times, ss_q=ss_q, ss_v=ss_v, ss_u=ss_u,
        params={k: v for k, v in params.to_dict().items() if k in GAIT_SECTIONS},
        design={"cost": float(solution["f"]), "cost_of_transport": float(cost_of_transport),
                "ipopt_iterations": int(stats["iter_count"]), "wall_time_s": wall,
                "ipopt_status": stats["return_status"], "targets": targets.__dict__,
                "reserve": dataclasses.asdict(reserve),
                # Each member's state at touchdown, before its impact (canonical labels):
                # what checks its orbit's impact outside the NLP.
                "members": {member.name: {"mu_s": member.mu_s,
                                          "ss_duration_s": float(duration),
                                          "touchdown_q": q.tolist(), "touchdown_v": v.tolist()}
                            for member, duration, q, v in zip(
                                members, durations.ravel(), touchdown_q.T, touchdown_v.T,
                                strict=True)}})


def _member_block(nlp: _Problem, member: DesignMember, shared: _Shared, targets: GaitTargets,
                  guess: _Guess, ss_duration: float | None, reserve: DesignSettings) -> _Block:
    """One member's SS, impact and DS in the NLP, periodic, through the ``shared`` virtual
    constraints; its SS lasts ``ss_duration`` (the nominal plant's, from the targets) or
    what its own zero dynamics take (a variable). The nominal plant keeps the torque reserve of
    [design]; another member must walk within the plant's torque limit (its errors are
    what the reserve is for), with the nominal's thrust range (a design without the
    thruster is one for every member), friction, joint and stall margins."""
    robot, params = member.robot, member.robot.params
    limits, ds_duration = params.limits, params.double_support.duration
    step = targets.step_length
    n = targets.ss_intervals
    m = targets.ds_interval_count(params)
    h_ds = ds_duration / m
    model = _Model(robot, step, targets.bezier_degree, h_ds)
    alpha, theta_start, theta_end = shared.alpha, shared.theta_start, shared.theta_end
    mu = member.mu_s * reserve.friction_fraction
    f_min = limits.min_normal_force
    torque_ss, torque_ds = (limits.torque_limit * (1.0 if ss_duration is None else fraction)
                            for fraction in (reserve.ss_torque_fraction,
                                             reserve.ds_torque_fraction))
    nominal_duration = targets.step_length / targets.speed - ds_duration
    if ss_duration is None:  # the member's own: within half the nominal either way
        duration = nlp.variable(f"{member.name} ss_duration", (1, 1), 0.5 * nominal_duration,
                                1.5 * nominal_duration, guess.ss_duration)
    else:
        duration = ca.MX(ss_duration)
    h_ss = duration / n

    # Bounds of the SS coordinates [torso, left hip, left knee, right hip, right knee].
    hip_min, hip_max = _inside(limits.hip_min, limits.hip_max, reserve.joint_margin)
    knee_min, knee_max = _inside(limits.knee_min, limits.knee_max, reserve.joint_margin)
    q_low = np.array([-targets.torso_pitch_bound, hip_min, knee_min, hip_min, knee_min])
    q_high = np.array([targets.torso_pitch_bound, hip_max, knee_max, hip_max, knee_max])
    v_bound = min(limits.joint_velocity_limit, targets.joint_speed_bound)

    # SS nodes, one column each: phase s (fixed at both ends), its rates, torso, torques.
    s_low, s_high = np.zeros((1, n + 1)), np.ones((1, n + 1))
    s_high[0, 0], s_low[0, n] = 0.0, 1.0
    s = nlp.variable("s", (1, n + 1), s_low, s_high, guess.s[None, :])
    ds = nlp.variable("ds", (1, n + 1), 0.05, np.inf, guess.ds[None, :])
    dds = nlp.variable("dds", (1, n + 1), -np.inf, np.inf, guess.dds[None, :])
    torso = nlp.variable("torso", (1, n + 1), q_low[0], q_high[0],
                         np.clip(guess.torso, q_low[0], q_high[0])[None, :])
    u = nlp.variable("u", (4, n + 1), -torque_ss, torque_ss,
                     np.clip(guess.u, -torque_ss, torque_ss))
    residual, phase_residual, stance_force, q_e, v_e, swing, swing_velocity, sigma = model.ss(
        s, ds, dds, torso, u, alpha, theta_start, theta_end)
    nlp.constrain(residual)
    nlp.constrain(phase_residual)
    # The stall margin: sigma^2 / 2 (the zero dynamics' energy) stays above the margin's
    # fraction of its start value, sigma > 0 the angular momentum about the stance foot.
    nlp.constrain(sigma - np.sqrt(reserve.stall_margin) * sigma[:, 0], 0.0, np.inf,
                  MOMENTUM_SCALE)
    nlp.friction(stance_force[0, :], stance_force[1, :], mu, f_min)
    nlp.constrain(q_e[3:, :], q_low[1:], q_high[1:])
    nlp.constrain(v_e[2:, :], -v_bound, v_bound)
    inner = np.arange(1, n) / n
    nlp.constrain(swing[1, 1:n], targets.clearance * 16 * (inner**2 * (1 - inner) ** 2)[None, :],
                  np.inf)
    nlp.constrain(_integrate(s[:, :-1], ds[:, :-1], dds[:, :-1], s[:, 1:], ds[:, 1:],
                             dds[:, 1:], h_ss))
    cost = h_ss * (ca.sumsqr(u) - 0.5 * ca.sumsqr(u[:, 0]) - 0.5 * ca.sumsqr(u[:, n]))
    nlp.constrain(swing[:, 0] - ca.DM([-step, 0.0]))
    nlp.constrain(swing_velocity[:, 0])
    nlp.constrain(swing[:, n] - ca.DM([step, 0.0]))
    touchdown = swing_velocity[:, n]
    nlp.constrain(touchdown[1], -np.inf, -targets.touchdown_speed)
    # Inside the wedge between the two directions: v x d_low <= 0 <= v x d_high.
    for angle, low, high in zip(np.radians(targets.touchdown_directions),
                                (-np.inf, 0.0), (0.0, np.inf), strict=True):
        nlp.constrain(np.sin(angle) * touchdown[0] - np.cos(angle) * touchdown[1], low, high)
    # The impact's pre-impact state from a call of its own: through the mapped outputs the
    # Hessian would differentiate all nodes' q_e, v_e in all directions.
    _, _, _, q_minus, v_minus, _, _, _ = model.ss(s[:, n], ds[:, n], dds[:, n], torso[:, n],
                                                   u[:, n], alpha, theta_start, theta_end)
    q_start, v_start = q_e[:, 0], v_e[:, 0]

    # Impact: impulses ordered [stance t, stance n, swing t, swing n] (pre-impact labels).
    # Eq. (3) holds both feet down; that is physical only if the ground pushes both
    # (normal impulse >= the margin) within the friction cone, else the rear foot leaves
    # or a foot slides and there is no double support.
    v_plus = nlp.variable("v_plus", (7, 1), -np.inf, np.inf, guess.v_plus)
    impulse = nlp.variable("impulse", (4, 1), -np.inf, np.inf, guess.impulse, IMPULSE_SCALE)
    nlp.constrain(model.impact(q_minus, v_minus, v_plus, impulse)[0], 0.0, 0.0,
                  [IMPULSE_SCALE] * 7 + [1.0] * 4)
    # The impulse rows stay in N s: IPOPT relaxes inequalities by 1e-8 in the units the NLP
    # sees them, and the optimum moves by 1e-4 in the Bezier coefficients when the relaxation
    # of the rear foot's least impulse (1e-4 N s) changes by 1e-8 N s.
    nlp.friction(impulse[0], impulse[1], mu, targets.impulse_margin)
    nlp.friction(impulse[2], impulse[3], mu, targets.impulse_margin)

    # DS, relabelled: hip relative to the new stance (old swing) foot at the origin, with
    # inputs held over each interval (zero-order hold at the control rate, as the
    # simulator applies them), integrated by RK4 in the minimal coordinates.
    p_low, p_high = np.array([-step, 0.2, q_low[0]]), np.array([step, 0.49, q_high[0]])
    p = nlp.variable("p", (3, m + 1), p_low, p_high,
                     np.clip(guess.p, p_low[:, None], p_high[:, None]))
    dp = nlp.variable("dp", (3, m + 1), -v_bound, v_bound, np.clip(guess.dp, -v_bound, v_bound))
    u_ds = nlp.variable("u_ds", (4, m), -torque_ds, torque_ds,
                        np.clip(guess.u_ds, -torque_ds, torque_ds))
    thrust_low, thrust_high = (bound * reserve.thrust_fraction
                               for bound in (limits.thrust_min, limits.thrust_max))
    thrust = nlp.variable("thrust", (1, m), thrust_low, thrust_high,
                          np.clip(guess.thrust, thrust_low, thrust_high)[None, :])
    stages_guess = np.hstack([np.array(model.ds_stages(guess.p[:, k], guess.dp[:, k],
                                                       guess.u_ds[:, k], guess.thrust[k]))
                              for k in range(m)])
    stages = nlp.variable("stages", (3, 4 * m), -np.inf, np.inf, stages_guess)
    # One RK4 step an interval: stage j of every interval in the columns j, j + 4, ...
    points = []

    def stage(p_stage, dp_stage):
        points.append((p_stage, dp_stage))
        return stages[:, len(points) - 1::4]

    p_next, dp_next = rk4_step(p[:, :m], dp[:, :m], h_ds, stage)
    rear_x = ca.DM(-step)
    residual, forces = model.ds_first_stage(*points[0], stages[:, 0::4], u_ds, thrust, rear_x)
    nlp.constrain(residual)
    # The three later stages of every interval in one map.
    later = [ca.horzcat(*column) for column in zip(*points[1:], strict=True)]
    nlp.constrain(model.ds_stage(*later, ca.horzcat(*(stages[:, j::4] for j in (1, 2, 3))),
                                 ca.repmat(u_ds, 1, 3), ca.repmat(thrust, 1, 3), rear_x)[0])
    nlp.constrain(p[:, 1:] - p_next)
    nlp.constrain(dp[:, 1:] - dp_next)
    nlp.friction(forces[0, :], forces[1, :], mu, f_min)
    nlp.friction(forces[2, :], forces[3, :], mu, f_min)
    # Knees stay off the straight-leg singularity of the inverse kinematics.
    q_ds = model.ds_configuration.map(m + 1)(p)
    knees = [robot.index("left_knee"), robot.index("right_knee")]
    hips = [robot.index("left_hip"), robot.index("right_hip")]
    nlp.constrain(q_ds[knees, :], knee_min, knee_max)
    nlp.constrain(q_ds[hips, :], hip_min, hip_max)
    cost += h_ds * (ca.sumsqr(u_ds) + targets.thrust_weight * ca.sumsqr(thrust))
    nlp.constrain(p[:, 0] - ca.vertcat(q_minus[0] - step, q_minus[1], q_minus[2]))
    nlp.constrain(dp[:, 0] - v_plus[:3])
    nlp.constrain(p[:, m] - q_start[:3])
    nlp.constrain(dp[:, m] - v_start[:3])
    return _Block(cost=cost, q_e=q_e, v_e=v_e, u=u, u_ds=u_ds, thrust=thrust,
                  ss_duration=duration)
