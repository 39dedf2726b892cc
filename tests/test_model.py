"""The model against the paper's table, against yourdfpy, and the basic dynamics terms."""

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from conftest import random_state

import harpy
from harpy.dynamics.urdf import packaged_urdf_path, urdf_text
from harpy.params import Parameters, describe_parameters


def test_checked_in_urdf_is_what_the_generator_writes():
    assert packaged_urdf_path().read_text() == urdf_text(), (
        "urdf/harpy.urdf is stale: run python urdf/generate.py")


def test_total_mass_and_lengths_match_the_table(robot):
    body = robot.params.body
    assert robot.total_mass() == pytest.approx(0.300 + 0.200 + 2 * 0.100, abs=1e-12)
    q = np.zeros(7)
    q[robot.index("hip_z")] = 1.0
    # Straight legs hang l_1 + l_2a below the hip; the thruster sits 2 l_T above it.
    for foot in robot.feet:
        np.testing.assert_allclose(robot.foot_position(q, foot), [0.0, 1.0 - 0.18 - 0.32],
                                   atol=1e-14)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    thruster = data.oMf[robot.model.getFrameId("thruster")].translation
    np.testing.assert_allclose(thruster, [0, 0, 1.0 + 2 * body.l_T], atol=1e-14)
    knee = data.oMi[robot.model.getJointId("left_knee")].translation
    np.testing.assert_allclose(knee, [0, 0, 1.0 - 0.18], atol=1e-14)
    # COM of the upright robot with hanging legs: torso rod 0.3 kg at +l_T, legs below.
    expected_com_z = 1.0 + (0.3 * 0.10 - 2 * 0.05 * 0.09 - 2 * 0.05 * (0.18 + 0.16)) / 0.7
    assert robot.com(q)[1] == pytest.approx(expected_com_z, abs=1e-14)


def test_mass_matrix_is_symmetric_positive_definite(robot, rng):
    for _ in range(50):
        q, _ = random_state(robot, rng)
        mass = robot.mass_matrix(q)
        np.testing.assert_array_equal(mass, mass.T)
        assert np.linalg.eigvalsh(mass).min() > 0.0
        # The hip translations carry the whole mass.
        np.testing.assert_allclose(np.diag(mass)[:2], [0.7, 0.7], atol=1e-14)


def test_pinocchio_kinematics_match_yourdfpy(robot, rng):
    urdf = yourdfpy.URDF.load(str(packaged_urdf_path()), load_meshes=False,
                              build_scene_graph=True)
    data = robot.model.createData()
    links = [f for f in robot.model.frames if f.type == pin.FrameType.BODY]
    assert {f.name for f in links} == set(urdf.link_map)
    for _ in range(10):
        q, _ = random_state(robot, rng)
        urdf.update_cfg(robot.named(q))
        pin.framesForwardKinematics(robot.model, data, q)
        for frame in links:
            expected = urdf.get_transform(frame_to=frame.name, frame_from="world")
            actual = data.oMf[robot.model.getFrameId(frame.name)].homogeneous
            np.testing.assert_allclose(actual, expected, atol=1e-12, err_msg=frame.name)


def test_foot_jacobian_and_drift_against_finite_differences(robot, rng):
    eps = 1e-6
    for _ in range(5):
        q, v = random_state(robot, rng)
        for foot in robot.feet:
            jacobian = robot.foot_jacobian(q, foot)
            numeric = np.column_stack([
                (robot.foot_position(pin.integrate(robot.model, q, eps * e), foot)
                 - robot.foot_position(pin.integrate(robot.model, q, -eps * e), foot)) / (2 * eps)
                for e in np.eye(7)])
            np.testing.assert_allclose(jacobian, numeric, atol=1e-8)
            # dJ v = d/dt (J v) at zero acceleration.
            dt = 1e-6
            ahead = robot.foot_jacobian(pin.integrate(robot.model, q, dt * v), foot) @ v
            behind = robot.foot_jacobian(pin.integrate(robot.model, q, -dt * v), foot) @ v
            np.testing.assert_allclose(robot.foot_drift(q, v, foot), (ahead - behind) / (2 * dt),
                                       atol=1e-6)


def test_bias_is_gravity_plus_coriolis(robot, rng):
    q, v = random_state(robot, rng)
    gravity = robot.bias(q, np.zeros(7))
    np.testing.assert_allclose(gravity[:2], [0.0, 0.7 * 9.81], atol=1e-12)
    # Coriolis terms are quadratic in v: h(q, 2v) - g = 4 (h(q, v) - g).
    np.testing.assert_allclose(robot.bias(q, 2 * v) - gravity, 4 * (robot.bias(q, v) - gravity),
                               atol=1e-12)
    # Energy conservation with inputs off requires v^T C(q, v) v = 1/2 v^T dM/dt v.
    dt = 1e-6
    dmass = (robot.mass_matrix(q + dt * v) - robot.mass_matrix(q - dt * v)) / (2 * dt)
    assert v @ (robot.bias(q, v) - gravity) == pytest.approx(0.5 * v @ dmass @ v, rel=1e-6)


