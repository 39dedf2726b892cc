"""Physics invariants: energy with inputs off, impact momentum and J v+ = 0, DS drift,
analytical derivatives against finite differences, SS reduction against the 7-DOF model."""

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_state
from scipy.integrate import solve_ivp

from harpy.dynamics.contact import CONE_UPPER, friction_cone

ZERO_U = np.zeros(4)


def touchdown_state(robot, rng):
    """Both feet on the ground, the right foot at rest, the left (arriving) foot moving
    down and forward."""
    q = robot.configuration_from_feet(
        hip=(rng.uniform(0.05, 0.15), rng.uniform(0.38, 0.44)),
        torso_pitch=rng.uniform(-0.2, 0.2),
        feet={"right": (0.0, 0.0), "left": (rng.uniform(0.15, 0.25), 0.0)})
    v = rng.normal(size=7) * 0.3
    J = np.vstack([robot.foot_jacobian(q, "right"), robot.foot_jacobian(q, "left")])
    target = np.array([0.0, 0.0, 0.2, -0.3])
    v += np.linalg.lstsq(J, target - J @ v, rcond=None)[0]
    return q, v


def test_energy_conserved_free_model_inputs_off(robot, rng):
    q0, v0 = random_state(robot, rng)
    q0[robot.index("hip_z")] = 2.0

    def rhs(_, x):
        return np.concatenate([x[7:], robot.forward_dynamics(x[:7], x[7:], ZERO_U)])

    solution = solve_ivp(rhs, (0.0, 1.0), np.concatenate([q0, v0]), method="DOP853",
                         rtol=1e-11, atol=1e-12, dense_output=True)
    assert solution.success
    energy0 = robot.energy(q0, v0).total
    drift = max(abs(robot.energy(x[:7], x[7:]).total - energy0)
                for x in solution.sol(np.linspace(0, 1, 101)).T)
    assert drift / abs(energy0) < 1e-6


def test_energy_conserved_single_support_inputs_off(robot, rng):
    ss = robot.single_support("left")
    q0 = robot.neutral()[2:]
    v0 = rng.normal(size=5)

    def rhs(_, x):
        return np.concatenate([x[5:], ss.forward_dynamics(x[:5], x[5:], ZERO_U)[0]])

    solution = solve_ivp(rhs, (0.0, 1.0), np.concatenate([q0, v0]), method="DOP853",
                         rtol=1e-11, atol=1e-12, dense_output=True)
    assert solution.success
    energy0 = ss.energy(q0, v0).total
    samples = solution.sol(np.linspace(0, 1, 101)).T
    drift = max(abs(ss.energy(x[:5], x[5:]).total - energy0) for x in samples)
    assert drift / abs(energy0) < 1e-6
    # The motion is not trivial: the robot falls a long way in that second.
    assert np.ptp([ss.embed(x[:5])[0][1] for x in samples]) > 0.05


def test_single_support_matches_seven_dof_model_with_the_foot_constrained(robot, rng):
    for stance in robot.feet:
        ss = robot.single_support(stance)
        contact = robot.contacts((stance,))
        for _ in range(5):
            q_s, v_s = random_state(robot, rng)[0][2:], rng.normal(size=5)
            u = rng.normal(size=4)
            q_e, v_e = ss.embed(q_s, v_s)
            np.testing.assert_allclose(robot.foot_position(q_e, stance), [0, 0], atol=1e-14)
            np.testing.assert_allclose(robot.foot_velocity(q_e, v_e, stance), [0, 0], atol=1e-13)
            # Eq. (1) from the projected terms against the 7-DOF KKT system.
            terms = ss.terms(q_s, v_s)
            a_s = np.linalg.solve(terms.D_s, terms.B_s @ u - terms.H_s)
            constrained = contact.dynamics(q_e, v_e, robot.actuation_matrix() @ u)
            np.testing.assert_allclose(a_s, constrained.a[2:], rtol=1e-8, atol=1e-8)
            np.testing.assert_allclose(ss.stance_force(q_s, v_s, u),
                                       constrained.forces[stance], rtol=1e-8, atol=1e-8)
            fast_a, fast_force = ss.forward_dynamics(q_s, v_s, u)
            np.testing.assert_allclose(fast_a, a_s, rtol=1e-8, atol=1e-8)
            np.testing.assert_allclose(fast_force, constrained.forces[stance], rtol=1e-8,
                                       atol=1e-8)
            np.testing.assert_allclose(terms.D_s, terms.D_s.T, atol=1e-15)
            assert np.linalg.eigvalsh(terms.D_s).min() > 0


