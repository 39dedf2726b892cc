"""The full walk: the default and a 20-step walk, limits at every sample, determinism, the
thruster's role under a push, falls as results, the output folder, and the replay in a
headless browser."""

import json
import re

import numpy as np
import pytest
from browser import dom, screenshot
from make_reference import PUSH  # late in step 2: an early, fast touchdown; a foot slides

from harpy.cli import main, parse_push
from harpy.control.gait import load_gait
from harpy.control.gait_library import load_walking_gait
from harpy.dynamics.contact_model import MODE_CODES
from harpy.errors import InputError
from harpy.sim.records import PHASE_DS
from harpy.sim.walk import (
    Push,
    WalkOptions,
    WalkResult,
    build_simulator,
    run_walk,
    without_timing,
)


@pytest.fixture(scope="module")
def gait():
    return load_gait()


@pytest.fixture(scope="module")
def default_walk(robot, gait):
    return run_walk(robot, gait, WalkOptions())


def assert_within_limits(robot, result):
    limits = robot.params.limits
    trajectory = result.trajectory
    assert np.abs(trajectory["u"]).max() <= limits.torque_limit
    assert limits.thrust_min <= trajectory["thrust"].min()
    assert trajectory["thrust"].max() <= limits.thrust_max
    assert_physical(robot, result)


def assert_physical(robot, result):
    """Sample by sample, as a physicist reads the log: a foot that carries force is on the
    ground, pushed (lambda_N >= 0) and inside its cone when it sticks, on the kinetic cone's
    edge when it slides; a foot in the air carries nothing; joints inside their ranges."""
    limits = robot.params.limits
    trajectory = result.trajectory
    for k, foot in enumerate(("left", "right")):
        tangential = trajectory["forces"][:, 2 * k]
        normal = trajectory["forces"][:, 2 * k + 1]
        mode = trajectory["modes"][:, k]
        air, stick, slide = mode == MODE_CODES["air"], mode == MODE_CODES["stick"], \
            mode == MODE_CODES["slide"]
        assert np.all(tangential[air] == 0.0) and np.all(normal[air] == 0.0), foot
        assert np.all(normal[~air] >= 0.0), foot
        assert np.all(np.abs(tangential[stick]) <= limits.mu_s * normal[stick] + 1e-12), foot
        np.testing.assert_allclose(np.abs(tangential[slide]), limits.mu_k * normal[slide],
                                   rtol=1e-9)
        # On the ground to round-off: a foot found up to GROUND_SLACK below it is held on it.
        heights = np.array([robot.foot_position(q, foot)[1] for q in trajectory["q"]])
        assert np.all(np.abs(heights[~air]) < 1e-12), foot
    q = trajectory["q"]
    for name in robot.actuated_joint_names:
        low, high = ((limits.hip_min, limits.hip_max) if name.endswith("hip")
                     else (limits.knee_min, limits.knee_max))
        assert np.all((low <= q[:, robot.index(name)]) & (q[:, robot.index(name)] <= high))


def test_default_walk_completes_within_every_limit(robot, gait, default_walk):
    summary = default_walk.summary
    assert not summary["fell"] and summary["steps_completed"] == 5
    # The paper's contact assumptions hold on the faithful plant: every two-point impact is
    # one the ground can give, no foot slides, no joint meets a stop or its rate limit.
    for key in ("slip_steps", "inadmissible_impact_steps", "one_foot_impact_steps",
                "joint_limit_steps", "joint_rate_steps"):
        assert summary[key] == [], key
    assert summary["max_ss_friction_ratio"] < robot.params.limits.mu_s
    assert_within_limits(robot, default_walk)
    trajectory = default_walk.trajectory
    ds = trajectory["phase"] == PHASE_DS
    assert np.all(trajectory["modes"][ds] == MODE_CODES["stick"])  # both feet down in DS
    for step in summary["steps"]:
        assert step["invariance_error"] < step["post_impact_error"]
        assert step["mpc_fallbacks"] == 0
        assert step["step_length_m"] == pytest.approx(gait.step_length, abs=0.01)
        assert step["impact"]["admissible"] and set(step["impact"]["modes"].values()) == {
            "stick"}
        assert all(value < 1e-9 for value in step["slip_m"].values())
    for key in ("steps_completed", "fell", "fall_reason", "fall_step", "wall_time_s",
                "simulated_time_s", "real_time_factor", "mu_s", "torque_limit",
                "thrust_bounds", "steps"):
        assert key in summary
    for key in ("duration_s", "step_length_m", "speed_mps", "invariance_error",
                "post_impact_error", "max_friction_ratio", "min_normal_force_n",
                "peak_torque_nm", "peak_thrust_n", "mpc_step_us_median", "mpc_step_us_max",
                "mpc_fallbacks", "erg_active_fraction", "impact", "contact_events", "slip_m",
                "joint_limit_events", "joint_rate_events"):
        assert key in summary["steps"][0]


