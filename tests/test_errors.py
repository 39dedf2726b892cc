"""Bad input raises the project's own exception types, with messages that help."""

import numpy as np
import pinocchio as pin
import pytest

import harpy
from harpy.dynamics import PointContacts
from harpy.dynamics.urdf import urdf_text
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


@pytest.mark.parametrize(("edit", "named"), [
    (('<origin xyz="0 0 -0.18" rpy="0 0 0"/>', '<origin xyz="0 0 -0.2" rpy="0 0 0"/>'),
     "joint right_knee"),  # the right leg is written first: now longer than the left
    (('iyy="0.001"', 'iyy="0.0012"'), "joint torso_pitch"),  # not a uniform rod
    (('<mass value="0.05"/>', '<mass value="0.06"/>'), "joint right_hip"),  # uneven leg split
    (('<mass value="0.3"/>', '<mass value="0"/>'), "m_T"),
    (('<joint name="right_knee" type="revolute">', '<joint name="right_knee" type="prismatic">'),
     "JointModelPY"),
])
def test_urdf_not_of_the_generators_form(tmp_path, edit, named):
    path = tmp_path / "edited.urdf"
    text = urdf_text()
    assert edit[0] in text
    path.write_text(text.replace(*edit, 1))
    with pytest.raises(ModelError, match=named):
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


# Each call with the argument it checks filled by ``x``: the first three take the fast path
# (validation.FAST_PATH_MISSES), com and double_support the full check.
CHECKED_CALLS = {
    "mass_matrix": lambda robot, x: robot.mass_matrix(x),
    "bias q": lambda robot, x: robot.bias(x, np.zeros(7)),
    "bias v": lambda robot, x: robot.bias(robot.neutral(), x),
    "foot_jacobian": lambda robot, x: robot.foot_jacobian(x, "left"),
    "com": lambda robot, x: robot.com(x),
    "double_support v": lambda robot, x: robot.double_support(robot.neutral(), x, np.zeros(4), 0),
}


@pytest.mark.parametrize("call", CHECKED_CALLS)
@pytest.mark.parametrize("bad", [np.zeros(6), np.zeros(8), np.zeros((7, 2)), np.zeros((7, 7)),
                                 np.zeros((1, 7)), "abc", 3.0, None, [0.0] * 6,
                                 np.array([None] * 7), np.zeros(7, dtype=complex)],
                         ids=repr)
def test_wrong_sizes_and_types(robot, call, bad):
    with pytest.raises(InputError, match=r"\b[qv]\b"):
        CHECKED_CALLS[call](robot, bad)


@pytest.mark.parametrize("call", CHECKED_CALLS)
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_inputs(robot, call, value):
    # A NaN or an inf in any one element, in an array (native or byte-swapped) or a list; and
    # two infinities that would cancel in a naive check of the sum.
    for index in range(7):
        x = np.zeros(7)
        x[index] = value
        for given in (x, list(x), x.astype(">f8")):
            with pytest.raises(InputError, match="NaN or inf"):
                CHECKED_CALLS[call](robot, given)
    with pytest.raises(InputError, match="NaN or inf"):
        CHECKED_CALLS[call](robot, np.array([np.inf, -np.inf, 0, 0, 0, 0, 0]))


def test_non_finite_thrust(robot):
    with pytest.raises(InputError, match="thrust"):
        robot.double_support(robot.neutral(), np.zeros(7), np.zeros(4), np.nan)


