"""The SS rollout (harpy.sim.rollout) against the per-period path, its reference: the same
walks, the same numbers; the events it leaves to the per-period path happen as they did."""

from dataclasses import asdict, replace

import numpy as np
import pytest

import harpy
from harpy.control.gait import load_gait
from harpy.control.gait_library import load_walking_gait
from harpy.dynamics.robot import CANONICAL_STANCE
from harpy.errors import InputError
from harpy.params import Parameters
from harpy.sim.hybrid import HybridSimulator, SimulationSettings
from harpy.sim.plant import ContactPlant
from harpy.sim.rollout import SsRollout
from harpy.sim.walk import Push, PushDisturbance, WalkOptions, build_simulator

# What the per-period path and the rollout part by: the same arithmetic in another order
# (the rollout's CasADi products against numpy's, 1e-16 a sample), grown over the walk.
TOLERANCE = 1e-9
# The walks' own: each other number of periods is two more kernels to compile.
PERIODS = SimulationSettings().rollout_periods


@pytest.fixture(scope="module")
def gait():
    return load_gait("paper")


def walk(robot, walking, options, periods, plant_robot=None, substeps=None, stop=None):
    """The walk of ``options`` with ``periods`` SS periods a rollout (0: none)."""
    made = build_simulator(robot, walking, options, plant_robot)
    settings = replace(made.settings, rollout_periods=periods,
                       substeps=substeps or made.settings.substeps)
    simulator = HybridSimulator(robot, made.gait, made.ss_controller, made.ds_controller,
                                settings=settings, disturbance=made.disturbance,
                                plant=ContactPlant(made.plant.robot, settings.substeps),
                                step_to_step=made.supervisor.step_to_step)
    assert (simulator.rollout is None) == (periods == 0)
    return simulator.run(options.steps, stop=stop)


def assert_same_walks(log, reference, tolerance=TOLERANCE):
    """Every sample and report alike: discrete outcomes exactly, numbers to ``tolerance``."""
    assert (log.fell, log.fall_cause) == (reference.fell, reference.fall_cause)
    arrays, expected = log.arrays(), reference.arrays()
    assert arrays.keys() == expected.keys()
    for key, values in expected.items():
        assert arrays[key].shape == values.shape, key
        if values.dtype.kind == "f":
            np.testing.assert_allclose(arrays[key], values, rtol=0, atol=tolerance, err_msg=key)
        else:
            np.testing.assert_array_equal(arrays[key], values, err_msg=key)
    assert len(log.steps) == len(reference.steps)
    for report, expected_report in zip(log.steps, reference.steps, strict=True):
        compare(asdict(report), asdict(expected_report), tolerance, f"step {report.index}")


def compare(value, expected, tolerance, where):
    if isinstance(expected, dict):
        assert value.keys() == expected.keys(), where
        for key in expected:
            compare(value[key], expected[key], tolerance, f"{where}.{key}")
    elif isinstance(expected, list | tuple):
        assert len(value) == len(expected), where
        for k, (a, b) in enumerate(zip(value, expected, strict=True)):
            compare(a, b, tolerance, f"{where}[{k}]")
    elif isinstance(expected, float) and not isinstance(value, bool):
        if "_us_" in where:  # the MPC's solve times: measured, not computed
            return
        assert value == pytest.approx(expected, rel=0, abs=tolerance, nan_ok=True), where
    else:
        assert value == expected, where


@pytest.mark.parametrize("options", [
    WalkOptions(steps=3),
    # The reference's push: the stance foot lifts off for 0.2 ms and slides after it.
    WalkOptions(steps=4, phase_from_legs=True,
                push=Push("impulse", 0.15, step=2, phase=0.9)),
    # A force held over many periods (none rolled out), the standard control.
    WalkOptions(steps=3, erg=False, push=Push("force", 1.5, angle=180.0, step=1, phase=0.3,
                                              duration=0.05)),
], ids=["nominal", "impulse", "force, standard control"])
def test_the_rollout_walks_as_the_per_period_path(robot, gait, options):
    reference = walk(robot, gait, options, periods=0)
    log = walk(robot, gait, options, periods=PERIODS)
    assert_same_walks(log, reference, 1e-8 if options.push else TOLERANCE)
    assert sum(report.pushed for report in log.steps) == (1 if options.push else 0)


@pytest.mark.parametrize("true_body", [{"body": {"m_T": 0.33}},
                                       {"limits": {"mu_s": 0.37, "mu_k": 0.3}}],
                         ids=["heavy torso", "slippery floor"])
def test_the_rollout_walks_another_body_as_the_per_period_path(robot, gait, true_body):
    """The plant's body is an input of the rollout, as of the plant's own kernels; on a
    floor that lets the stance foot slide in SS, the rollout stops where its force leaves
    the cone."""
    plant_robot = harpy.load(params=Parameters.from_dict(true_body))
    options = WalkOptions(steps=2)
    reference = walk(robot, gait, options, periods=0, plant_robot=plant_robot)
    log = walk(robot, gait, options, periods=PERIODS, plant_robot=plant_robot)
    assert_same_walks(log, reference)
    slid = any(report.slid for report in log.steps)
    assert slid == ("limits" in true_body)