def test_twenty_steps_are_stable(robot, gait):
    result = run_walk(robot, gait, WalkOptions(steps=20))
    assert not result.summary["fell"] and result.summary["steps_completed"] == 20
    assert_within_limits(robot, result)
    errors = [step["invariance_error"] for step in result.summary["steps"]]
    assert max(errors[10:]) - min(errors[10:]) < 0.01  # settled on the orbit


def test_same_seed_same_numbers(robot, gait):
    options = WalkOptions(steps=2, seed=7, initial_noise=0.5)
    first = run_walk(robot, gait, options).summary
    second = run_walk(robot, gait, options).summary
    assert without_timing(first) == without_timing(second)
    other = run_walk(robot, gait, WalkOptions(steps=2, seed=8, initial_noise=0.5)).summary
    assert without_timing(other) != without_timing(first)


def test_the_thruster_decides_the_packaged_walk(robot, default_walk, gait):
    """The packaged gait's DS plans half the thruster's bound (``[design] thrust_fraction``):
    with it every DS uses about that and the walk goes on; without it each DS leaves the body
    slower until a step stalls before its touchdown."""
    half = robot.params.design.thrust_fraction * robot.params.limits.thrust_max
    for step in default_walk.summary["steps"]:
        assert 0.8 * half < step["peak_thrust_n"] < robot.params.limits.thrust_max
    without = run_walk(robot, gait, WalkOptions(steps=7, thrust=False)).summary
    assert without["fell"] and without["fall_step"] <= 6
    assert all(step["peak_thrust_n"] == 0.0 for step in without["steps"])
    assert without["fall_cause"] == "no touchdown"


def test_a_push_the_feet_answer_physically(robot, gait):
    """0.15 N s forward late in step 2: its touchdown is one eq. (3) cannot hold (the
    summary says which), a foot slides, as the logged modes show, and the walk goes on."""
    pushed = run_walk(robot, gait, WalkOptions(push=parse_push(PUSH)))
    summary, trajectory = pushed.summary, pushed.trajectory
    assert not summary["fell"] and summary["steps_completed"] == 5
    assert summary["inadmissible_impact_steps"] == [2]
    sliding = sorted({int(step) for step in trajectory["step"][
        np.any(trajectory["modes"] == MODE_CODES["slide"], axis=1)]})
    assert sliding == summary["slip_steps"] and 2 in sliding
    assert_physical(robot, pushed)


@pytest.mark.parametrize("gait_name", [None, "thrust-library"], ids=["gait", "library"])
def test_a_walk_is_a_function_of_its_start(robot, gait_name):
    """A simulator walked again gives the numbers of a new one: ``run`` resets the push
    (timed by step 1, phase 0.3, not by the first walk's clock), the MPC's warm starts and
    the step-to-step control's gait and last touchdown."""
    walking = load_walking_gait(gait_name, robot.params)
    options = WalkOptions(steps=2, push=Push("impulse", 0.1, step=1, phase=0.3))
    simulator = build_simulator(robot, walking, options)
    start = simulator.gait
    first = simulator.run(options.steps, v0=1.05 * np.asarray(start.v0)).arrays()
    again = simulator.run(options.steps).arrays()
    fresh = build_simulator(robot, walking, options).run(options.steps).arrays()
    pushed = [log["t"][(log["step"] == 1) & (log["s"] >= 0.3) & (log["phase"] != PHASE_DS)][0]
              for log in (first, fresh)]
    assert pushed[0] != pushed[1]  # the faster first walk is pushed at another time
    assert again.keys() == fresh.keys()
    for key, values in fresh.items():
        np.testing.assert_array_equal(again[key], values, err_msg=key)


def test_a_foot_that_lands_again_is_held_on_the_ground(robot, gait):
    """A light push early in the first step lifts the stance foot for a sample (both feet in
    the air); it lands again a little below the floor (a landing is located to GROUND_SLACK)
    and must then carry its force on the floor, not below it."""
    pushed = run_walk(robot, gait, WalkOptions(push=parse_push(
        "impulse=0.05,angle=-45,step=0,phase=0.1")))
    modes = pushed.trajectory["modes"]
    assert np.any(np.all(modes == MODE_CODES["air"], axis=1))
    assert not pushed.summary["fell"]
    assert_physical(robot, pushed)