def test_two_point_impact_invariants(robot, rng):
    for _ in range(10):
        q, v_minus = touchdown_state(robot, rng)
        result = robot.impact(q, v_minus)
        J = np.vstack([robot.foot_jacobian(q, foot) for foot in robot.feet])
        impulses = np.concatenate([result.impulses[foot] for foot in robot.feet])
        np.testing.assert_allclose(J @ result.v_plus, 0.0, atol=1e-12)
        np.testing.assert_allclose(robot.mass_matrix(q) @ (result.v_plus - v_minus),
                                   J.T @ impulses, atol=1e-12)
        assert robot.energy(q, result.v_plus).kinetic <= robot.energy(q, v_minus).kinetic
        # The arriving foot moved down: the ground pushes it up.
        assert result.impulses["left"][1] >= 0.0


def test_impact_matches_a_hand_kkt_solve(robot, rng):
    q, v_minus = touchdown_state(robot, rng)
    J = np.vstack([robot.foot_jacobian(q, foot) for foot in robot.feet])
    M = robot.mass_matrix(q)
    kkt = np.block([[M, -J.T], [J, np.zeros((4, 4))]])
    solution = np.linalg.solve(kkt, np.concatenate([M @ v_minus, np.zeros(4)]))
    result = robot.impact(q, v_minus)
    np.testing.assert_allclose(result.v_plus, solution[:7], atol=1e-13)
    np.testing.assert_allclose(np.concatenate([result.impulses[f] for f in robot.feet]),
                               solution[7:], atol=1e-13)


def test_one_point_impact_leaves_the_old_stance_foot_free(robot, rng):
    q, v_minus = touchdown_state(robot, rng)
    result = robot.impact(q, v_minus, feet=("left",))
    assert set(result.impulses) == {"left"}
    np.testing.assert_allclose(robot.foot_velocity(q, result.v_plus, "left"), 0.0, atol=1e-12)
    J = robot.foot_jacobian(q, "left")
    np.testing.assert_allclose(robot.mass_matrix(q) @ (result.v_plus - v_minus),
                               J.T @ result.impulses["left"], atol=1e-12)
    # It dissipates less than the two-point impact, which adds a constraint.
    two_point = robot.impact(q, v_minus)
    assert (robot.energy(q, result.v_plus).kinetic
            >= robot.energy(q, two_point.v_plus).kinetic - 1e-12)


