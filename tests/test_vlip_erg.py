"""The SS controller with the ERG on the VLIP: its u_v is the ground force along the leg, its
standard control is the gait's HZD control on the orbit, and, from a perturbed landing, the
ERG keeps u_v inside a force limit that the standard control exceeds."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from conftest import ss_measurement

import harpy
from harpy.control.gait import load_gait
from harpy.control.hzd import Gains, HzdController
from harpy.control.vlip_erg import VlipErgController
from harpy.dynamics.robot import CANONICAL_STANCE
from harpy.params import Parameters
from harpy.sim.erg_comparison import ErgComparison, compare_standard_and_erg


@pytest.fixture(scope="module")
def gait():
    # The earlier 0.20 m gait: its leg force (up to 8.7 N) leaves room inside the ERG's
    # bounds for the landings below to cross them. On the packaged crouched gait the force
    # peaks at 13.3 N late in SS, where the governor has no time left to act.
    return load_gait(Path(__file__).parents[1] / "examples" / "gait_020_inadmissible.json")


def near_orbit_states(gait, rng, count=8):
    for index in rng.choice(len(gait.ss_q), count, replace=False):
        q_e, v_e = gait.ss_q[index], gait.ss_v[index]
        yield q_e[2:] + rng.normal(0, 0.02, 5), v_e[2:] + rng.normal(0, 0.2, 5)


def test_r_of_s_is_fitted_once_per_robot_and_gait_and_is_the_fit_made_anew(robot, gait):
    first = VlipErgController(robot, gait)
    assert VlipErgController(robot, gait, use_erg=False).nominal_length is first.nominal_length
    # The same numbers in other objects: fitted anew, bit for bit the same.
    anew = VlipErgController(harpy.load(), dataclasses.replace(gait)).nominal_length
    assert anew is not first.nominal_length
    np.testing.assert_array_equal(anew.coefficients, first.nominal_length.coefficients)
    other = VlipErgController(robot, load_gait()).nominal_length
    assert not np.array_equal(other.coefficients, first.nominal_length.coefficients)
    with pytest.raises(ValueError, match="read-only"):
        first.nominal_length.coefficients[0, 0] = 0.0


def test_f_0_ahead_is_kept_per_robot_gait_and_gains_and_is_the_one_made_anew(robot, gait):
    """The look-ahead of f_0 is computed once per robot, gait and gains: a controller of
    those gets the same object, with the numbers its own computation gives; other gains
    give another look-ahead."""
    first = VlipErgController(robot, gait)
    again = VlipErgController(robot, gait, use_erg=False)
    assert again.ahead is first.ahead
    anew = again._free_force_ahead()
    assert anew is not first.ahead
    for curve in ("phases", "force", "force_max", "force_min"):
        np.testing.assert_array_equal(getattr(anew, curve), getattr(first.ahead, curve))
    stiffer = VlipErgController(robot, gait, gains=Gains.critically_damped(60.0)).ahead
    assert stiffer is not first.ahead
    assert not np.array_equal(stiffer.force, first.ahead.force)
    with pytest.raises(ValueError, match="read-only"):
        first.ahead.force[0] = 0.0


@pytest.fixture(scope="module")
def heavier(robot):
    """The robot with a torso half as heavy again: its kinematics, so its kernels, are the
    robot's."""
    body = robot.params.body
    return harpy.load(params=dataclasses.replace(
        robot.params, body=dataclasses.replace(body, m_T=1.5 * body.m_T)))


