"""The DS predictive controllers: feasibility on the true dynamics, the QP against the
NMPC, the fallback path, and the reduction of a post-impact deviation."""

import dataclasses

import numpy as np
import pytest

import harpy
from harpy.control.ds_mpc import JOINTS, TRACKED, LinearizedMpc, state_distance
from harpy.control.ds_nmpc import NonlinearMpc
from harpy.control.gait import load_gait
from harpy.control.hzd import HzdController
from harpy.control.interface import Measurement
from harpy.params import Parameters
from harpy.sim.hybrid import FallError, HybridSimulator
from harpy.sim.scenarios import nominal_post_impact, perturbed_post_impact


@pytest.fixture(scope="module")
def gait():
    return load_gait()


def ds_phase(robot, gait, controller, q, v):
    simulator = HybridSimulator(robot, gait, HzdController(robot, gait), controller)
    return simulator.double_support_phase(q, v)


def assert_feasible(robot, log):
    """Friction cone and positive normal force at every DS sample, the forces computed by
    the true nonlinear DS dynamics (the simulator's double_support call)."""
    forces = log.arrays()["forces"][np.array(log.phase) == 1]
    mu = robot.params.limits.mu_s
    for left_t, left_n, right_t, right_n in forces:
        assert left_n > 0 and right_n > 0
        assert abs(left_t) <= mu * left_n and abs(right_t) <= mu * right_n


def test_walk_with_the_mpc_keeps_every_ds_sample_feasible(robot, gait):
    controller = LinearizedMpc(robot, gait)
    log = HybridSimulator(robot, gait, HzdController(robot, gait), controller).run(4)
    assert not log.fell, log.fall_reason
    assert_feasible(robot, log)
    assert controller.stats.summary()["mpc_fallbacks"] == 0
    for report in log.steps:
        assert report.invariance_error < report.post_impact_error
        assert report.peak_thrust <= robot.params.limits.thrust_max


@pytest.mark.parametrize("perturbation", [dict(hip_velocity=(0.1, 0.0)),
                                          dict(torso_rate=2.0),
                                          dict(hip_velocity=(0.0, -0.1))])
def test_ds_reduces_a_perturbed_post_impact_deviation(robot, gait, perturbation):
    q, v = perturbed_post_impact(robot, gait, **perturbation)
    q_end, _, report, log = ds_phase(robot, gait, LinearizedMpc(robot, gait), q, v)
    assert_feasible(robot, log)
    assert report.invariance_error < 0.15 * report.post_impact_error
    # The feet stayed where they were.
    for foot in robot.feet:
        np.testing.assert_allclose(robot.foot_position(q_end, foot),
                                   robot.foot_position(q, foot), atol=1e-10)


@pytest.mark.parametrize(("input_block", "input_tolerance"), [(1, (0.01, 0.05)),
                                                            (5, (0.05, 0.1))])
def test_linearised_mpc_agrees_with_the_nmpc(robot, gait, input_block, input_tolerance):
    """Same problem, two solvers: on a perturbed post-impact state the DS end states agree
    to 0.05 of a tracking scale. The first inputs agree to
    0.01 N m and 0.05 N with one input per sample; a 5-sample block holds the linearisation
    made at its first sample for 5 ms, so its inputs agree to 0.05 N m and 0.1 N."""
    settings = dataclasses.replace(robot.params.mpc, input_block=input_block)
    q, v = perturbed_post_impact(robot, gait, hip_velocity=(0.05, 0.0))
    qp, nmpc = LinearizedMpc(robot, gait, settings), NonlinearMpc(robot, gait, settings)
    end_qp = ds_phase(robot, gait, qp, q, v)
    end_nmpc = ds_phase(robot, gait, nmpc, q, v)
    inputs_qp, inputs_nmpc = end_qp[3].arrays(), end_nmpc[3].arrays()
    torque_tolerance, thrust_tolerance = input_tolerance
    np.testing.assert_allclose(inputs_qp["u"][0], inputs_nmpc["u"][0], atol=torque_tolerance)
    assert inputs_qp["thrust"][0] == pytest.approx(inputs_nmpc["thrust"][0],
                                                   abs=thrust_tolerance)
    assert state_distance(end_qp[0], end_qp[1], end_nmpc[0], end_nmpc[1],
                          robot.params.mpc) < 0.05
    assert nmpc.stats.summary()["mpc_fallbacks"] == 0


@pytest.mark.parametrize(("mpc", "horizon"), [(LinearizedMpc, 10), (NonlinearMpc, 3)],
                         ids=["qp", "nmpc"])
def test_a_ds_phase_does_not_depend_on_the_one_before(robot, gait, mpc, horizon):
    """The warm starts a DS phase leaves are forgotten when a walk starts (``reset``): the
    DS phase run again from the same state is the first one, to the last bit. (The NMPC's
    3-sample horizon: a third of the time of 10, and its warm start still moves an input.)
    """
    settings = dataclasses.replace(robot.params.mpc, horizon=horizon,
                                   input_block=min(robot.params.mpc.input_block, horizon))
    q, v = perturbed_post_impact(robot, gait, torso_rate=2.0)
    simulator = HybridSimulator(robot, gait, HzdController(robot, gait),
                                mpc(robot, gait, settings))
    first = simulator.double_support_phase(q, v)[3].arrays()
    again = simulator.double_support_phase(q, v)[3].arrays()
    for key in ("q", "v", "u", "thrust", "forces"):
        np.testing.assert_array_equal(again[key], first[key], err_msg=key)


