"""Predictive control of the double-support phase with the thruster (section II-F, eq. 15).

At every sample (1 kHz) the DS dynamics (eq. 6 with the damping of eq. 5) are linearised
at the current state and the last input with Pinocchio's analytical derivatives, and
discretised over the horizon with the acceleration held over each sample (the inputs are
held: q+ = q + dt v + dt^2 / 2 a, v+ = v + dt a). The inputs eta = [u (4), F_th] of the
horizon are the decision variables of a dense QP (states eliminated by prediction), held
over ``input_block`` samples each (move blocking: eta_j = eta_{floor(j / block)}):

    min  sum_j |S x_j - r_j|^2_Q(j) + sum_j |eta_j - eta_{j-1}|^2_R + eps |eta|^2
    s.t. |u| <= torque limit, thrust_min <= F_th <= thrust_max,
         lambda_N >= lambda_min and |lambda_T| <= mu_s lambda_N at both feet (lambda
         linearised in state and input), joint limits on the horizon's last configuration
         (the joints start inside their box and move along a nearly straight path over
         at most 10 ms, so both ends inside keeps the path inside: the box is convex).

S picks the six coordinates that fix a DS state given the feet (hip x, hip z, torso pitch
and their rates); Q is diag(1/scale^2), times ``terminal_weight`` at the end of DS. The
reference r runs linearly from the relabelled post-impact state to x_s0 over the DS.

Fallback, counted and reported: if the QP is infeasible or the solver fails, the state
constraints are softened (slacks with a large penalty) and the QP solved again; if that
fails too, the next input of the previous plan is applied (the nominal input if none).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import NamedTuple

import casadi as ca
import numpy as np
import proxsuite

from harpy.control.gait import Gait
from harpy.control.interface import Command, Measurement
from harpy.dynamics.contact import CONE_UPPER, friction_cone
from harpy.dynamics.kernel import KernelSymbols
from harpy.dynamics.robot import (
    ACTUATED_JOINT_NAMES,
    BASE_COORDINATES,
    COORDINATE_NAMES,
)
from harpy.dynamics.symbolic import solve_kkt
from harpy.errors import unknown_name
from harpy.params import MpcSettings

_BASE = [COORDINATE_NAMES.index(name) for name in BASE_COORDINATES]
# Rows of the 14-dim DS state [q; v] that the tracking cost sees: hip x, hip z, torso pitch
# and their rates.
TRACKED = np.array(_BASE + [len(COORDINATE_NAMES) + i for i in _BASE])
JOINTS = np.array([COORDINATE_NAMES.index(name) for name in ACTUATED_JOINT_NAMES])  # in q
N_INPUTS = 5


def state_scales(settings: MpcSettings) -> np.ndarray:
    """Scales of (hip x, hip z, torso pitch, their rates): m, m, rad, m/s, m/s, rad/s."""
    return np.array([settings.scale_position, settings.scale_position, settings.scale_angle,
                     settings.scale_velocity, settings.scale_velocity, settings.scale_rate])


def state_distance(q: np.ndarray, v: np.ndarray, q_ref: np.ndarray, v_ref: np.ndarray,
                   settings: MpcSettings) -> float:
    """sqrt(sum(((x - x_ref) / scale)^2)) over the tracked coordinates: 1 = one scale."""
    error = np.concatenate([q, v])[TRACKED] - np.concatenate([q_ref, v_ref])[TRACKED]
    return float(np.linalg.norm(error / state_scales(settings)))


@dataclass
class MpcStats:
    """Per-sample timing (us) and outcome of the DS controller over one or many phases."""

    step_us: list[float] = field(default_factory=list)
    solve_us: list[float] = field(default_factory=list)
    fallbacks: list[str] = field(default_factory=list)   # one entry per fallback sample

    def record(self, step_us: float, solve_us: float, fallback: str | None) -> None:
        self.step_us.append(step_us)
        self.solve_us.append(solve_us)
        if fallback is not None:
            self.fallbacks.append(fallback)

    def summary(self) -> dict[str, float]:
        steps = np.array(self.step_us) if self.step_us else np.array([math.nan])
        return {"mpc_step_us_median": float(np.median(steps)),
                "mpc_step_us_max": float(np.max(steps)),
                "mpc_fallbacks": len(self.fallbacks)}


def command(eta: np.ndarray, low: np.ndarray, high: np.ndarray, resolution: float
            ) -> np.ndarray:
    """The input actually applied: inside its bounds exactly (solvers meet them only to
    their tolerance) and quantised to the command resolution. The quantisation also makes
    runs repeatable: ProxSuite's AVX-512 kernels return the same QP's solution with
    last-bit differences from run to run (Eigen's vector loops depend on where each array
    sits in memory), far below the resolution."""
    # np.minimum and np.maximum: np.clip's Python wrapper costs more than the arithmetic.
    return np.minimum(np.maximum(np.round(eta / resolution) * resolution, low), high)


class _ProxQp:
    """One ProxSuite dense QP object of fixed size, warm-started from its last solution."""

    def __init__(self, n: int, n_in: int):
        # PrimalDualLDLT: measured twice as fast here as the automatic choice.
        self.qp = proxsuite.proxqp.dense.QP(
            n, 0, n_in, True, dense_backend=proxsuite.proxqp.dense.DenseBackend.PrimalDualLDLT)
        self.qp.settings.eps_abs = 1e-5
        self.qp.settings.eps_rel = 0.0
        # Primal and dual residuals alone pass warm-started multipliers of the wrong active
        # set: plans up to 0.25 N m from the optimum were returned as solved. The duality gap
        # test rejects them (measured: inputs within 4e-6 of a 1e-12 solve).
        self.qp.settings.check_duality_gap = True
        self.qp.settings.eps_duality_gap_abs = 1e-8
        self.qp.settings.eps_duality_gap_rel = 0.0
        self.qp.settings.initial_guess = (
            proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
        self.qp.settings.max_iter = 200
        # The default infeasibility test fires on warm-started, unpreconditioned problems
        # that OSQP solves: only declare infeasibility on a much clearer certificate.
        self.qp.settings.eps_primal_inf = 1e-12
        self.qp.settings.eps_dual_inf = 1e-12
        self.initialised = False

    def solve(self, H, g, C, lower, upper, box_lower, box_upper) -> np.ndarray | None:
        # No Ruiz preconditioner: it would have to be recomputed at every sample as H
        # changes, which doubles the solve time; the cost is in its own units (scales).
        if self.initialised:
            self.qp.update(H, g, None, None, C, lower, upper, box_lower, box_upper)
        else:
            self.qp.init(H, g, None, None, C, lower, upper, box_lower, box_upper,
                         compute_preconditioner=False)
            self.initialised = True
        self.qp.solve()
        if self.qp.results.info.status != proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED:
            return None
        return self.qp.results.x.copy()


class _Osqp:
    """The same QP solved by OSQP (for the benchmark's comparison)."""

    def __init__(self, n: int, n_in: int):
        import osqp
        import scipy.sparse as sparse

        self._osqp, self._sparse = osqp, sparse
        self.n = n
        self.solver = None

    def solve(self, H, g, C, lower, upper, box_lower, box_upper) -> np.ndarray | None:
        sparse = self._sparse
        A = sparse.csc_matrix(np.vstack([C, np.eye(self.n)]))
        P = sparse.csc_matrix(np.triu(H))
        low = np.concatenate([lower, box_lower])
        high = np.concatenate([upper, box_upper])
        if self.solver is None:
            self.solver = self._osqp.OSQP()
            self.solver.setup(P, g, A, low, high, verbose=False, eps_abs=1e-7, eps_rel=1e-7,
                              polish=False, warm_starting=True)
        else:
            self.solver.update(q=g, l=low, u=high, Px=sparse.triu(P).data, Ax=A.data)
        result = self.solver.solve()
        if result.info.status_val not in (1, 2):  # solved, solved inaccurate
            return None
        return np.asarray(result.x)


class DsLinearisation:
    """``linearisation(q, v, eta) -> (z, jacobian)``: z = [a (7); forces (4)] of eq. (6) with
    its damping and d z / d(q, v, u, thrust), (11, 19), as ``Robot.double_support_derivatives``
    gives them, in one kernel evaluation (``harpy.dynamics.kernel``) on the transcription of
    the same model: the KKT system solved symbolically and differentiated by the implicit
    function theorem, dz/dx = -K^-1 dr/dx for the residual r(x, z) = 0 of eq. (6)."""

    def __init__(self, robot):
        damping = robot.params.double_support.damping
        self.inertia = robot.inertia
        self.kernel = robot.kernel(("ds_linearisation", damping),
                                   lambda: self._symbols(robot, damping))

    @staticmethod
    def _symbols(robot, damping: float) -> KernelSymbols:
        sym = robot.symbolic()
        q, v = ca.SX.sym("q", 7), ca.SX.sym("v", 7)
        u, thrust = ca.SX.sym("u", 4), ca.SX.sym("thrust")
        a, forces = ca.SX.sym("a", 7), ca.SX.sym("forces", 4)
        tau = ca.DM(robot.actuation_matrix()) @ u + sym.thrust_map(q) * thrust
        residual = sym.double_support_residual(q, v, tau, a, forces, damping)
        unknowns, x = ca.vertcat(a, forces), ca.vertcat(q, v, u, thrust)
        solution = sym.double_support(q, v, tau, damping)
        # The residual's Jacobian in the unknowns is [M -J^T; J 0].
        d_residual = ca.substitute(ca.jacobian(residual, x), unknowns, solution)
        jacobian = ca.vertcat(*solve_kkt(sym.mass_matrix(q), sym.foot_rows(q),
                                         -d_residual[:7, :], -d_residual[7:, :]))
        return KernelSymbols([q, v, u, thrust, sym.inertia], [solution, jacobian],
                             ["q", "v", "u", "thrust", "inertia"], ["z", "jacobian"])

    def __call__(self, q: np.ndarray, v: np.ndarray, eta: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        return self.kernel(q, v, eta[:4], eta[4], self.inertia)


class DsProblem:
    """What both DS controllers optimise (eq. 15): the weights, bounds and constraint data,
    the shrinking horizon and the reference, from the parameters and the gait."""

    def __init__(self, robot, gait: Gait, settings: MpcSettings, use_thrust: bool):
        limits = robot.params.limits
        self.settings = settings
        self.dt = robot.params.control.period
        self.horizon = int(settings.horizon)
        self.input_block = int(settings.input_block)
        self.ds_samples = round(gait.ds_duration / self.dt)
        self.x_s0 = np.concatenate([gait.q0, gait.v0])[TRACKED]
        self.weights = 1.0 / state_scales(settings) ** 2
        thrust = (limits.thrust_min, limits.thrust_max) if use_thrust else (0.0, 0.0)
        self.input_low = np.array([-limits.torque_limit] * 4 + [thrust[0]])
        self.input_high = np.array([limits.torque_limit] * 4 + [thrust[1]])
        increments = np.array([settings.torque_increment_scale] * 4
                              + [settings.thrust_increment_scale])
        self.increment_weights = 1.0 / increments**2
        # Both controllers plan inside the cone by a margin: the linearised forces err by
        # O(dt^2), and the NMPC's sampled forces miss what happens between samples.
        self.mu = limits.mu_s * settings.friction_margin
        self.min_force = 2.0 * limits.min_normal_force
        # Bounds of the friction_cone rows of one foot.
        self.cone_lower = np.array([self.min_force, -np.inf, -np.inf])
        self.cone_upper = np.array(CONE_UPPER)
        self.joint_low = np.array([limits.hip_min, limits.knee_min] * 2)
        self.joint_high = np.array([limits.hip_max, limits.knee_max] * 2)
        self._weights_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def stage_count(self, k: int) -> int:
        """The horizon from DS sample k: shrinking to the end of DS."""
        return max(1, min(self.horizon, self.ds_samples - k))

    def stage_blocks(self, N: int) -> np.ndarray:
        """The input block that each of the N stages applies (move blocking)."""
        return np.arange(N) // self.input_block

    def block_count(self, N: int) -> int:
        """The number of input blocks over N stages: the plan's free inputs."""
        return -(-N // self.input_block)

    def stage_weights(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Tracking weights of stages 1..N from sample k, flattened (the terminal weight on
        the last DS sample), and the reference fraction of each stage (N, 1)."""
        cached = self._weights_cache.get(k)
        if cached is None:
            N = self.stage_count(k)
            samples = k + np.arange(1, N + 1)
            weights = np.tile(self.weights, (N, 1))
            weights[samples == self.ds_samples] *= self.settings.terminal_weight
            fraction = np.minimum(samples / self.ds_samples, 1.0)[:, None]
            cached = self._weights_cache[k] = (weights.ravel(), fraction)
        return cached

    def command(self, eta: np.ndarray) -> np.ndarray:
        return command(eta, self.input_low, self.input_high, self.settings.input_resolution)


class DsSample(NamedTuple):
    """A DS controller's record of one sample (``Command.diagnostics``)."""

    step_us: float          # the sample's computing time, us (nan: an open-loop controller)
    fallback: str | None    # why the plan is not the QP's optimum, if it is not


class NominalDsController:
    """The gait's nominal DS inputs, open loop (held, as the gait design assumed)."""

    def __init__(self, gait: Gait):
        self.gait = gait

    def reset(self) -> None:
        """Open loop: nothing to forget."""

    def use_gait(self, gait: Gait) -> None:
        self.gait = gait

    def start(self, t: float, measurement: Measurement) -> None:
        pass

    def control(self, t: float, measurement: Measurement) -> Command:
        u, thrust = self.gait.nominal_ds_input(t)
        return Command(u, thrust, DsSample(math.nan, None))


class DsPredictiveController(ABC):
    """What the two MPCs share: ``start`` a DS phase from the relabelled post-impact
    measurement (canonical labels, stance foot at the origin), then ``control`` at each
    sample, ``t`` the time since the impact; ``reset`` before a walk forgets the solver's
    warm starts."""

    def __init__(self, robot, gait: Gait, settings: MpcSettings | None, use_thrust: bool):
        self.robot, self.gait = robot, gait
        self.settings = settings or robot.params.mpc
        self.use_thrust = use_thrust
        self.problem = DsProblem(robot, gait, self.settings, use_thrust)
        self.stats = MpcStats()
        self.start_state: np.ndarray | None = None
        self.previous_input: np.ndarray | None = None

    @abstractmethod
    def reset(self) -> None: ...

    def use_gait(self, gait: Gait) -> None:
        """Steer to ``gait``'s x_s0 from the next DS phase on (a gait of the same DS)."""
        self.gait = gait
        self.problem.x_s0 = np.concatenate([gait.q0, gait.v0])[TRACKED]

    def start(self, t: float, measurement: Measurement) -> None:
        self.start_state = np.concatenate([measurement.q, measurement.v])[TRACKED]
        u, thrust = self.gait.nominal_ds_input(0.0)
        self.previous_input = np.concatenate([u, [thrust if self.use_thrust else 0.0]])

    def references(self, fraction: np.ndarray) -> np.ndarray:
        """r_d at the stages: linear from the post-impact state to x_s0 over the DS."""
        return self.start_state + fraction * (self.problem.x_s0 - self.start_state)


class _Horizon:
    """The constant matrices and the (reused, warm-started) QP objects of one horizon N."""

    def __init__(self, problem: DsProblem, N: int, solver: type):
        n = N_INPUTS
        self.N = N
        n_blocks = problem.block_count(N)
        # The stages' inputs from the blocks' (n N x n n_blocks, ones and zeros).
        self.stage_block = np.eye(n_blocks)[problem.stage_blocks(N)]  # (N, n_blocks), one-hot
        self.expand = np.kron(self.stage_block, np.eye(n))
        self.n_variables, self.n_constraints = n * n_blocks, 6 * N + 4
        self.box_lower = np.tile(problem.input_low, n_blocks)
        self.box_upper = np.tile(problem.input_high, n_blocks)
        r_weights = np.tile(problem.increment_weights, N)
        difference = (np.eye(n * N) - np.eye(n * N, k=-n)) @ self.expand
        self.increment_hessian = difference.T @ (r_weights[:, None] * difference) \
            + 1e-8 * self.expand.T @ self.expand
        self.increment_gradient = -(difference.T * r_weights)[:, :n]  # times eta_{-1}
        self.force_low = np.tile(problem.cone_lower, 2 * N)
        self.force_high = np.tile(problem.cone_upper, 2 * N)
        self.C = np.empty((self.n_constraints, self.n_variables))
        self.lower, self.upper = np.empty(self.n_constraints), np.empty(self.n_constraints)
        # Per stage j and input block b: S_{j-s} - S_{j-min(e, j)} of ``build`` as a selection
        # of the cumulative powers S_0..S_N, +1 and -1 (nothing where they are the same):
        # j minus the block's first stage s and j minus its end e, floored at 0.
        first = np.arange(n_blocks) * problem.input_block
        end = np.minimum(first + problem.input_block, N)
        stage = np.arange(N + 1)[:, None]
        block = np.arange(n_blocks)[None, :]
        self.block_moves = np.zeros((N + 1, n_blocks, N + 1))
        np.add.at(self.block_moves, (stage, block, np.maximum(stage - first, 0)), 1.0)
        np.add.at(self.block_moves, (stage, block, np.maximum(stage - end, 0)), -1.0)
        self.block_moves = self.block_moves.reshape((N + 1) * n_blocks, N + 1)
        self._backend = solver
        self.new_solvers()

    def new_solvers(self) -> None:
        """QP objects with nothing to warm-start from."""
        self.qp = self._backend(self.n_variables, self.n_constraints)
        self.soft_qp = _ProxQp(self.n_variables + self.n_constraints, 2 * self.n_constraints)


class LinearizedMpc(DsPredictiveController):
    """The default DS controller: the linearised MPC on ProxSuite (``solver="osqp"`` for
    the benchmark). ``use_thrust=False`` forces the thrust to zero.

    The horizon shrinks to the end of DS (``min(horizon, samples left)``): stages past the
    DS end would have nothing to track. One QP object per horizon length is kept and
    warm-started from its last solution, so each is reused from one DS phase to the next
    within a walk (``reset`` starts them cold for the next walk).
    """

    def __init__(self, robot, gait: Gait, settings: MpcSettings | None = None,
                 use_thrust: bool = True, solver: str = "proxsuite"):
        super().__init__(robot, gait, settings, use_thrust)
        problem = self.problem
        self.dt, self.horizon = problem.dt, problem.horizon
        self.linearisation = DsLinearisation(robot)
        # The friction_cone rows of both feet on lambda = [left t, left n, right t, right n].
        unit = np.eye(4)
        self.force_rows = np.array([*friction_cone(unit[0], unit[1], problem.mu),
                                    *friction_cone(unit[2], unit[3], problem.mu)])
        backends = {"proxsuite": _ProxQp, "osqp": _Osqp}
        if solver not in backends:
            raise unknown_name("QP solver", solver, tuple(backends))
        backend = backends[solver]
        self._horizons = {N: _Horizon(problem, N, backend)
                          for N in range(1, self.horizon + 1)}
        # Rows of the prediction [x; 1; eta] of ``build`` that the QP sees: tracked (6), force
        # rows (6, set per sample), joints (4).
        self._outputs = np.zeros((16, 14 + 1 + N_INPUTS))
        self._outputs[np.arange(6), TRACKED] = 1.0
        self._outputs[np.arange(12, 16), JOINTS] = 1.0
        # x+ = A_base x + A_gain a: q+ = q + dt v + dt^2 / 2 a, v+ = v + dt a.
        self._A_base = np.eye(14)
        self._A_base[:7, 7:] = self.dt * np.eye(7)
        self._A_gain = np.vstack([0.5 * self.dt**2 * np.eye(7), self.dt * np.eye(7)])
        # One sample of [x; 1; eta]: [[A, c, B], [0, I]], its top rows set per sample.
        self._transition = np.eye(14 + 1 + N_INPUTS)
        self.previous_plan: np.ndarray | None = None

    # ----------------------------------------------------------------- Controller
    def reset(self) -> None:
        """The QPs start cold: their warm starts were an earlier walk's."""
        for horizon in self._horizons.values():
            horizon.new_solvers()

    def start(self, t: float, measurement: Measurement) -> None:
        super().start(t, measurement)
        self.previous_plan = None

    def control(self, t: float, measurement: Measurement) -> Command:
        started = time.perf_counter()
        q, v = measurement.q, measurement.v
        k = round(t / self.dt)
        horizon = self._horizons[self.problem.stage_count(k)]
        H, g, C, lower, upper = self.build(k, q, v)
        solve_started = time.perf_counter()
        blocks = horizon.qp.solve(H, g, C, lower, upper, horizon.box_lower, horizon.box_upper)
        fallback = None
        if blocks is None:
            blocks = self._soft_solve(horizon, H, g, C, lower, upper)
            fallback = "softened constraints" if blocks is not None else "previous plan"
        if blocks is not None:
            plan = horizon.expand @ blocks  # the input of every stage
        else:
            plan = (self.previous_plan[N_INPUTS:] if self.previous_plan is not None
                    and len(self.previous_plan) > N_INPUTS else self.previous_input)
        done = time.perf_counter()
        step_us = (done - started) * 1e6
        self.stats.record(step_us, (done - solve_started) * 1e6, fallback)
        self.previous_plan = plan
        self.previous_input = self.problem.command(plan[:N_INPUTS])
        return Command(self.previous_input[:4].copy(), float(self.previous_input[4]),
                       DsSample(step_us, fallback))

    # ----------------------------------------------------------------- the QP
    def build(self, k: int, q: np.ndarray, v: np.ndarray):
        """H, g, C, lower, upper of the dense QP at sample k of the DS (boxes are fixed)."""
        n = N_INPUTS
        horizon = self._horizons[self.problem.stage_count(k)]
        N, n_variables = horizon.N, horizon.n_variables
        eta_bar = self.previous_input
        # The linearisation about (q, v, eta_bar): [a; lambda] = J [x; eta] + affine.
        z, J = self.linearisation(q, v, eta_bar)                   # (11,), (11, 19)
        x_bar = np.concatenate((q, v))
        affine = z - J @ np.concatenate((x_bar, eta_bar))
        # One sample with the acceleration held: x+ = A x + B eta + c.
        AB = self._A_gain @ J[:7]                                  # (14, 19)
        transition = self._transition                              # [[A, c, B], [0, I]]
        np.add(self._A_base, AB[:, :14], out=transition[:14, :14])
        transition[:14, 14] = self._A_gain @ affine[:7]
        transition[:14, 15:] = AB[:, 14:]

        # Prediction X_j = P_j + G_j eta (j = 0..N), eta the input blocks. With
        # S_m = sum_{i<m} A^i B, a block of stages [s, e) moves X_j by S_{j-s} - S_{j-min(e, j)};
        # W[j] = [P_j, S_j; 0, I] runs W[j+1] = transition W[j].
        W = np.empty((N + 1, 14 + 1 + n, 1 + n))
        W[0] = transition[:, 14:]
        W[0, :14] = 0.0
        W[0, :14, 0] = x_bar
        for j in range(N):
            np.matmul(transition, W[j], out=W[j + 1])
        # What the QP sees of each X_j: tracked coordinates (6), the force-constraint rows'
        # state part (6), the joints (4); Y_j = P^Y_j + G^Y_j eta.
        force_rows = self.force_rows @ J[7:]                       # (6, 19)
        self._outputs[6:12, :14] = force_rows[:, :14]
        Y = self._outputs @ W                                      # (N + 1, 16, 1 + n)
        P_Y = Y[:, :, 0]
        moves = (horizon.block_moves @ Y.reshape(N + 1, -1)).reshape(N + 1, -1, 16, 1 + n)
        G_Y = moves[..., 1:].transpose(0, 2, 1, 3).reshape(N + 1, 16, n_variables)

        # Tracking cost on stages 1..N, the terminal weight on the last DS sample.
        tracked_G = G_Y[1:, :6].reshape(6 * N, n_variables)
        weights, fraction = self.problem.stage_weights(k)
        residual = (P_Y[1:, :6] - self.references(fraction)).ravel()
        H = tracked_G.T @ (weights[:, None] * tracked_G) + horizon.increment_hessian
        g = tracked_G.T @ (weights * residual) + horizon.increment_gradient @ eta_bar

        # Forces at stages 0..N-1 with that stage's input (its block's, entering directly);
        # joint limits on the last stage.
        C, lower, upper = horizon.C, horizon.lower, horizon.upper
        np.add(G_Y[:N, 6:12].reshape(N, 6, -1, n),
               horizon.stage_block[:, None, :, None] * force_rows[None, :, None, 14:],
               out=C[:6 * N].reshape(N, 6, -1, n))
        bias = (P_Y[:N, 6:12] + self.force_rows @ affine[7:]).ravel()
        np.subtract(horizon.force_low, bias, out=lower[:6 * N])
        np.subtract(horizon.force_high, bias, out=upper[:6 * N])
        C[6 * N:] = G_Y[N, 12:]
        np.subtract(self.problem.joint_low, P_Y[N, 12:], out=lower[6 * N:])
        np.subtract(self.problem.joint_high, P_Y[N, 12:], out=upper[6 * N:])
        return H, g, C, lower, upper

    def _soft_solve(self, horizon: _Horizon, H, g, C, lower, upper) -> np.ndarray | None:
        """The QP with every state constraint softened by a penalised slack s >= 0:
        lower - s <= C eta <= upper + s."""
        n, m = horizon.n_variables, horizon.n_constraints
        penalty = self.settings.slack_penalty
        H_soft = np.zeros((n + m, n + m))
        H_soft[:n, :n] = H
        H_soft[n:, n:] = penalty * np.eye(m)
        g_soft = np.concatenate([g, penalty * np.ones(m)])
        C_soft = np.block([[C, np.eye(m)], [C, -np.eye(m)]])
        big = 1e20
        lower_soft = np.concatenate([np.maximum(lower, -big), np.full(m, -big)])
        upper_soft = np.concatenate([np.full(m, big), np.minimum(upper, big)])
        box_lower = np.concatenate([horizon.box_lower, np.zeros(m)])
        box_upper = np.concatenate([horizon.box_upper, np.full(m, big)])
        solution = horizon.soft_qp.solve(H_soft, g_soft, C_soft, lower_soft, upper_soft,
                                         box_lower, box_upper)
        return None if solution is None else solution[:n]