def test_a_fall_is_a_result_with_everything_saved(robot, gait, tmp_path):
    result = run_walk(robot, gait, WalkOptions(push=parse_push("impulse=0.4,step=1,phase=0.3")))
    summary = result.summary
    assert summary["fell"] and summary["fall_step"] >= 1 and summary["fall_reason"]
    assert summary["steps_completed"] == summary["fall_step"]
    result.save(tmp_path)
    again = WalkResult.load(tmp_path)
    assert again.summary["fall_reason"] == summary["fall_reason"]
    np.testing.assert_array_equal(again.trajectory["q"], result.trajectory["q"])
    assert again.trajectory["t"][-1] > 0.5  # the samples up to the fall are kept
    # Made from the log once, when first read; a result is given one or the other.
    assert result.trajectory is result.trajectory
    with pytest.raises(InputError, match="its trajectory or the log"):
        WalkResult(summary)


def test_a_controller_failure_is_a_result(robot, gait):
    from harpy.control.hzd import HzdController
    from harpy.sim.hybrid import HybridSimulator

    class Singular(HzdController):
        def control(self, t, measurement):
            raise np.linalg.LinAlgError("Singular matrix")

    log = HybridSimulator(robot, gait, Singular(robot, gait)).run(2)
    assert log.fell and log.fall_step == 0
    assert log.fall_reason.startswith("controller failure")


def test_a_singular_decoupling_matrix_ends_the_walk_as_a_controller_failure(robot, gait):
    """The VLIP controller's torques come from a symbolic solve, which returns numbers even
    for a singular LgLf h: the controller reads the solve's pivot ratio and fails as the
    HZD controller's np.linalg.solve does."""
    from harpy.control.vlip_erg import VlipErgController
    from harpy.sim.hybrid import HybridSimulator

    controller = VlipErgController(robot, gait)
    sample = controller._sample  # the kernel's evaluation: the VLIP terms and the ERG's step

    def singular_from_mid_step(q, v, governor):
        terms, governed = sample(q, v, governor)
        if terms.outputs.s > 0.5:
            terms = terms._replace(decoupling_pivots=0.0)
        return terms, governed

    controller._sample = singular_from_mid_step
    log = HybridSimulator(robot, gait, controller).run(2)
    assert log.fell and log.fall_step == 0
    assert log.fall_reason.startswith("controller failure: singular decoupling matrix")


def test_ds_duration_off_the_control_grid_is_a_parameter_error(robot, gait):
    import dataclasses

    from harpy.control.hzd import HzdController
    from harpy.errors import ParameterError
    from harpy.sim.hybrid import HybridSimulator

    odd = dataclasses.replace(gait, ds_duration=0.0105)
    with pytest.raises(ParameterError, match="multiple of the control period"):
        HybridSimulator(robot, odd, HzdController(robot, odd))


def test_push_specs_are_checked():
    assert parse_push("force=2,duration=0.05,at=1.0,angle=90").vector()[1] == pytest.approx(2)
    for bad in ("impulse=1", "impulse=1,force=2,at=1", "kick=1,at=1", "impulse=x,at=1",
                "impulse=1,at=1,step=2,phase=0.5", "impulse=1,step=2"):
        with pytest.raises(InputError):
            parse_push(bad)
    with pytest.raises(InputError, match="say when"):  # not "not both": neither was given
        parse_push("impulse=0.1")


def test_cli_bad_push_is_a_user_error(tmp_path, capsys):
    assert main(["walk", "--push", "kick=1", "--out", str(tmp_path), "--quiet"]) == 2
    assert "bad push" in capsys.readouterr().err


def test_walk_writes_the_folder_and_the_replay_draws_the_robot(tmp_path, capsys):
    out = tmp_path / "walk"
    assert main(["walk", "--steps", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2/2 steps, no fall" in text and "inv. err" in text
    for name in ("summary.json", "trajectory.npz", "replay.html", "joint_angles.png",
                 "joint_velocities.png", "phase_portrait.png", "friction_ratio.png",
                 "normal_force.png", "thrust.png", "vlip_force.png", "mapped_torques.png",
                 "walk.gif", "figures.md"):
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "summary.json").read_text())["steps_completed"] == 2
    html = (out / "replay.html").read_text()
    assert "http" not in html.split("<script")[0]  # nothing fetched before the scene loads

    url = f"file://{out / 'replay.html'}"
    early = screenshot(f"{url}#t=0.2", tmp_path / "a.png")
    late = screenshot(f"{url}#t=0.9", tmp_path / "b.png")
    # A WebGL scene was drawn (not a blank page) and it moved between the two times.
    assert early.std() > 0.05 and late.std() > 0.05
    assert np.abs(early - late).mean() > 1e-3
    # Opened without a time, it plays: its clock has left 0. (How far it gets depends on
    # how fast the headless browser draws frames, not on its virtual time.)
    assert float(re.search(r'<span id="clock">([0-9.]+) /', dom(url, 1000))[1]) > 0