@pytest.mark.parametrize("use_erg", [False, True])
@pytest.mark.parametrize("body", ["nominal", "heavier torso"])
def test_vlip_force_is_the_ground_force_along_the_leg(robot, heavier, gait, rng, use_erg,
                                                      body):
    """u_v = m (l'' - l phi'^2 + g cos phi) from the controller's l'' against the stance
    force of the 7-DOF dynamics (hip rows of eq. 2), projected on the foot-to-COM line. The
    heavier body's controller shares the nominal one's kernel, which must therefore take
    the body's mass from its inertia input."""
    robot = robot if body == "nominal" else heavier
    controller = VlipErgController(robot, gait, use_erg=use_erg)
    ss = controller.ss
    for q_s, v_s in near_orbit_states(gait, rng):
        measurement = ss_measurement(*ss.embed(q_s, v_s))
        controller.start(0.0, measurement)
        sample = controller.control(0.0, measurement).diagnostics
        q_e = measurement.q
        leg = robot.com(q_e) - robot.foot_position(q_e, CANONICAL_STANCE)
        ground = ss.stance_force(q_s, v_s, sample.output.u)
        assert sample.vlip.force == pytest.approx(ground @ leg / np.linalg.norm(leg),
                                                  rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("body", ["nominal", "heavier torso", "other governor"])
def test_the_kernels_erg_step_is_the_governors_update(robot, heavier, gait, rng, body):
    """The controller's kernel updates w as the generic governor does on eq. (7)'s rows
    built from the same sample in NumPy: the bounds of u_v, f_0 and its rise and fall
    ahead, the body's mass in P and the rows, the governor's settings (inputs of the one
    kernel that every body and setting shares)."""
    from harpy.control.erg import ExplicitReferenceGovernor
    from harpy.control.vlip_erg import _GovernorInput, lyapunov_weights, vlip_constraints

    nominal = VlipErgController(robot, gait)
    if body == "heavier torso":
        robot = heavier
    elif body == "other governor":
        robot = harpy.load(params=dataclasses.replace(robot.params, erg=dataclasses.replace(
            robot.params.erg, vlip_force_max=10.0, length_max=0.55, kappa=50.0, eta=0.001)))
    controller = VlipErgController(robot, gait)
    assert controller._vlip_kernel is nominal._vlip_kernel
    settings, gains = controller.settings, controller.gains
    moves = set()
    for k, (q_s, v_s) in enumerate(near_orbit_states(gait, rng, count=12)):
        q_e, v_e = controller.ss.embed(q_s, v_s)
        # w at the state's own COM-distance error (V small: w moves) or anywhere near 0.
        w = controller.vlip_terms(q_e, v_e).x[0] if k % 2 else 0.0
        governor = _GovernorInput(w + rng.normal(0.0, 0.005), rng.normal(0.0, 5.0),
                                  *np.abs(rng.normal(0.0, 2.0, 2)))
        terms, governed = controller._sample(q_e, v_e, governor)
        f_0, r = governed.f_0, terms.nominal_length
        mapped = robot.params.limits.torque_limit / max(np.abs(terms.dl_dq_b).max(), 1e-9)
        assert (governed.force_low, governed.force_high) == pytest.approx(
            (max(settings.vlip_force_min, -mapped), min(settings.vlip_force_max, mapped)),
            rel=1e-12)
        constraints = vlip_constraints(
            robot.total_mass(), gains, (governed.force_low - f_0 + governor.fall,
                                        governed.force_high - f_0 - governor.rise),
            (settings.length_min - r, settings.length_max - r))
        erg = ExplicitReferenceGovernor(np.diag(lyapunov_weights(robot.total_mass(), gains)),
                                        settings.kappa, settings.eta, controller.erg.dt)
        erg.reset(governor.w)
        step = erg.update(terms.x, 0.0, constraints)
        assert governed.w == pytest.approx(step.w, rel=1e-12, abs=1e-15)
        assert governed.gamma == pytest.approx(step.gamma, rel=1e-9, abs=1e-12)
        assert governed.lyapunov == pytest.approx(step.lyapunov, rel=1e-9, abs=1e-12)
        assert (bool(governed.active), int(governed.halvings)) == (step.active, step.halvings)
        moves.add(step.w != governor.w)
    # Both cases: w moved toward 0, and w held where V > Gamma (the halvings are
    # exercised in tests/test_erg.py, by the same governed_step).
    assert moves == {True, False}


def test_the_length_output_has_the_model_second_derivative(robot, gait, rng):
    """y'' = LgLf u + Lf^2 of the COM-distance row against a finite difference of y' along
    the SS dynamics with the torques held."""
    controller = VlipErgController(robot, gait, use_erg=False)
    row, h = controller.length_row, 1e-6
    for q_s, v_s in near_orbit_states(gait, rng, count=4):
        u = rng.normal(0, 0.3, 4)
        terms = controller.vlip_terms(*controller.ss.embed(q_s, v_s)).outputs
        a_s, _ = controller.ss.forward_dynamics(q_s, v_s, u)

        def rate(q, v):
            return controller.vlip_terms(*controller.ss.embed(q, v)).outputs.dy[row]

        ahead, behind = rate(q_s + h * v_s, v_s + h * a_s), rate(q_s - h * v_s, v_s - h * a_s)
        numeric = (ahead - behind) / (2 * h)
        assert terms.LgLfh[row] @ u + terms.Lf2h[row] == pytest.approx(numeric, rel=1e-5,
                                                                         abs=1e-6)


def test_standard_control_on_the_orbit_is_the_gaits_hzd_control(robot, gait):
    """With w = r the COM-distance output vanishes where the stance knee's does: on the
    gait's own samples both controllers ask the same torques (to the r(s) fit)."""
    standard, hzd = VlipErgController(robot, gait, use_erg=False), HzdController(robot, gait)
    for q_e, v_e in zip(gait.ss_q[5:-5:7], gait.ss_v[5:-5:7], strict=True):
        measurement = ss_measurement(q_e, v_e)
        np.testing.assert_allclose(
            standard.control(0.0, measurement).diagnostics.output.u_requested,
            hzd.control(0.0, measurement).diagnostics.output.u_requested, atol=2e-3)


@pytest.mark.parametrize(("landing", "limit"), [
    (-0.15, {"vlip_force_max": 9.0}),  # 0.15 m/s harder: the leg is loaded above 9 N
    (0.1, {"vlip_force_min": 4.5}),    # 0.1 m/s softer: the leg unloads below 4.5 N
])
def test_erg_keeps_u_v_inside_a_limit_the_standard_control_exceeds(gait, tmp_path, landing,
                                                                   limit):
    params = Parameters()
    tight = harpy.load(params=dataclasses.replace(
        params, erg=dataclasses.replace(params.erg, **limit)))
    comparison = compare_standard_and_erg(tight, gait, hip_velocity=(0.0, landing))
    bounds, torque_limit = comparison.force_bounds, comparison.torque_limit
    assert not comparison.standard.within(bounds, torque_limit)
    assert comparison.erg.within(bounds, torque_limit)
    assert comparison.standard.steps_completed == comparison.erg.steps_completed == 1
    assert comparison.erg.rms_offset > 0.0 == comparison.standard.rms_offset
    reloaded = ErgComparison.load(comparison.save(tmp_path))
    assert reloaded.table() == comparison.table()
    for name, values in comparison.erg.vlip.arrays().items():
        np.testing.assert_array_equal(reloaded.erg.vlip.arrays()[name], values)
