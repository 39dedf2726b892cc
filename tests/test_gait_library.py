"""Gait libraries and step-to-step control: interpolation between members, the library
file, and the speed regulator's choice of the next gait from the step walked before a touchdown."""

import dataclasses
import math

import numpy as np
import pytest

from harpy.control.gait import GaitFileError, load_gait
from harpy.control.gait_library import GaitLibrary, interpolate, load_walking_gait
from harpy.control.interface import Measurement
from harpy.control.step_to_step import SpeedRegulator
from harpy.errors import ParameterError
from harpy.params import Parameters


@pytest.fixture(scope="module")
def library():
    """The paper's gait and copies of it run 10% slower and faster (time scaled: the same
    path, every rate scaled), a library of three speeds; the speeds' values matter here,
    not the physics of the copies."""
    gait = load_gait("paper")

    def scaled(factor: float):
        ss_duration = gait.ss_duration / factor
        return dataclasses.replace(
            gait, speed=gait.step_length / (ss_duration + gait.ds_duration),
            ss_duration=ss_duration,
            ds_duration=gait.ds_duration, v0=gait.v0 * factor, ss_v=gait.ss_v * factor,
            ss_times=gait.ss_times / factor, source=f"the paper's gait x {factor}")

    return GaitLibrary(gaits=(scaled(0.9), gait, scaled(1.1)), nominal=1)


def test_the_library_interpolates_every_number_between_its_members(library):
    slow, nominal, fast = library.gaits
    assert library.at(nominal.speed) is nominal
    assert library.at(0.0) is slow and library.at(10.0) is fast  # held beyond the ends
    middle = library.at(0.5 * (nominal.speed + fast.speed))
    np.testing.assert_allclose(middle.v0, 0.5 * (nominal.v0 + fast.v0), rtol=1e-14)
    np.testing.assert_allclose(middle.bezier.coefficients, nominal.bezier.coefficients)
    assert middle.ss_duration == pytest.approx(0.5 * (nominal.ss_duration + fast.ss_duration))
    quarter = interpolate(slow, nominal, 0.25)
    np.testing.assert_allclose(quarter.ss_v, 0.75 * slow.ss_v + 0.25 * nominal.ss_v)


def test_a_library_file_round_trips_and_is_what_a_walk_loads(library, tmp_path):
    path = library.save(tmp_path / "library.json")
    again = load_walking_gait(path)
    assert isinstance(again, GaitLibrary) and again.nominal == library.nominal
    np.testing.assert_array_equal(again.speeds, library.speeds)
    for mine, theirs in zip(again.gaits, library.gaits, strict=True):
        np.testing.assert_array_equal(mine.ss_v, theirs.ss_v)
    # A gait file is a gait; a library's nominal is what load_gait gives of it.
    assert load_gait(path).speed == library.nominal_gait.speed
    assert not isinstance(load_walking_gait("paper"), GaitLibrary)


def test_a_library_of_mixed_gaits_is_refused(library):
    slow, nominal, fast = library.gaits
    with pytest.raises(GaitFileError, match="increasing speed"):
        GaitLibrary(gaits=(fast, nominal), nominal=0)
    other = dataclasses.replace(fast, ds_u=fast.ds_u[:5], ds_thrust=fast.ds_thrust[:5],
                                ds_times=fast.ds_times[:5])
    with pytest.raises(GaitFileError, match="different structure"):
        GaitLibrary(gaits=(slow, nominal, other), nominal=1)


def test_the_regulator_walks_the_gait_of_the_speed_the_robot_walked(robot, library):
    """The first touchdown has no whole step behind it: the nominal gait. After a step
    walked at the fast gait's speed, the fast gait with gain 1 and halfway with gain 0.5;
    gain 0 keeps the nominal gait whatever the speed."""
    slow, nominal, fast = library.gaits
    hip_x = robot.index("hip_x")

    def touchdowns(regulator, speed):
        """Two touchdowns one nominal step period apart, the hip travelling at speed."""
        period = nominal.ss_duration + nominal.ds_duration
        chosen = []
        for k in range(2):
            q = nominal.q0.copy()
            q[hip_x] = 1.0 + k * speed * period
            chosen.append(regulator.next_gait(2.0 + k * period,
                                              Measurement(q, nominal.v0, (True, True))))
        return chosen

    def regulator(gain):
        return SpeedRegulator(robot, library, gain)

    first, second = touchdowns(regulator(1.0), fast.speed)
    assert first is nominal and second.speed == pytest.approx(fast.speed, abs=1e-12)
    assert touchdowns(regulator(1.0), nominal.speed)[1].speed == pytest.approx(
        nominal.speed, abs=1e-12)
    assert touchdowns(regulator(0.5), fast.speed)[1].speed == pytest.approx(
        0.5 * (nominal.speed + fast.speed), abs=1e-12)
    assert touchdowns(regulator(0.5), slow.speed)[1].speed < nominal.speed
    assert touchdowns(regulator(0.0), fast.speed)[1].speed == nominal.speed
    with pytest.raises(Exception, match="gain"):
        SpeedRegulator(robot, library, 1.5)


def test_the_parameters_take_every_gain_the_regulator_takes():
    """[step_to_step] gain reads 0 (the nominal gait always) to 1, as SpeedRegulator does,
    and refuses a negative or non-finite gain in one line naming the field."""
    for gain in (0.0, 0.5, 1.0):
        assert Parameters.from_dict({"step_to_step": {"gain": gain}}).step_to_step.gain == gain
    for gain in (-0.1, math.nan, 1.5):
        with pytest.raises(ParameterError, match=r"step_to_step\.gain"):
            Parameters.from_dict({"step_to_step": {"gain": gain}})


def test_a_walk_over_the_packaged_library_follows_the_speed_it_walked(robot):
    """A forward push in step 1 speeds that step up: the touchdown ending it chooses a
    faster gait of the library for step 2 (a DS target and virtual constraints of that
    speed); unpushed, every step stays within 1% of the nominal speed's gait."""
    from harpy.cli import parse_push
    from harpy.sim.walk import WalkOptions, run_walk

    library = load_walking_gait("thrust-library")
    nominal = library.nominal_gait.speed
    calm = run_walk(robot, library, WalkOptions(steps=4)).summary
    assert not calm["fell"]
    assert all(abs(step["gait_speed_mps"] - nominal) < 0.01 * nominal
               for step in calm["steps"])
    pushed = run_walk(robot, library, WalkOptions(steps=4, push=parse_push(
        "impulse=0.1,angle=0,step=1,phase=0.5"))).summary
    steps = pushed["steps"]
    assert steps[1]["speed_mps"] > calm["steps"][1]["speed_mps"] + 0.02
    assert steps[2]["gait_speed_mps"] > calm["steps"][2]["gait_speed_mps"] + 0.01
    fixed = run_walk(robot, library, WalkOptions(steps=4, step_to_step=False, push=parse_push(
        "impulse=0.1,angle=0,step=1,phase=0.5"))).summary
    assert all(step["gait_speed_mps"] == nominal for step in fixed["steps"])