def test_infeasible_qp_falls_back_and_is_counted(gait):
    """A normal force no walk can give (40 N each foot for a 6.9 N robot): every QP is
    infeasible; the softened QP answers, the fallbacks are counted, nothing is NaN."""
    impossible = harpy.load(params=Parameters.from_dict({"limits": {"min_normal_force": 40.0}}))
    controller = LinearizedMpc(impossible, gait)
    q, v = nominal_post_impact(impossible, gait)
    with pytest.warns(UserWarning, match="limits.min_normal_force"):  # on purpose
        try:
            q_end, v_end, _, _ = ds_phase(impossible, gait, controller, q, v)
            assert np.all(np.isfinite(q_end)) and np.all(np.isfinite(v_end))
        except FallError:
            pass  # a fall is a result too; the point is the controller's behaviour
    fallbacks = controller.stats.fallbacks
    assert len(fallbacks) == len(controller.stats.step_us) > 0
    assert set(fallbacks) <= {"softened constraints", "previous plan"}
    assert np.all(np.isfinite(np.array(controller.stats.step_us)))


@pytest.mark.parametrize("torso_rate", [0.0, -2.0])
def test_no_thrust_means_zero_thrust(robot, torso_rate):
    """The DS of the paper's gait (designed at the thruster's bound) needs the thruster: from
    its own post-impact state, and from one whose torso turns 2 rad/s faster backward, thrust
    ends DS nearer x_s0."""
    gait = load_gait("paper")
    q, v = perturbed_post_impact(robot, gait, torso_rate=torso_rate)
    _, _, report, log = ds_phase(robot, gait, LinearizedMpc(robot, gait, use_thrust=False), q, v)
    np.testing.assert_array_equal(log.arrays()["thrust"], 0.0)
    with_thrust = ds_phase(robot, gait, LinearizedMpc(robot, gait), q, v)[2]
    assert with_thrust.peak_thrust > 1.0
    assert with_thrust.invariance_error < 0.7 * report.invariance_error


@pytest.mark.parametrize("k", [0, 3, 9])
def test_condensed_qp_matches_a_stage_by_stage_rollout(robot, gait, rng, k):
    """The dense QP (states eliminated, inputs blocked) against the obvious reference: the
    one-sample linear model rolled forward stage by stage, for random input blocks."""
    controller = LinearizedMpc(robot, gait)
    q, v = perturbed_post_impact(robot, gait, hip_velocity=(0.05, -0.02), torso_rate=0.5)
    controller.start(0.0, Measurement(q, v, (True, True)))
    problem = controller.problem
    H, g, C, lower, upper = controller.build(k, q, v)

    # The linearisation, written out: x+ = x + dt [v; 0] + [dt^2/2; dt] a(x, eta).
    dt, eta_bar = problem.dt, controller.previous_input
    result, derivatives = robot.double_support_derivatives(q, v, eta_bar[:4], eta_bar[4])
    z_bar = np.concatenate([q, v, eta_bar])
    outputs_bar = np.concatenate([result.a, result.forces["left"], result.forces["right"]])

    def linear_outputs(x, eta):  # a (7) and lambda (4), linearised
        return outputs_bar + derivatives.jacobian @ (np.concatenate([x, eta]) - z_bar)

    def rollout(blocks):
        N = problem.stage_count(k)
        etas = blocks.reshape(-1, 5)[problem.stage_blocks(N)]
        x, states, forces = np.concatenate([q, v]), [], []
        for eta in etas:
            out = linear_outputs(x, eta)
            forces.append(out[7:])
            x = x + np.concatenate([dt * x[7:] + 0.5 * dt**2 * out[:7], dt * out[:7]])
            states.append(x)
        return np.array(states), np.array(forces), etas

    def rollout_cost(blocks):
        states, _, etas = rollout(blocks)
        weights, fraction = problem.stage_weights(k)
        residual = (states[:, TRACKED] - controller.references(fraction)).ravel()
        increments = np.diff(np.vstack([eta_bar, etas]), axis=0)
        return (weights @ residual**2 + (problem.increment_weights * increments**2).sum()
                + 1e-8 * (etas**2).sum())

    def qp_objective(blocks):
        return 0.5 * blocks @ H @ blocks + g @ blocks

    first, second = rng.normal(0, 0.5, (2, len(g)))
    assert qp_objective(first) - qp_objective(second) == pytest.approx(
        0.5 * (rollout_cost(first) - rollout_cost(second)), rel=1e-9)

    # Constraint rows: C eta minus the bounds' offsets are the rolled-out force rows and
    # last-stage joints.
    states, forces, _ = rollout(first)
    N = len(forces)
    force_values = (forces @ controller.force_rows.T).ravel()
    normal_rows = np.tile([True, False, False], 2 * N)
    low, high = np.tile([problem.min_force, 0, 0] * 2, N), np.tile([0, 0.0, 0.0] * 2, N)
    predicted = C[:6 * N] @ first
    np.testing.assert_allclose(predicted[normal_rows] + (low - lower[:6 * N])[normal_rows],
                               force_values[normal_rows], atol=1e-9)
    np.testing.assert_allclose(predicted[~normal_rows] + (high - upper[:6 * N])[~normal_rows],
                               force_values[~normal_rows], atol=1e-9)
    np.testing.assert_allclose(C[6 * N:] @ first + problem.joint_low - lower[6 * N:],
                               states[-1, JOINTS], atol=1e-9)


def test_unknown_qp_solver_lists_the_valid_ones(robot, gait):
    from harpy.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="proxsuite, osqp"):
        LinearizedMpc(robot, gait, solver="gurobi")
