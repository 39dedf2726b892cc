"""The DS predictive controllers: feasibility on the true dynamics, the QP against the
NMPC, the fallback path, and the reduction of a post-impact deviation."""

import numpy as np
import pytest

import harpy
from harpy.control.ds_mpc import LinearizedMpc, state_distance
from harpy.control.ds_nmpc import NonlinearMpc
from harpy.control.gait import load_gait
from harpy.control.hzd import HzdController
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


def test_linearised_mpc_agrees_with_the_nmpc(robot, gait):
    """Same problem, two solvers: on a perturbed post-impact state the first inputs agree
    to 0.01 N m and 0.05 N, and the DS end states to 0.05 of a tracking scale."""
    q, v = perturbed_post_impact(robot, gait, hip_velocity=(0.05, 0.0))
    qp, nmpc = LinearizedMpc(robot, gait), NonlinearMpc(robot, gait)
    end_qp = ds_phase(robot, gait, qp, q, v)
    end_nmpc = ds_phase(robot, gait, nmpc, q, v)
    inputs_qp, inputs_nmpc = end_qp[3].arrays(), end_nmpc[3].arrays()
    np.testing.assert_allclose(inputs_qp["u"][0], inputs_nmpc["u"][0], atol=0.01)
    assert inputs_qp["thrust"][0] == pytest.approx(inputs_nmpc["thrust"][0], abs=0.05)
    assert state_distance(end_qp[0], end_qp[1], end_nmpc[0], end_nmpc[1],
                          robot.params.mpc) < 0.05
    assert nmpc.stats.summary()["mpc_fallbacks"] == 0


def test_infeasible_qp_falls_back_and_is_counted(gait):
    """A normal force no walk can give (40 N each foot for a 6.9 N robot): every QP is
    infeasible; the softened QP answers, the fallbacks are counted, nothing is NaN."""
    impossible = harpy.load(params=Parameters.from_dict({"limits": {"min_normal_force": 40.0}}))
    controller = LinearizedMpc(impossible, gait)
    q, v = nominal_post_impact(impossible, gait)
    try:
        q_end, v_end, _, _ = ds_phase(impossible, gait, controller, q, v)
        assert np.all(np.isfinite(q_end)) and np.all(np.isfinite(v_end))
    except FallError:
        pass  # a fall is a result too; the point is the controller's behaviour
    fallbacks = controller.stats.fallbacks
    assert len(fallbacks) == len(controller.stats.step_us) > 0
    assert set(fallbacks) <= {"softened constraints", "previous plan"}
    assert np.all(np.isfinite(np.array(controller.stats.step_us)))


def test_no_thrust_means_zero_thrust(robot, gait):
    q, v = perturbed_post_impact(robot, gait, torso_rate=2.0)
    _, _, report, log = ds_phase(robot, gait, LinearizedMpc(robot, gait, use_thrust=False), q, v)
    np.testing.assert_array_equal(log.arrays()["thrust"], 0.0)
    with_thrust = ds_phase(robot, gait, LinearizedMpc(robot, gait), q, v)[2]
    # The thruster is used when the state is far off, and it helps there.
    assert with_thrust.peak_thrust > 1.0
    assert with_thrust.invariance_error < report.invariance_error
