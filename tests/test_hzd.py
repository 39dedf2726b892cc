"""HZD: Bezier polynomials, virtual constraints and their Lie derivatives, the controller,
the zero dynamics, gait files, and the closed-loop walk on the default gait."""

import dataclasses
import json
from fractions import Fraction
from math import comb
from pathlib import Path

import numpy as np
import pytest
from conftest import ss_measurement

import harpy
from harpy.control.bezier import Bezier
from harpy.control.ds_mpc import LinearizedMpc
from harpy.control.gait import Gait, GaitFileError, load_gait
from harpy.control.hzd import HzdController
from harpy.control.interface import Command
from harpy.control.vlip_erg import VlipErgController
from harpy.control.zero_dynamics import HybridZeroDynamics
from harpy.params import Parameters
from harpy.sim.hybrid import HybridSimulator

EXAMPLES = Path(__file__).parents[1] / "examples"


@pytest.fixture(scope="module")
def gait():
    return load_gait()


@pytest.fixture(scope="module")
def controller(robot, gait):
    return HzdController(robot, gait)


def test_bezier_derivatives_against_finite_differences(rng):
    for degree in (1, 3, 6):
        bezier = Bezier(rng.normal(size=(4, degree + 1)))
        for s in rng.uniform(0, 1, 5):
            eps = 1e-6
            np.testing.assert_allclose(
                bezier.first(s), (bezier.value(s + eps) - bezier.value(s - eps)) / (2 * eps),
                atol=1e-7)
            np.testing.assert_allclose(
                bezier.second(s), (bezier.first(s + eps) - bezier.first(s - eps)) / (2 * eps),
                atol=1e-6)
        many = rng.uniform(0, 1, 7)
        np.testing.assert_allclose(bezier.value(many),
                                   np.column_stack([bezier.value(s) for s in many]))
        # End points are the first and last coefficients.
        np.testing.assert_allclose(bezier.value(0.0), bezier.coefficients[:, 0])
        np.testing.assert_allclose(bezier.value(1.0), bezier.coefficients[:, -1])


def test_bezier_values_are_exact_to_round_off(robot, gait):
    """h_d(s) and its derivatives against exact rational arithmetic, within the Bernstein
    form's bound 2 (M + 1) eps max |coefficient|, for the gait's outputs and the VLIP's
    degree-12 fit r(s), whose power form loses 5e-13 m (its coefficients reach 2.7e3)."""
    def exact(coefficients, s):
        degree, s = len(coefficients) - 1, Fraction(s)
        return float(sum(Fraction(c) * comb(degree, k) * s**k * (1 - s) ** (degree - k)
                         for k, c in enumerate(coefficients)))

    for bezier in (gait.bezier, VlipErgController(robot, gait).nominal_length):
        for evaluate, coefficients in ((bezier.value, bezier.coefficients),
                                       (bezier.first, bezier._first),
                                       (bezier.second, bezier._second)):
            bound = 2 * coefficients.shape[1] * np.finfo(float).eps * np.abs(coefficients).max()
            for s in np.linspace(0.0, 1.0, 41):
                expected = [exact(row, s) for row in coefficients]
                np.testing.assert_allclose(evaluate(s), expected, rtol=0, atol=bound)
                np.testing.assert_allclose(evaluate(np.array([s]))[:, 0], expected, rtol=0,
                                           atol=bound)


def test_bezier_fit_recovers_a_bezier(rng):
    bezier = Bezier(rng.normal(size=(2, 5)))
    s = np.linspace(0, 1, 30)
    np.testing.assert_allclose(Bezier.fit(s, bezier.value(s), 4).coefficients,
                               bezier.coefficients, atol=1e-10)


def _random_ss_state(controller, rng):
    gait = controller.gait
    k = rng.integers(5, len(gait.ss_times) - 5)
    q_s = gait.ss_q[k, 2:] + rng.normal(scale=0.02, size=5)
    v_s = gait.ss_v[k, 2:] + rng.normal(scale=0.2, size=5)
    return q_s, v_s


def _terms(controller, q_s, v_s):
    """The output terms at the pinned state (q_s, v_s), the stance foot at the origin."""
    return controller.output_terms(*controller.ss.embed(q_s, v_s))


def _control(controller, q_s, v_s):
    """The controller's output at the pinned state (q_s, v_s)."""
    measurement = ss_measurement(*controller.ss.embed(q_s, v_s))
    return controller.control(0.0, measurement).diagnostics.output


