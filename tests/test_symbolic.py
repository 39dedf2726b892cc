"""The CasADi transcription against Pinocchio at random states."""

import numpy as np
import pytest
from conftest import random_state

from harpy.dynamics.symbolic import HarpySymbolic, SymbolicModel, interp, pick
from harpy.errors import ModelError


@pytest.fixture(scope="module")
def symbolic(robot):
    return HarpySymbolic(robot)


def test_symbolic_model_matches_pinocchio(robot, symbolic, rng):
    for _ in range(20):
        q, v = random_state(robot, rng, spread=2.0)
        a = rng.normal(size=7)
        np.testing.assert_allclose(np.array(symbolic.mass_matrix(q)), robot.mass_matrix(q),
                                   atol=1e-10)
        np.testing.assert_allclose(np.array(symbolic.bias(q, v)).ravel(), robot.bias(q, v),
                                   atol=1e-10)
        tau = np.array(symbolic.model.rnea(q, v, a)).ravel()
        np.testing.assert_allclose(tau, robot.mass_matrix(q) @ a + robot.bias(q, v), atol=1e-10)
        np.testing.assert_allclose(np.array(symbolic.thrust_map(q)).ravel(), robot.thrust_map(q),
                                   atol=1e-10)
        np.testing.assert_allclose(np.array(symbolic.com(q)).ravel(), robot.com(q), atol=1e-10)
        np.testing.assert_allclose(np.array(symbolic.com_jacobian(q)), robot.com_jacobian(q),
                                   atol=1e-10)
        np.testing.assert_allclose(np.array(symbolic.com_drift(q, v)).ravel(),
                                   robot.com_drift(q, v), atol=1e-10)
        np.testing.assert_allclose(np.array(symbolic.torso_force_map(q)),
                                   robot.torso_force_map(q), atol=1e-10)
        for foot in robot.feet:
            np.testing.assert_allclose(np.array(symbolic.foot_position[foot](q)).ravel(),
                                       robot.foot_position(q, foot), atol=1e-10)
            np.testing.assert_allclose(np.array(symbolic.foot_jacobian[foot](q)),
                                       robot.foot_jacobian(q, foot), atol=1e-10)
            np.testing.assert_allclose(np.array(symbolic.foot_drift[foot](q, v)).ravel(),
                                       robot.foot_drift(q, v, foot), atol=1e-10)


def test_symbolic_model_follows_the_pinocchio_model_not_the_defaults(rng):
    import harpy
    from harpy.params import Parameters

    heavy = harpy.load(params=Parameters.from_dict({"body": {"m_T": 0.9, "l_1": 0.2}}))
    symbolic = SymbolicModel(heavy.model)
    q, _ = random_state(heavy, rng)
    np.testing.assert_allclose(np.array(symbolic.mass_matrix(q)), heavy.mass_matrix(q),
                               atol=1e-10)


def test_symbolic_model_rejects_joints_it_cannot_transcribe():
    import example_robot_data

    bolt = example_robot_data.load("bolt").model
    with pytest.raises(ModelError, match="nq == nv"):
        SymbolicModel(bolt)


def _relative_error(value, reference) -> float:
    return float(np.abs(np.array(value) - reference).max() / np.abs(reference).max())


def test_the_kernels_solves_are_as_accurate_as_lapack(robot, rng):
    """solve_spd (Harpy's mass matrices, condition 1e3 to 4e3), solve_square (seeded
    matrices of condition 1e3) and solve_kkt (the DS system of eq. 6, condition 2e3 to
    7e3) against numpy's LAPACK. Measured over 40 draws: 3e-15, 3e-14 and 4e-15 relative,
    where ca.solve's Gram-Schmidt gives 2e-14, 2e-13 and 3e-13 on the same systems."""
    import casadi as ca

    from harpy.dynamics.robot import FEET
    from harpy.dynamics.symbolic import solve_kkt, solve_spd, solve_square

    M, J = ca.SX.sym("M", 7, 7), ca.SX.sym("J", 4, 7)
    A, b, c = ca.SX.sym("A", 4, 4), ca.SX.sym("b", 7, 2), ca.SX.sym("c", 4, 2)
    solves = ca.Function("solves", [M, J, A, b, c],
                         [solve_spd(M, b), *solve_square(A, c),
                          ca.vertcat(*solve_kkt(M, J, b, c))])
    for _ in range(40):
        q, _ = random_state(robot, rng)
        mass = robot.mass_matrix(q)
        jacobian = np.vstack([robot.foot_jacobian(q, foot) for foot in FEET])
        U, _, Vt = np.linalg.svd(rng.normal(size=(4, 4)))
        general = U @ np.diag(np.geomspace(1.0, 1e-3, 4)) @ Vt
        rhs, rhs_4 = rng.normal(size=(7, 2)), rng.normal(size=(4, 2))
        spd, square, pivots, kkt_solution = solves(mass, jacobian, general, rhs, rhs_4)
        kkt = np.block([[mass, -jacobian.T], [jacobian, np.zeros((4, 4))]])
        assert _relative_error(spd, np.linalg.solve(mass, rhs)) < 1e-14
        assert _relative_error(square, np.linalg.solve(general, rhs_4)) < 1e-13
        assert 1e-4 < float(pivots) < 1e-1  # about 1 / cond = 1e-3
        assert _relative_error(kkt_solution, np.linalg.solve(kkt, np.vstack([rhs, rhs_4]))
                               ) < 3e-14


def test_solve_square_reports_a_singular_matrix():
    """A symbolic solve returns numbers whatever the matrix: its pivot ratio says when they
    mean nothing (0 for a singular matrix)."""
    import casadi as ca

    from harpy.dynamics.symbolic import solve_square

    A, b = ca.SX.sym("A", 3, 3), ca.SX.sym("b", 3)
    solve = ca.Function("solve", [A, b], list(solve_square(A, b)))
    singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
    assert float(solve(singular, np.ones(3))[1]) < 1e-15
    assert float(solve(np.eye(3), np.ones(3))[1]) == 1.0


def test_interp_is_numpys_to_the_last_bit(rng):
    """The rollouts' lookups (the recovery's momentum, f_0 ahead) by numpy's arithmetic:
    inside, at the samples themselves and held beyond the ends."""
    import casadi as ca

    x, xp, fp = ca.SX.sym("x"), ca.SX.sym("xp", 9), ca.SX.sym("fp", 9)
    lookup = ca.Function("lookup", [x, xp, fp], [interp(x, xp, fp)])
    samples, values = np.sort(rng.normal(size=9)), rng.normal(size=9)
    for point in [*np.linspace(-4.0, 4.0, 801), *samples]:
        assert float(lookup(point, samples, values)) == np.interp(point, samples, values)
    place = ca.SX.sym("place")
    picked = ca.Function("picked", [place, fp], [pick(fp, place)])
    assert [float(picked(k, values)) for k in range(-1, 10)] == [0.0, *values, 0.0]