def test_double_support_matches_a_hand_kkt_solve(robot, rng):
    d = robot.params.double_support.damping
    for _ in range(5):
        q, v = touchdown_state(robot, rng)
        u, thrust = rng.normal(size=4), rng.uniform(-5, 5)
        result = robot.double_support(q, v, u, thrust)
        J = np.vstack([robot.foot_jacobian(q, foot) for foot in robot.feet])
        drift = np.concatenate([robot.foot_drift(q, v, foot) for foot in robot.feet])
        M, h = robot.mass_matrix(q), robot.bias(q, v)
        tau = robot.actuation_matrix() @ u + robot.thrust_map(q) * thrust
        kkt = np.block([[M, -J.T], [J, np.zeros((4, 4))]])
        solution = np.linalg.solve(kkt, np.concatenate([tau - h, -drift - d * J @ v]))
        np.testing.assert_allclose(result.a, solution[:7], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(np.concatenate([result.forces[f] for f in robot.feet]),
                                   solution[7:], rtol=1e-9, atol=1e-9)


def _foot_drift_over(robot, contacts, seconds, rng):
    """Integrate the DAE of ``contacts`` itself (no projection) from a slightly inconsistent
    velocity; return the initial foot speed, and the largest foot displacement and the foot
    speed at each sample."""
    q0 = robot.neutral()
    v0 = robot.impact(q0, rng.normal(size=7)).v_plus + 1e-3 * rng.normal(size=7)
    J0 = np.vstack([robot.foot_jacobian(q0, f) for f in robot.feet])
    u = np.linalg.lstsq(robot.actuation_matrix()[3:], robot.bias(q0, np.zeros(7))[3:],
                        rcond=None)[0]
    tau = robot.actuation_matrix() @ u
    feet0 = np.concatenate([robot.foot_position(q0, f) for f in robot.feet])

    def rhs(_, x):
        return np.concatenate([x[7:], contacts.dynamics(x[:7], x[7:], tau).a])

    solution = solve_ivp(rhs, (0.0, seconds), np.concatenate([q0, v0]), method="DOP853",
                         rtol=1e-10, atol=1e-12, dense_output=True)
    assert solution.success
    times = np.linspace(0.0, seconds, 41)
    displacement, speed = [], []
    for t in times:
        x = solution.sol(t)
        feet = np.concatenate([robot.foot_position(x[:7], f) for f in robot.feet])
        displacement.append(np.abs(feet - feet0).max())
        speed.append(np.linalg.norm(
            np.concatenate([robot.foot_velocity(x[:7], x[7:], f) for f in robot.feet])))
    return np.linalg.norm(J0 @ v0), times, np.array(displacement), np.array(speed)


def test_double_support_drift_stays_bounded_with_damping(robot, rng):
    """With eq. (5)'s damping the foot speed decays as exp(-d t) down to the integrator's
    error level and the feet move at most |J v0| / d; without it they drift linearly."""
    d = robot.params.double_support.damping
    speed0, times, displacement, speed = _foot_drift_over(
        robot, robot.double_support_contacts, 2.0, rng)
    assert displacement.max() < 1.5 * speed0 / d
    assert np.all(speed <= 1.5 * speed0 * np.exp(-d * times) + 1e-7)

    undamped = robot.contacts(robot.feet, damping=0.0)
    speed0, _, displacement, _ = _foot_drift_over(robot, undamped, 2.0, rng)
    assert displacement[-1] > 10 * speed0 / d


def test_double_support_step_keeps_the_feet_on_the_ground(robot, rng):
    q = robot.neutral()
    v = robot.impact(q, rng.normal(size=7)).v_plus
    anchors = robot.double_support_contacts.positions(q)
    for _ in range(50):
        q, v = robot.double_support_step(q, v, rng.normal(size=4) * 0.3, 2.0, 1e-3)
        for foot in robot.feet:
            np.testing.assert_allclose(robot.foot_position(q, foot),
                                       anchors[foot], atol=1e-12)
            np.testing.assert_allclose(robot.foot_velocity(q, v, foot), 0.0, atol=1e-12)


def _central_differences(function, size, eps=1e-6):
    return np.column_stack([(function(eps * e) - function(-eps * e)) / (2 * eps)
                            for e in np.eye(size)])


def _check_ds_derivatives(robot, q, v, u, thrust):
    result, derivatives = robot.double_support_derivatives(q, v, u, thrust)
    plain = robot.double_support(q, v, u, thrust)  # the same inputs, the same DS solution
    np.testing.assert_allclose(result.a, plain.a, rtol=1e-13, atol=1e-13)
    for foot in robot.feet:
        np.testing.assert_allclose(result.forces[foot], plain.forces[foot], atol=1e-13)

    def outputs(q_, v_, u_, thrust_):
        result = robot.double_support(q_, v_, u_, thrust_)
        return np.concatenate([result.a, *(result.forces[f] for f in robot.feet)])

    by_q = _central_differences(
        lambda dq: outputs(pin.integrate(robot.model, q, dq), v, u, thrust), 7)
    by_v = _central_differences(lambda dv: outputs(q, v + dv, u, thrust), 7)
    by_u = _central_differences(lambda du: outputs(q, v, u + du, thrust), 4)
    by_thrust = _central_differences(lambda df: outputs(q, v, u, thrust + df[0]), 1)[:, 0]
    scale = max(1.0, np.abs(by_q).max())
    np.testing.assert_allclose(np.vstack([derivatives.da_dq, derivatives.dforces_dq]), by_q,
                               atol=1e-5 * scale)
    np.testing.assert_allclose(np.vstack([derivatives.da_dv, derivatives.dforces_dv]), by_v,
                               atol=1e-5)
    np.testing.assert_allclose(np.vstack([derivatives.da_du, derivatives.dforces_du]), by_u,
                               atol=1e-5)
    np.testing.assert_allclose(
        np.concatenate([derivatives.da_dthrust, derivatives.dforces_dthrust]), by_thrust,
        atol=1e-6)


def test_double_support_derivatives_against_finite_differences(robot, rng):
    for _ in range(3):
        q, v = touchdown_state(robot, rng)
        _check_ds_derivatives(robot, q, v, rng.normal(size=4), rng.uniform(-5, 5))


def test_vlip_terms_and_upsilon(robot, rng):
    from harpy.dynamics import vlip_joint_torques, vlip_terms

    q, v = touchdown_state(robot, rng)
    terms = vlip_terms(robot, q, v, "right")
    com = robot.com(q) - robot.foot_position(q, "right")
    assert terms.length == pytest.approx(np.hypot(*com))
    np.testing.assert_allclose(terms.dl_dq[:2], 0.0, atol=1e-14)

    def length(dq):
        q_ = q + dq
        return np.atleast_1d(np.hypot(*(robot.com(q_) - robot.foot_position(q_, "right"))))

    np.testing.assert_allclose(terms.dl_dq, _central_differences(length, 7, eps=1e-7)[0],
                               atol=1e-7)
    # Virtual work: joint torques from Upsilon do the VLIP force's work on any joint motion.
    u = vlip_joint_torques(robot, q, "right", 3.0)
    dq_b = rng.normal(size=4)
    dq = robot.actuation_matrix() @ dq_b
    assert u @ dq_b == pytest.approx(3.0 * terms.dl_dq @ dq, rel=1e-12)


def test_velocity_with_feet_at_rest(robot):
    rng = np.random.default_rng(5)
    q = robot.neutral()
    base_velocity = rng.normal(size=3)
    v = robot.velocity_with_feet_at_rest(q, base_velocity)
    np.testing.assert_array_equal(v[[robot.index(n) for n in ("hip_x", "hip_z", "torso_pitch")]],
                                  base_velocity)
    for foot in robot.feet:
        np.testing.assert_allclose(robot.foot_jacobian(q, foot) @ v, 0.0, atol=1e-12)


@pytest.mark.parametrize("tangential, normal, inside", [
    (0.0, 1.0, True), (0.59, 1.0, True), (-0.59, 1.0, True), (0.61, 1.0, False),
    (-0.61, 1.0, False), (0.0, -0.1, False)])
def test_friction_cone_rows(tangential, normal, inside):
    rows = friction_cone(tangential, normal, 0.6)
    below_upper = all(row <= bound for row, bound in zip(rows, CONE_UPPER, strict=True))
    in_cone = rows[0] >= 0.0 and below_upper
    assert in_cone == inside


def test_foot_momentum_is_pinocchios_centroidal_momentum_moved_to_the_foot(robot, rng):
    """The angular momentum about a foot: Pinocchio's centroidal momentum (about the COM)
    plus the moment of the linear momentum, at seeded states, numeric and symbolic."""
    import casadi as ca

    from harpy.dynamics.symbolic import HarpySymbolic

    sym = HarpySymbolic(robot)
    q_sym, v_sym = sym.model.q, sym.model.v
    symbolic = {foot: ca.Function("sigma", [q_sym, v_sym],
                                  [sym.foot_momentum(q_sym, v_sym, foot)])
                for foot in robot.feet}
    data = robot.model.createData()
    for _ in range(20):
        q, v = random_state(robot, rng)
        centroidal = pin.computeCentroidalMomentum(robot.model, data, q, v)
        com = data.com[0][[0, 2]]
        for foot in robot.feet:
            arm = com - robot.foot_position(q, foot)
            expected = (centroidal.angular[1] + arm[1] * centroidal.linear[0]
                        - arm[0] * centroidal.linear[2])
            assert robot.foot_momentum(q, v, foot) == pytest.approx(expected, abs=1e-13)
            assert float(symbolic[foot](q, v)) == pytest.approx(expected, abs=1e-13)


def test_only_gravity_and_thrust_change_the_momentum_about_a_held_foot(robot, rng):
    """sigma' = m g (x_com - x_foot) + arm F along the pinned dynamics, whatever the joint
    torques: the recovery thrust's model (harpy.control.recovery), by central differences."""
    ss = robot.single_support("right")
    mass, g = robot.total_mass(), robot.params.body.gravity
    for _ in range(10):
        q_s = robot.neutral()[2:] + rng.normal(0, 0.1, 5)
        v_s, u, thrust = rng.normal(0, 0.5, 5), rng.normal(0, 0.5, 4), rng.normal(0, 3.0)
        a_s = ss.forward_dynamics(q_s, v_s, u, thrust=thrust)[0]
        h = 1e-6
        ahead, behind = (ss.embed(q_s + sign * h * v_s, v_s + sign * h * a_s)
                         for sign in (1.0, -1.0))
        rate = (robot.foot_momentum(*ahead, "right")
                - robot.foot_momentum(*behind, "right")) / (2 * h)
        q, _ = ss.embed(q_s)
        pitch = q[robot.index("torso_pitch")]
        arm = q[1] * np.sin(pitch) - q[0] * np.cos(pitch)  # the foot at the origin
        expected = mass * g * robot.com(q)[0] + arm * thrust
        assert rate == pytest.approx(expected, rel=1e-6, abs=1e-7)
