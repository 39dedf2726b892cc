"""Bad input raises the project's own exception types, with messages that help."""

import numpy as np
import pytest

import harpy
from harpy.errors import HarpyError, InputError, ModelError, ParameterError, UnknownNameError
from harpy.params import Parameters


def test_missing_urdf(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        harpy.load(tmp_path / "nope.urdf")


def test_malformed_urdf(tmp_path):
    path = tmp_path / "bad.urdf"
    path.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ModelError, match="malformed"):
        harpy.load(path)


def test_urdf_of_another_robot(tmp_path):
    path = tmp_path / "other.urdf"
    path.write_text("<robot name='x'><link name='a'/><link name='b'/><joint name='j'"
                    " type='revolute'><parent link='a'/><child link='b'/><axis xyz='0 1 0'/>"
                    "<limit lower='-1' upper='1' effort='1' velocity='1'/></joint></robot>")
    with pytest.raises(ModelError, match="torso_pitch"):
        harpy.load(path)


def test_unknown_names_list_the_valid_ones(robot):
    q = robot.neutral()
    with pytest.raises(UnknownNameError, match="valid feet: left, right"):
        robot.foot_position(q, "middle")
    with pytest.raises(UnknownNameError, match="hip_x, hip_z"):
        robot.index("ankle")
    with pytest.raises(UnknownNameError):
        robot.single_support("front")
    assert isinstance(UnknownNameError("x"), KeyError)


@pytest.fixture(scope="module")
def trusting_robot():
    return harpy.load(assume_finite=True)


@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros(8), np.zeros((7, 2)), np.zeros((7, 7)),
                                 np.zeros((1, 7)), "abc", 3.0])
def test_wrong_sizes(robot, trusting_robot, bad):
    for checked in (robot, trusting_robot):
        with pytest.raises(InputError, match="q"):
            checked.mass_matrix(bad)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_inputs(robot, value):
    q = robot.neutral()
    v = np.zeros(7)
    v[3] = value
    with pytest.raises(InputError, match="NaN or inf"):
        robot.bias(q, v)
    with pytest.raises(InputError, match="thrust"):
        robot.double_support(q, np.zeros(7), np.zeros(4), value)


def test_assume_finite_skips_only_the_nan_scan(robot, trusting_robot):
    q = robot.neutral()
    np.testing.assert_array_equal(trusting_robot.mass_matrix(q), robot.mass_matrix(q))
    q[2] = np.nan
    assert np.isnan(trusting_robot.mass_matrix(q)).any()
    with pytest.raises(InputError, match="NaN or inf"):
        robot.mass_matrix(q)
    # Lists and integer arrays are still converted (and then checked).
    with pytest.raises(InputError, match="NaN or inf"):
        trusting_robot.mass_matrix(list(q))


def test_lists_are_accepted(robot):
    np.testing.assert_allclose(robot.com(list(robot.neutral())), robot.com(robot.neutral()))


@pytest.mark.parametrize("section, name, value, match", [
    ("body", "m_T", 0.0, "positive"),
    ("body", "l_1", -0.1, "positive"),
    ("limits", "mu_s", -0.2, "positive"),
    ("limits", "thrust_min", 9.0, "lower bound"),
    ("double_support", "damping", -1.0, "negative"),
    ("body", "l_2b", 0.3, "parallelogram"),
    ("mpc", "input_block", 2.5, "whole number"),
    ("mpc", "horizon", 0, "positive"),
])
def test_non_physical_parameters(section, name, value, match):
    with pytest.raises(ParameterError, match=match):
        Parameters.from_dict({section: {name: value}})


def test_unknown_parameters_list_the_valid_ones(tmp_path):
    with pytest.raises(ParameterError, match="valid names"):
        Parameters.from_dict({"body": {"mass": 1.0}})
    path = tmp_path / "p.toml"
    path.write_text("[limits]\ntorque_limit = 'big'\n")
    with pytest.raises(ParameterError, match="N m"):
        Parameters.from_toml(path)
    path.write_text("[limits\n")
    with pytest.raises(ParameterError, match="TOML"):
        Parameters.from_toml(path)


def test_every_error_is_a_harpy_error():
    for kind in (InputError, ModelError, ParameterError, UnknownNameError):
        assert issubclass(kind, HarpyError)
