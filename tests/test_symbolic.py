"""The CasADi transcription against Pinocchio at random states."""

import numpy as np
import pytest
from conftest import random_state

from harpy.dynamics.symbolic import HarpySymbolic, SymbolicModel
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
