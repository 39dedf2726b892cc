"""The impact map and DS dynamics on a second robot: Bolt from example-robot-data
(free-flyer base, nq = 13, nv = 12, 3-D point feet FL_FOOT and FR_FOOT)."""

import numpy as np
import pinocchio as pin
import pytest

from harpy.dynamics import PointContacts
from harpy.dynamics.coulomb import Friction
from harpy.errors import UnknownNameError

FEET = ("FL_FOOT", "FR_FOOT")


@pytest.fixture(scope="module")
def bolt():
    import example_robot_data

    wrapper = example_robot_data.load("bolt")
    return wrapper.model, wrapper.q0.copy()


def random_bolt_state(model, q0, rng):
    q = pin.integrate(model, q0, 0.1 * rng.normal(size=model.nv))
    return q, rng.normal(size=model.nv)


def test_bolt_impact_invariants(bolt, rng):
    model, q0 = bolt
    contacts = PointContacts(model, FEET, axes="xyz")
    data = model.createData()
    for _ in range(10):
        q, v_minus = random_bolt_state(model, q0, rng)
        result = contacts.impact(q, v_minus)
        J = contacts.jacobian(q)
        impulses = np.concatenate([result.impulses[f] for f in FEET])
        assert J.shape == (6, 12)
        np.testing.assert_allclose(J @ result.v_plus, 0.0, atol=1e-12)
        M = pin.crba(model, data, q)
        np.testing.assert_allclose(M @ (result.v_plus - v_minus), J.T @ impulses, atol=1e-11)
        kinetic = [0.5 * w @ M @ w for w in (v_minus, result.v_plus)]
        assert kinetic[1] <= kinetic[0] + 1e-12


def test_bolt_constrained_dynamics_matches_kkt_and_derivatives(bolt, rng):
    model, q0 = bolt
    damping = 50.0
    contacts = PointContacts(model, FEET, axes="xyz", damping=damping)
    data = model.createData()
    q, v = random_bolt_state(model, q0, rng)
    tau = np.concatenate([np.zeros(6), rng.normal(size=6)])
    result = contacts.dynamics(q, v, tau)
    J, drift = contacts.jacobian(q), contacts.drift(q, v)
    M, h = pin.crba(model, data, q), pin.nonLinearEffects(model, data, q, v)
    kkt = np.block([[M, -J.T], [J, np.zeros((6, 6))]])
    solution = np.linalg.solve(kkt, np.concatenate([tau - h, -drift - damping * J @ v]))
    np.testing.assert_allclose(result.a, solution[:12], rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(np.concatenate([result.forces[f] for f in FEET]), solution[12:],
                               rtol=1e-8, atol=1e-8)
    # Eq. (5) holds: J a + dJ v + d J v = 0.
    np.testing.assert_allclose(J @ result.a + drift + damping * J @ v, 0.0, atol=1e-8)

    _, derivatives = contacts.dynamics_derivatives(q, v, tau)
    eps = 1e-6
    numeric = np.column_stack([
        (contacts.dynamics(pin.integrate(model, q, eps * e), v, tau).a
         - contacts.dynamics(pin.integrate(model, q, -eps * e), v, tau).a) / (2 * eps)
        for e in np.eye(model.nv)])
    np.testing.assert_allclose(derivatives.da_dq, numeric, atol=1e-4 * max(1, abs(numeric).max()))


def test_generic_contacts_reject_unknown_frames(bolt):
    model, _ = bolt
    with pytest.raises(UnknownNameError, match="FL_FOOT"):
        PointContacts(model, ["left_toe"])


def test_bolt_unilateral_coulomb_contacts(bolt, rng):
    """Bolt's 3-D feet through Pinocchio's ADMM: every force inside its cone, a sticking
    foot still, a separating one unloaded and leaving, a sliding one on the cone's edge with
    its slip against its friction; complementarity impacts never add kinetic energy."""
    model, q0 = bolt
    friction = Friction(mu_s=0.6, mu_k=0.6)  # at rest, both: one cone for the whole solve
    contacts = PointContacts(model, FEET, axes="xyz", friction=friction)
    data = model.createData()
    modes_seen = set()
    for _ in range(12):
        q, v = random_bolt_state(model, q0, rng)
        tau = np.concatenate([np.zeros(6), rng.normal(scale=2.0, size=6)])
        result = contacts.complementarity_dynamics(q, np.zeros(model.nv), tau)
        sigma = contacts.jacobian(q) @ result.a + contacts.drift(q, np.zeros(model.nv))
        for k, foot in enumerate(FEET):
            force, response = result.forces[foot], sigma[3 * k:3 * k + 3]
            scale = 1e-6 * (1.0 + np.abs(sigma).max() + np.abs(force).max())
            assert np.linalg.norm(force[:2]) <= friction.mu_s * force[2] + scale
            mode = result.modes[foot]
            modes_seen.add(mode)
            if mode == "stick":
                np.testing.assert_allclose(response, 0.0, atol=scale)
            elif mode == "separate":
                np.testing.assert_allclose(force, 0.0, atol=scale)
                assert response[2] >= -scale
            else:
                assert np.linalg.norm(force[:2]) == pytest.approx(friction.mu_s * force[2],
                                                                  rel=1e-6)
                assert abs(response[2]) <= scale and force[:2] @ response[:2] < 0
        impact = contacts.complementarity_impact(q, v)
        M = pin.crba(model, data, q)
        assert impact.v_plus @ M @ impact.v_plus <= v @ M @ v * (1 + 1e-9)
        normal_speeds = (contacts.jacobian(q) @ impact.v_plus)[2::3]
        assert np.all(normal_speeds >= -1e-7)
    assert len(modes_seen) >= 2