def test_lie_derivatives_against_finite_differences(controller, rng):
    """y'' = LgLf h u + Lf^2 h for any u, against the derivative of y' along the flow."""
    ss = controller.ss
    for _ in range(5):
        q_s, v_s = _random_ss_state(controller, rng)
        u = rng.normal(scale=0.5, size=4)
        a_s = ss.forward_dynamics(q_s, v_s, u)[0]
        terms = _terms(controller, q_s, v_s)
        dt = 1e-6
        ahead = _terms(controller, q_s + dt * v_s, v_s + dt * a_s).dy
        behind = _terms(controller, q_s - dt * v_s, v_s - dt * a_s).dy
        np.testing.assert_allclose(terms.LgLfh @ u + terms.Lf2h, (ahead - behind) / (2 * dt),
                                   rtol=1e-5, atol=1e-5)
        # y' is the derivative of y along the flow.
        np.testing.assert_allclose(
            terms.dy, (_terms(controller, q_s + dt * v_s, v_s).y
                       - _terms(controller, q_s - dt * v_s, v_s).y) / (2 * dt), atol=1e-7)


def test_controller_imposes_the_linear_output_dynamics(controller, rng):
    gains = controller.gains
    q_s, v_s = _random_ss_state(controller, rng)
    unsaturated = HzdController(controller.robot, controller.gait, saturate=False)
    output = _control(unsaturated, q_s, v_s)
    a_s = controller.ss.forward_dynamics(q_s, v_s, output.u)[0]
    terms = output.terms
    dt = 1e-6
    ahead = _terms(controller, q_s + dt * v_s, v_s + dt * a_s).dy
    behind = _terms(controller, q_s - dt * v_s, v_s - dt * a_s).dy
    np.testing.assert_allclose((ahead - behind) / (2 * dt),
                               -gains.kp * terms.y - gains.kd * terms.dy, rtol=1e-5, atol=1e-4)


def test_saturation_is_reported_not_silent(robot, gait):
    tight = robot.__class__(robot.model, Parameters.from_dict({"limits": {"torque_limit": 0.05}}),
                            robot.source)
    controller = HzdController(tight, gait)
    output = _control(controller, gait.ss_q[10, 2:], gait.ss_v[10, 2:] + 0.5)
    assert output.saturated
    assert np.abs(output.u).max() <= 0.05 + 1e-15
    assert np.abs(output.u_requested).max() > 0.05


def test_lift_puts_the_state_on_the_zero_dynamics_manifold(controller, gait):
    for s in (0.1, 0.5, 0.9):
        theta = gait.theta_start + s * gait.theta_range
        terms = controller.output_terms(*controller.lift(theta, 0.5))
        np.testing.assert_allclose(terms.y, 0.0, atol=1e-12)
        np.testing.assert_allclose(terms.dy, 0.0, atol=1e-12)
        assert terms.theta == pytest.approx(theta, abs=1e-12)
        assert terms.dtheta == pytest.approx(0.5, abs=1e-12)


def test_hybrid_zero_dynamics_is_stable_near_the_nominal_orbit(robot):
    """On a gait whose impact takes momentum out (the earlier packaged gait, 0.20 m steps);
    the packaged gait's impact adds momentum, so its open-loop HZD is not stable and the DS
    MPC is what makes it so (test_twenty_steps_without_a_fall_and_converging)."""
    gait = load_gait(EXAMPLES / "gait_020_inadmissible.json")
    fixed = HybridZeroDynamics(HzdController(robot, gait)).fixed_point()
    assert abs(fixed.multiplier) < 1.0
    assert fixed.dtheta_minus == pytest.approx(gait.ss_v[-1][0], rel=0.05)


def test_touchdown_is_located_by_root_finding(robot, gait, controller):
    simulator = HybridSimulator(robot, gait, controller)
    log = simulator.run(1)
    report = log.steps[0]
    assert report.completed
    # The step ends between samples, not on the 1 ms grid.
    assert abs(report.ss_duration / 1e-3 - round(report.ss_duration / 1e-3)) > 1e-6
    # Re-run the SS on the plant up to the reported event time: the swing foot is on the
    # ground there.
    plant = simulator.plant
    measurement = plant.reset(gait.q0, gait.v0)
    t = 0.0
    while t + 1e-3 <= report.ss_duration:
        measurement = plant.advance(controller.control(t, measurement), 1e-3).measurement
        t += 1e-3
    u = controller.control(t, measurement).u
    end = plant.advance(Command(u, 0.0, arm="left"), report.ss_duration - t + 1e-3)
    assert end.touchdown and end.duration == pytest.approx(report.ss_duration - t, abs=1e-12)
    assert abs(robot.foot_position(end.state.q, "left")[1]) < 1e-10