def test_actuation_and_thrust_maps(robot, rng):
    B = robot.actuation_matrix()
    assert B.shape == (7, 4)
    for column, name in enumerate(robot.actuated_joint_names):
        np.testing.assert_array_equal(B[:, column], np.eye(7)[robot.index(name)])
    q, _ = random_state(robot, rng)
    pitch = q[robot.index("torso_pitch")]
    # Thrust along the torso axis, its line through the hip: no moment on any joint.
    np.testing.assert_allclose(robot.thrust_map(q), [np.sin(pitch), np.cos(pitch), 0, 0, 0, 0, 0],
                               atol=1e-14)


def test_energy_terms(robot, rng):
    q, v = random_state(robot, rng)
    energy = robot.energy(q, v)
    assert energy.kinetic == pytest.approx(0.5 * v @ robot.mass_matrix(q) @ v, rel=1e-12)
    assert energy.potential == pytest.approx(0.7 * 9.81 * robot.com(q)[1], rel=1e-12)


def test_neutral_stands_on_both_feet(robot):
    q = robot.neutral()
    for foot in robot.feet:
        assert robot.foot_position(q, foot)[1] == pytest.approx(0.0, abs=1e-12)
    assert robot.foot_position(q, "left")[0] > robot.foot_position(q, "right")[0]
    limits = robot.params.limits
    for leg in robot.feet:
        assert limits.knee_min <= q[robot.index(f"{leg}_knee")] <= limits.knee_max


def test_swap_legs_is_an_involution_that_exchanges_feet(robot, rng):
    q, v = random_state(robot, rng)
    swapped = robot.swap_legs(q)
    np.testing.assert_array_equal(robot.swap_legs(swapped), q)
    np.testing.assert_allclose(robot.foot_position(swapped, "left"),
                               robot.foot_position(q, "right"), atol=1e-15)
    # The torques swap with the joints they act on.
    u = rng.normal(size=4)
    np.testing.assert_array_equal(robot.actuation_matrix() @ robot.swap_inputs(u),
                                  robot.swap_legs(robot.actuation_matrix() @ u))
    relabel = robot.relabeling_matrix()
    np.testing.assert_array_equal(relabel @ np.concatenate([q, v]),
                                  np.concatenate([swapped, robot.swap_legs(v)]))
    # Swapping identical legs changes nothing physical.
    assert robot.energy(swapped, robot.swap_legs(v)).total == pytest.approx(
        robot.energy(q, v).total, rel=1e-14)


def test_summary_names_masses_coordinates_frames_and_limits(robot):
    text = repr(robot)
    for needle in ("0.700 kg", "torso_pitch", "left_knee", "left_foot", "thruster", "mu_s",
                   "N m", "10 ms"):
        assert needle in text


def test_parameters_describe_every_field_with_a_unit():
    text = describe_parameters()
    params = Parameters()
    for section in dataclasses.fields(params):
        for f in dataclasses.fields(getattr(params, section.name)):
            assert f.name in text
            assert f.metadata["unit"]


def test_model_from_other_parameters_changes_the_dynamics():
    light = harpy.load(params=Parameters.from_dict({"body": {"m_T": 0.1}}))
    assert light.total_mass() == pytest.approx(0.5)


def test_a_urdf_file_brings_its_own_masses_and_lengths(tmp_path):
    """robot.params.body is what the file was written for: the leg inverse kinematics of
    neutral() then puts the feet on the ground, and a gait compares the right values."""
    assert harpy.load(packaged_urdf_path()).params == Parameters()  # the default gait fits
    other = Parameters.from_dict({"body": {"l_1": 0.2, "m_T": 0.35, "l_2a": 0.3,
                                           "l_2b": 0.3}})
    path = tmp_path / "other.urdf"
    path.write_text(urdf_text(other))
    robot = harpy.load(path)  # default params: only the file knows the new body
    assert robot.params.body == other.body
    assert robot.total_mass() == pytest.approx(other.body.total_mass, rel=1e-12)
    q = robot.neutral()
    for foot in robot.feet:
        assert robot.foot_position(q, foot)[1] == pytest.approx(0.0, abs=1e-12)
    assert "femur 0.05 kg x 0.2 m" in repr(robot)
    # Looks and limits are the file's own business: another colour and knee range still load.
    restyled = urdf_text(other).replace("0.85 0.33 0.10 1", "0.1 0.8 0.1 1").replace(
        'lower="0" upper="2.6"', 'lower="0" upper="2.2"')
    assert restyled != urdf_text(other)
    path.write_text(restyled)
    assert harpy.load(path).params.body == other.body
