"""The nonlinear DS MPC: the same problem as ``LinearizedMpc``, solved with CasADi + IPOPT
on the DS DAE itself (its minimal-coordinate form, ``DoubleSupportModel``) by multiple
shooting with one RK4 step per sample and the inputs held.

Same cost (tracking of hip x, hip z, torso pitch and rates with the same weights and
terminal weight, input increments), same constraints (input and thrust bounds, friction
cone and normal force with the same margin at both feet, joint limits at the last stage),
same shrinking horizon and the same move blocking. It is the reference the linearised MPC is
tested against.
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from harpy.control.ds_model import DoubleSupportModel
from harpy.control.ds_mpc import JOINTS, TRACKED, DsPredictiveController, DsSample
from harpy.control.gait import Gait
from harpy.control.interface import Command, Measurement
from harpy.dynamics.contact import friction_cone
from harpy.dynamics.robot import CANONICAL_SWING
from harpy.params import MpcSettings


class NonlinearMpc(DsPredictiveController):
    """DS controller: CasADi NMPC (IPOPT), one NLP per horizon length, warm-started."""

    def __init__(self, robot, gait: Gait, settings: MpcSettings | None = None,
                 use_thrust: bool = True, model: DoubleSupportModel | None = None):
        super().__init__(robot, gait, settings, use_thrust)
        self.model = model or DoubleSupportModel(robot)
        # One shooting interval as a compiled-once SX function; every horizon's NLP calls it
        # (building each NLP by expanding the whole horizon took about 2 s per horizon).
        p, dp = ca.SX.sym("p", 3), ca.SX.sym("dp", 3)
        u, thrust, rear_x = ca.SX.sym("u", 4), ca.SX.sym("thrust"), ca.SX.sym("rear_x")
        _, forces, q, _ = self.model.dynamics(p, dp, u, thrust, rear_x)
        p_next, dp_next = self.model.rk4(p, dp, u, thrust, rear_x, self.problem.dt)
        self._stage = ca.Function("ds_stage", [p, dp, u, thrust, rear_x],
                                  [p_next, dp_next, forces, q])
        self._solvers: dict[int, tuple] = {}
        self._warm: dict[int, dict] = {}
        self.rear_x = 0.0

    def _solver(self, N: int):
        """The NLP of horizon N: parameters [x0 (6), eta_prev (5), refs (6N), weights (6N),
        rear_x]; variables [X_0..X_N (6 each), then the input blocks (5 each)]."""
        if N in self._solvers:
            return self._solvers[N]
        problem = self.problem
        blocks, n_blocks = problem.stage_blocks(N), problem.block_count(N)
        X = ca.MX.sym("X", 6, N + 1)
        U = ca.MX.sym("U", 5, n_blocks)
        parameters = ca.MX.sym("parameters", 6 + 5 + 12 * N + 1)
        x0, previous = parameters[:6], parameters[6:11]
        references = ca.reshape(parameters[11:11 + 6 * N], 6, N)
        weights = ca.reshape(parameters[11 + 6 * N:11 + 12 * N], 6, N)
        rear_x = parameters[-1]
        cost, constraints, low, high = 0, [X[:, 0] - x0], [np.zeros(6)], [np.zeros(6)]
        last = previous
        for j in range(N):
            p, dp = X[:3, j], X[3:, j]
            eta = U[:, int(blocks[j])]
            u, thrust = eta[:4], eta[4]
            p_next, dp_next, forces, _ = self._stage(p, dp, u, thrust, rear_x)
            for t, n in ((forces[0], forces[1]), (forces[2], forces[3])):
                constraints += friction_cone(t, n, problem.mu)
                low.append(problem.cone_lower)
                high.append(problem.cone_upper)
            constraints.append(X[:, j + 1] - ca.vertcat(p_next, dp_next))
            low.append(np.zeros(6))
            high.append(np.zeros(6))
            error = X[:, j + 1] - references[:, j]
            increment = eta - last
            cost += ca.sumsqr(ca.sqrt(weights[:, j]) * error) \
                + ca.sumsqr(np.sqrt(problem.increment_weights) * increment) \
                + 1e-8 * ca.sumsqr(eta)
            last = eta
        _, _, _, q_end = self._stage(X[:3, N], X[3:, N], last[:4], last[4], rear_x)
        constraints.append(ca.vertcat(*[q_end[i] for i in JOINTS.tolist()]))
        low.append(problem.joint_low)
        high.append(problem.joint_high)
        variables = ca.vertcat(ca.vec(X), ca.vec(U))
        nlp = {"x": variables, "p": parameters, "f": cost, "g": ca.vertcat(*constraints)}
        solver = ca.nlpsol(f"ds_nmpc_{N}", "ipopt", nlp, {
            "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.tol": 1e-9, "ipopt.max_iter": 200,
            "ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-5,
            "ipopt.warm_start_bound_push": 1e-9, "ipopt.warm_start_mult_bound_push": 1e-9})
        bounds_low = np.concatenate([np.full(6 * (N + 1), -np.inf),
                                     np.tile(problem.input_low, n_blocks)])
        bounds_high = np.concatenate([np.full(6 * (N + 1), np.inf),
                                      np.tile(problem.input_high, n_blocks)])
        self._solvers[N] = (solver, np.concatenate(low), np.concatenate(high), bounds_low,
                            bounds_high)
        return self._solvers[N]

    def reset(self) -> None:
        """IPOPT starts from the inputs held: the warm starts were an earlier walk's."""
        self._warm.clear()

    def start(self, t: float, measurement: Measurement) -> None:
        super().start(t, measurement)
        self.rear_x = float(self.robot.foot_position(measurement.q, CANONICAL_SWING)[0])

    def control(self, t: float, measurement: Measurement) -> Command:
        started = time.perf_counter()
        q, v = measurement.q, measurement.v
        problem = self.problem
        k = round(t / problem.dt)
        N = problem.stage_count(k)
        solver, g_low, g_high, x_low, x_high = self._solver(N)
        weights, fraction = problem.stage_weights(k)
        x0 = np.concatenate([q, v])[TRACKED]
        parameters = np.concatenate([x0, self.previous_input, self.references(fraction).ravel(),
                                     weights, [self.rear_x]])
        # Warm start from this horizon's last solution (the previous DS phase), multipliers
        # included, so that IPOPT starts near the optimum with a small barrier parameter.
        warm = self._warm.get(N)
        if warm is None:
            guess = {"x0": np.concatenate([np.tile(x0, N + 1),
                                           np.tile(self.previous_input, problem.block_count(N))])}
        else:
            guess = {"x0": warm["x"], "lam_x0": warm["lam_x"], "lam_g0": warm["lam_g"]}
        solution = solver(p=parameters, lbg=g_low, ubg=g_high, lbx=x_low, ubx=x_high, **guess)
        values = np.array(solution["x"]).ravel()
        fallback = (None if solver.stats()["success"]
                    else f"ipopt: {solver.stats()['return_status']}")
        self._warm[N] = {key: solution[key] for key in ("x", "lam_x", "lam_g")}
        eta = problem.command(values[6 * (N + 1):6 * (N + 1) + 5])
        self.previous_input = eta.copy()
        elapsed = (time.perf_counter() - started) * 1e6
        self.stats.record(elapsed, elapsed, fallback)
        return Command(eta[:4].copy(), float(eta[4]), DsSample(elapsed, fallback))