def test_twenty_steps_without_a_fall_and_converging(robot, gait, controller):
    """The paper's loop: HZD in SS, the DS MPC with thrust."""
    log = HybridSimulator(robot, gait, controller, LinearizedMpc(robot, gait)).run(20)
    assert not log.fell, log.fall_reason
    assert all(r.completed for r in log.steps) and len(log.steps) == 20
    starts = np.array([np.concatenate(state) for state in log.section_states])
    changes = np.linalg.norm(np.diff(starts, axis=0), axis=1)
    assert changes[-1] < 0.1 * changes[0]
    assert changes[-1] < 1e-3
    for report in log.steps:
        assert report.peak_torque <= robot.params.limits.torque_limit
        assert report.ss_max_friction_ratio <= robot.params.limits.mu_s


def test_default_gait_passes_its_check(robot, gait):
    from harpy.sim.gait_check import check_gait

    check = check_gait(robot, gait)
    assert check.passed, check.format()
    assert check.poincare.spectral_radius < 1.0


def test_newton_finds_the_fixed_point_of_a_known_map(robot, gait):
    """PoincareMap on a simulator whose step is a known affine map of the section
    coordinates, z' = A z + c: the fixed point (I - A)^-1 c, the Jacobian A and its
    spectrum, to round-off."""
    from types import SimpleNamespace

    from harpy.sim.poincare import PoincareMap, section_coordinates, section_state

    rng = np.random.default_rng(3)
    z_gait = section_coordinates(robot, gait.q0, gait.v0)
    A = np.diag([0.6, -0.3, 0.2, 0.5, 0.1, -0.7, 0.4]) + rng.normal(0, 0.02, (7, 7))
    z_star = z_gait + rng.normal(0, 1e-3, 7)
    c = z_star - A @ z_star

    class AffineStep:
        def __init__(self):
            self.robot, self.gait = robot, gait

        def run(self, steps, q, v):
            z_next = A @ section_coordinates(robot, q, v) + c
            return SimpleNamespace(fell=False, section_states=[section_state(robot, z_next)])

    result = PoincareMap(AffineStep()).analyse(tolerance=1e-12)
    np.testing.assert_allclose(result.fixed_point, z_star, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.jacobian, A, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.sort(np.abs(result.eigenvalues)),
                               np.sort(np.abs(np.linalg.eigvals(A))), rtol=0, atol=1e-9)
    assert result.residual < 1e-12 and result.stable


def test_check_fails_a_gait_that_is_not_periodic(robot, gait):
    from harpy.sim.gait_check import check_gait

    # A faster x_s0 (still DS-consistent: scaling keeps J v = 0) is not on the orbit.
    broken = dataclasses.replace(gait, v0=1.3 * gait.v0)
    check = check_gait(robot, broken, steps=1, stability=False)
    assert check.periodicity_error > 0.05
    assert not check.passed


def test_check_fails_a_gait_beyond_its_torque_limit(robot, gait):
    from harpy.sim.gait_check import check_gait

    tight = robot.__class__(robot.model, Parameters.from_dict({"limits": {"torque_limit": 0.1}}),
                            robot.source)
    with pytest.warns(UserWarning, match="limits.torque_limit"):  # the point of the test
        check = check_gait(tight, gait, steps=1, stability=False)
    assert not check.margins["peak SS joint torque requested"].ok
    assert not check.passed


def test_gait_file_round_trip_and_errors(gait, tmp_path):
    path = gait.save(tmp_path / "gait.json")
    again = load_gait(path)
    np.testing.assert_array_equal(again.bezier.coefficients, gait.bezier.coefficients)
    np.testing.assert_array_equal(again.q0, gait.q0)
    data = json.loads(path.read_text())
    data["version"] = 99
    path.write_text(json.dumps(data))
    with pytest.raises(GaitFileError, match="version 99"):
        load_gait(path)
    with pytest.raises(GaitFileError, match="does not exist"):
        load_gait(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(GaitFileError, match="not valid JSON"):
        load_gait(tmp_path / "bad.json")


def test_loading_a_gait_made_for_other_parameters_warns(gait):
    with pytest.warns(UserWarning, match="limits.torque_limit"):
        load_gait(params=Parameters.from_dict({"limits": {"torque_limit": 1.0}}))
    assert isinstance(gait, Gait)


def test_a_gait_meeting_a_robot_of_other_parameters_warns(gait):
    """Loaded without parameters, the gait still meets the robot in the simulator."""
    heavy = harpy.load(params=Parameters.from_dict({"body": {"m_T": 0.4}}))
    with pytest.warns(UserWarning, match=r"packaged default gait .*differing: body\.m_T\)"):
        HybridSimulator(heavy, gait, HzdController(heavy, gait))