def test_the_rollout_walks_a_library_and_other_substeps_as_the_per_period_path(robot):
    """Step-to-step control changes the gait at every touchdown (the rollout's gait inputs
    with it); three RK4 steps a period make other kernels and another step length."""
    options = WalkOptions(steps=3)
    library = load_walking_gait("thrust-library", robot.params)
    assert_same_walks(walk(robot, library, options, periods=PERIODS),
                      walk(robot, library, options, periods=0))
    gait = load_gait("thrust")
    assert_same_walks(walk(robot, gait, options, periods=PERIODS, substeps=3),
                      walk(robot, gait, options, periods=0, substeps=3))


def test_the_rollout_stalls_as_the_per_period_path(robot):
    """A backward push that the packaged gait does not recover from: four steps later the
    body rolls back, and an SS outlasts twice its nominal length inside a rollout."""
    options = WalkOptions(steps=6, push=Push("impulse", 0.05, angle=180.0, step=1, phase=0.2))
    walking = load_walking_gait(None, robot.params)
    log = walk(robot, walking, options, periods=PERIODS)
    assert_same_walks(log, walk(robot, walking, options, periods=0), 1e-8)
    assert log.fall_cause == "no touchdown"


def test_a_stop_inside_a_rollout_ends_the_walk_there(robot, gait):
    """The samples before the stop are the per-period walk's."""
    options = WalkOptions(steps=2)
    reference = walk(robot, gait, options, periods=0).arrays()
    asked = []

    def stop():
        asked.append(True)
        return len(asked) > 500

    log = walk(robot, gait, options, periods=PERIODS, stop=stop)
    assert log.fall_cause == "stopped"
    arrays = log.arrays()
    samples = len(arrays["t"])
    assert 0 < samples < 501
    for key in ("t", "q", "v", "u", "forces", "s"):
        np.testing.assert_allclose(arrays[key], reference[key][:samples], rtol=0,
                                   atol=TOLERANCE, err_msg=key)


def test_a_rollout_is_the_controller_and_the_plant_period_by_period(robot, gait):
    """From a state mid-step, each rolled-out period is ``control`` then ``advance``: the
    positions of every period to round-off, the controller's state too."""
    simulator = build_simulator(robot, gait, WalkOptions(steps=1))
    controller, plant, supervisor = (simulator.ss_controller, simulator.plant,
                                     simulator.supervisor)
    rollout = SsRollout(controller, plant, PERIODS, simulator.settings.control_period).wait()
    q, v = robot.single_support(CANONICAL_STANCE).embed(gait.q0[2:], gait.v0[2:])
    measurement = plant.reset(q, v)
    supervisor.reset(0.0, measurement)
    t, period = 0.0, simulator.settings.control_period
    for _ in range(40):  # into the step, the ERG at work
        command = supervisor.control(t, measurement)
        measurement, t = plant.advance(command, period).measurement, t + period
    stance = supervisor.stance
    rolled = rollout(stance, supervisor.stance_x, plant.state.ground[stance].anchor,
                     measurement.q, measurement.v)
    for k in range(rollout.periods):
        command = supervisor.control(t, measurement)
        step = plant.advance(command, period)
        measurement, t = step.measurement, t + period
        np.testing.assert_allclose(rolled.u[k], command.u, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rolled.forces[k, 0], step.forces[stance], rtol=0,
                                   atol=1e-11)
        np.testing.assert_allclose(rolled.q[k], measurement.q, rtol=0, atol=1e-13)
        np.testing.assert_allclose(rolled.v[k], measurement.v, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rolled.controller_state[k], controller.rollout_state(),
                                   rtol=1e-12, atol=1e-20)


def test_rollout_periods_must_be_a_whole_number(robot, gait):
    made = build_simulator(robot, gait, WalkOptions(steps=1))
    for periods in (-1, 2.5, "32"):
        with pytest.raises(InputError, match="rollout_periods") as error:
            HybridSimulator(robot, gait, made.ss_controller,
                            settings=replace(made.settings, rollout_periods=periods))
        assert "\n" not in str(error.value)


def test_the_rollout_walks_the_recovery_thrust_as_the_per_period_path(robot, gait):
    """The thrust in SS, in CasADi for the rollout (``ThrustRecovery.symbolic_thrust``),
    after a backward push that it works against."""
    options = WalkOptions(steps=3, ss_thrust=True,
                          push=Push("impulse", 0.03, angle=180.0, step=1, phase=0.2))
    reference = walk(robot, gait, options, periods=0)
    log = walk(robot, gait, options, periods=PERIODS)
    assert_same_walks(log, reference, 1e-8)
    assert max(report.peak_ss_thrust for report in log.steps) > 0.1


@pytest.mark.parametrize("push", [Push("impulse", 0.1, step=0, phase=0.28),
                                  Push("force", 1.0, step=0, phase=0.28, duration=0.0025)])
def test_a_push_answers_alike_when_asked_again(push):
    """A rollout asks the disturbance ahead, the per-period path again where it begins."""
    disturbance = PushDisturbance(push)
    times = [0.001 * k for k in range(10)]
    answers = []
    for t in times:
        def phase(t=t):
            return 0.2 + 50.0 * t  # past 0.28 from t = 2 ms

        first = disturbance.at(t, 0, phase)
        again = disturbance.at(t, 0, phase)
        assert all((a is None and b is None) or np.array_equal(a, b)
                   for a, b in zip(first, again, strict=True))
        answers.append(first)
    given = [k for k, (force, impulse) in enumerate(answers)
             if force is not None or impulse is not None]
    assert given == ([2] if push.kind == "impulse" else [2, 3, 4])