@pytest.mark.parametrize("call", CHECKED_CALLS)
def test_other_array_likes_give_the_same_numbers(robot, call):
    rng = np.random.default_rng(3)
    x = robot.neutral() + 0.1 * rng.normal(size=7)

    def numbers(result):
        return result.a if call.startswith("double_support") else result

    expected = numbers(CHECKED_CALLS[call](robot, x))
    # A (7, 1) column is a vector to Pinocchio, and so to harpy. Pinocchio misreads a
    # byte-swapped array (eigenpy 3.13 takes its bytes as native), so harpy converts it.
    for other in (list(x), tuple(x), np.repeat(x, 2)[::2], np.array(x, dtype=object),
                  x[:, None], x.astype(">f8")):
        result = numbers(CHECKED_CALLS[call](robot, other))
        np.testing.assert_allclose(result, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("speed", [2e6, 1e200, 1e308])
@pytest.mark.parametrize("as_list", [False, True], ids=["fast path", "full check"])
def test_absurd_speeds_are_refused_not_answered_with_nan(robot, speed, as_list):
    v = np.zeros(7)
    v[:2] = speed  # 1e308 is finite, though its squared norm overflows to inf
    with pytest.raises(InputError, match="units of v"):
        robot.bias(robot.neutral(), list(v) if as_list else v)


U = np.zeros(4)
# Every call that takes a velocity v, with the rest of what it takes.
VELOCITY_CALLS = {
    "contact_dynamics": lambda robot, q, v: robot.contact_dynamics(q, v, U, 0.0),
    "double_support": lambda robot, q, v: robot.double_support(q, v, U, 0.0),
    "double_support_step": lambda robot, q, v: robot.double_support_step(q, v, U, 0.0, 1e-3),
    "double_support_derivatives": lambda robot, q, v: robot.double_support_derivatives(
        q, v, U, 0.0),
    "impact": lambda robot, q, v: robot.impact(q, v),
    "forward_dynamics": lambda robot, q, v: robot.forward_dynamics(q, v, U),
    "energy": lambda robot, q, v: robot.energy(q, v),
    "com_drift": lambda robot, q, v: robot.com_drift(q, v),
    "PointContacts.dynamics": lambda robot, q, v: robot.double_support_contacts.dynamics(
        q, v, np.zeros(7)),
    "PointContacts.complementarity_impact": lambda robot, q, v: robot.contacts(
        robot.feet).complementarity_impact(q, v),
    "single_support.forward_dynamics": lambda robot, q, v: robot.single_support(
        "right").forward_dynamics(q[2:], v[2:], U),
}


@pytest.mark.parametrize("call", VELOCITY_CALLS)
@pytest.mark.parametrize("speed", [2e6, 1e200])
def test_every_call_refuses_absurd_speeds_as_bias_does(robot, call, speed):
    """|v| = 1e200 gave NaN accelerations and forces without a word."""
    v = np.zeros(7)
    v[3:5] = speed  # joint rates
    with pytest.raises(InputError, match="units of v"):
        VELOCITY_CALLS[call](robot, robot.neutral(), v)
    VELOCITY_CALLS[call](robot, robot.neutral(), v / speed)  # 1.4 rad/s: answered


@pytest.mark.parametrize(("damping", "match"), [
    (float("nan"), "must be finite"), (float("inf"), "must be finite"),
    ("1", "must be a number"), (True, "must be a number"), (-1.0, "negative")], ids=repr)
def test_contact_damping_must_be_a_finite_nonnegative_number(robot, damping, match):
    with pytest.raises(InputError, match=match):
        PointContacts(robot.model, ["left_foot"], damping=damping)


def test_fast_speeds_below_the_bound_get_pinocchios_answer(robot):
    from harpy.dynamics.robot import SPEED_BOUND

    q, v = robot.neutral(), np.full(7, 0.3 * SPEED_BOUND)
    expected = pin.nonLinearEffects(robot.model, robot.model.createData(), q, v)
    np.testing.assert_array_equal(robot.bias(q, v), expected)
    np.testing.assert_array_equal(robot.bias(q, list(v)), expected)


@pytest.mark.parametrize("bad", [np.ones(7, dtype=bool), [True] * 7, ["0.1"] * 7,
                                 np.array(["0"] * 7), [0.0] * 6 + [False]], ids=repr)
def test_booleans_and_strings_are_not_numbers(robot, bad):
    with pytest.raises(InputError, match="booleans or strings"):
        robot.com(bad)


@pytest.mark.parametrize("thrust", ["1.0", True, np.True_, b"1"], ids=repr)
def test_thrust_must_be_a_number(robot, thrust):
    with pytest.raises(InputError, match="thrust must be a number"):
        robot.generalized_force(robot.neutral(), np.zeros(4), thrust)


@pytest.mark.parametrize(("urdf", "match"), [(123, "str or Path"), ("/tmp", "directory"),
                                             ("", "empty path")])
def test_load_refuses_what_is_not_a_urdf_path(urdf, match):
    with pytest.raises(HarpyError, match=match):
        harpy.load(urdf)


def test_unknown_foot_in_the_fast_path(robot):
    with pytest.raises(UnknownNameError, match="valid feet: left, right"):
        robot.foot_jacobian(robot.neutral(), "middle")
    with pytest.raises(UnknownNameError, match="valid feet"):
        robot.foot_jacobian(robot.neutral(), ["left"])


def test_contact_sets_are_distinct_feet(robot):
    q, v = robot.neutral(), np.ones(7)
    one_point = robot.impact(q, v, feet=("right",))
    np.testing.assert_array_equal(robot.impact(q, v, feet="right").v_plus, one_point.v_plus)
    with pytest.raises(InputError, match="more than once"):  # its KKT system is singular
        robot.impact(q, v, feet=("left", "left"))
    with pytest.raises(InputError, match="at least one"):
        robot.impact(q, v, feet=())
    with pytest.raises(InputError, match="more than once"):
        PointContacts(robot.model, ["left_foot", "right_foot"], labels=["a", "a"])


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
