"""The MuJoCo plant (issue 25): its model is the project's to round-off, its feet's forces,
switches and touchdown are MuJoCo's contacts read out right, and the packaged gait walks on
it as on the rigid plant. Skipped where MuJoCo is not installed, except the one-line error
that says so."""

import contextlib
import dataclasses
import importlib.util
import io
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import random_state

import harpy
from harpy.cli import main
from harpy.control.gait import load_gait
from harpy.control.interface import Command
from harpy.dynamics.robot import FEET, robot_from_urdf_text
from harpy.dynamics.urdf import urdf_text
from harpy.errors import InputError, ParameterError
from harpy.params import Parameters
from harpy.sim.walk import WalkOptions, run_walk

EXAMPLES = Path(__file__).parents[1] / "examples"
needs_mujoco = pytest.mark.skipif(importlib.util.find_spec("mujoco") is None,
                                  reason="MuJoCo is not installed: pip install 'harpy[mujoco]'")


@pytest.fixture(scope="module")
def gait():
    return load_gait()


@pytest.fixture(scope="module")
def perturbed_robot(robot):
    """A campaign sample's kind of body: other masses, the torso COM off its axis."""
    body = robot.params.body
    params = dataclasses.replace(robot.params, body=dataclasses.replace(
        body, m_T=1.08 * body.m_T, m_h=0.93 * body.m_h, m_k=1.05 * body.m_k))
    return robot_from_urdf_text(urdf_text(params, torso_com_offset=(0.004, -0.008)), params,
                                "a perturbed body")


def mujoco_plant(robot):
    from harpy.sim.mujoco_plant import MujocoPlant

    return MujocoPlant(robot)


@needs_mujoco
@pytest.mark.parametrize("body", ["nominal", "perturbed"])
def test_the_mujoco_model_is_the_projects(robot, perturbed_robot, rng, body):
    """Mass matrix, bias forces, feet, their Jacobians and the input maps at 50 seeded
    states, to 1e-9: MuJoCo's model is built from the pin.Model, a perturbed one too."""
    import mujoco

    from harpy.sim.mujoco_plant import THRUSTER, TORSO_COM

    robot = robot if body == "nominal" else perturbed_robot
    plant = mujoco_plant(robot)
    model, data = plant.model, plant.data
    motors = [model.actuator(name).id for name in robot.actuated_joint_names]
    mass, jacobian = np.zeros((model.nv, model.nv)), np.zeros((3, model.nv))
    moments = np.zeros((model.nu, model.nv))
    for _ in range(50):
        q, v = random_state(robot, rng)
        data.qpos[:], data.qvel[:] = q, v  # harpy's coordinates are MuJoCo's, in order
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, mass)
        np.testing.assert_allclose(mass, robot.mass_matrix(q), rtol=0, atol=1e-9)
        np.testing.assert_allclose(data.qfrc_bias, robot.bias(q, v), rtol=0, atol=1e-9)
        for foot in FEET:
            site = model.site(foot).id
            np.testing.assert_allclose(data.site_xpos[site][[0, 2]],
                                       robot.foot_position(q, foot), rtol=0, atol=1e-9)
            mujoco.mj_jacSite(model, data, jacobian, None, site)
            np.testing.assert_allclose(jacobian[[0, 2]], robot.foot_jacobian(q, foot),
                                       rtol=0, atol=1e-9)
        # The inputs: a unit torque on each joint, a unit thrust along the torso axis, a
        # unit world force (x, z) at the torso COM.
        mujoco.mju_sparse2dense(moments, data.actuator_moment, data.moment_rownnz,
                                data.moment_rowadr, data.moment_colind)
        np.testing.assert_allclose(moments[motors].T, robot.actuation_matrix(), atol=1e-9)
        np.testing.assert_allclose(moments[model.actuator(THRUSTER).id], robot.thrust_map(q),
                                   atol=1e-9)
        site = model.site(TORSO_COM)
        for axis in range(2):
            generalized = np.zeros(model.nv)
            mujoco.mj_applyFT(model, data, np.eye(3)[2 * axis], np.zeros(3),
                              data.site_xpos[site.id], site.bodyid[0], generalized)
            np.testing.assert_allclose(generalized, robot.torso_force_map(q)[:, axis],
                                       atol=1e-9)


@needs_mujoco
def test_feet_carry_the_static_forces_of_the_rigid_model(robot):
    """Standing on both feet with torques and a thrust that hold the posture still: once
    the soft contacts have settled, each foot's (tangential, normal) force is the one the
    rigid model needs, and both feet stick with their switches closed."""
    q, v, thrust = robot.neutral(hip_height=0.40), np.zeros(robot.nq), 2.0
    feet_jacobian = np.vstack([robot.foot_jacobian(q, foot) for foot in FEET])
    # B u + thrust_map F + J^T lambda = bias(q, 0): a static posture.
    inputs = np.hstack([robot.actuation_matrix(), feet_jacobian.T])
    solution = np.linalg.lstsq(inputs, robot.bias(q, v) - robot.thrust_map(q) * thrust,
                               rcond=None)[0]
    u, forces = solution[:4], solution[4:]
    plant = mujoco_plant(robot)
    plant.reset(q, v)
    for _ in range(20):  # 20 ms, twenty contact time constants
        step = plant.advance(Command(u, thrust), robot.params.control.period)
    measured = np.concatenate([step.forces[foot] for foot in FEET])
    # The foot sinks 3 um into the floor: the Jacobian and the forces move by 1e-5.
    np.testing.assert_allclose(measured, forces, rtol=0, atol=1e-4)
    assert step.modes == {"left": "stick", "right": "stick"}
    assert step.measurement.contact == (True, True)
    assert np.abs(step.measurement.v).max() < 1e-4 and not step.events


@needs_mujoco
def test_the_armed_foot_ends_the_period_at_its_touchdown(robot, gait):
    """From the gait's last SS samples (the swing foot 3 mm up, coming down): armed, the
    period ends at the MuJoCo step where its switch closes, not after it; unarmed, a period
    two MuJoCo steps longer runs whole, the foot landed (held SS torques bounce it off
    the soft floor a few ms later: the DS controller is what keeps it down)."""
    q, v, u = gait.ss_q[-2], gait.ss_v[-2], gait.ss_u[-2]
    period = 0.010
    plant = mujoco_plant(robot)
    timestep = plant.settings.timestep
    plant.reset(q, v)
    armed = plant.advance(Command(u, 0.0, arm="left"), period)
    assert armed.touchdown and armed.measurement.contact == (True, True)
    assert 0.0 < armed.duration < period
    assert armed.duration / timestep == pytest.approx(round(armed.duration / timestep))
    landing = [event for event in armed.events if event.foot == "left"]
    assert [(e.before, e.t) for e in landing] == [("air", armed.duration)]
    assert not armed.impacts  # a soft contact has none
    plant.reset(q, v)
    longer = armed.duration + 2 * timestep
    whole = plant.advance(Command(u, 0.0), longer)
    assert not whole.touchdown and whole.duration == pytest.approx(longer)
    assert whole.measurement.contact[0] and "left" in whole.state.ground


@needs_mujoco
def test_a_push_in_the_air_changes_the_velocity_by_its_impulse(robot):
    """With no foot on the ground a push is the free body's: dv = M^-1 J^T p."""
    q = robot.neutral()
    q[robot.index("hip_z")] += 0.05
    v = np.zeros(robot.nq)
    plant = mujoco_plant(robot)
    plant.reset(q, v)
    impulse = np.array([0.2, -0.1])
    measurement, events = plant.push(impulse)
    expected = np.linalg.solve(robot.mass_matrix(q), robot.torso_force_map(q) @ impulse)
    np.testing.assert_allclose(measurement.v, expected, rtol=0, atol=1e-12)
    assert not events and measurement.contact == (False, False)


@needs_mujoco
def test_the_same_commands_give_the_same_numbers(robot, gait):
    def run():
        plant = mujoco_plant(robot)
        plant.reset(gait.q0, gait.v0)
        for k in range(30):
            step = plant.advance(Command(gait.ss_u[k % 3], 0.5), 1e-3, np.array([0.3, 0.0]))
        return np.concatenate([step.measurement.q, step.measurement.v])

    np.testing.assert_array_equal(run(), run())


def test_a_walk_on_mujoco_without_mujoco_is_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    with pytest.raises(InputError, match=r"pip install 'harpy\[mujoco\]'"):
        WalkOptions(plant="mujoco").validate()
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(["walk", "--plant", "mujoco", "--steps", "1", "--quiet"])
    lines = [line for line in err.getvalue().splitlines() if line]
    assert status == 2 and len(lines) == 1 and "harpy[mujoco]" in lines[0], lines


def test_an_unknown_plant_is_one_line():
    with pytest.raises(InputError, match="plant = 'bullet': choose rigid or mujoco"):
        WalkOptions(plant="bullet").validate()


@pytest.fixture(scope="module")
def walked(robot, gait):
    """Five steps of the packaged gait with thrust on each plant, in the default settings."""
    return {plant: run_walk(robot, gait, WalkOptions(steps=5, plant=plant))
            for plant in ("rigid", "mujoco")}


@pytest.fixture(scope="module")
def walks(walked):
    return {plant: result.summary for plant, result in walked.items()}


def rear_and_front(step):
    """The least DS normal forces of the rear foot (the step's stance) and the front one."""
    forces, stance = step["min_normal_force_n"], step["stance"]
    front = next(foot for foot in FEET if foot != stance)
    return forces[f"ds_{stance}"], forces[f"ds_{front}"]


@needs_mujoco
def test_the_packaged_gait_walks_on_mujoco_as_on_the_rigid_plant(robot, walks):
    """Step by step against the rigid plant. The step length is the gait's virtual
    constraints at touchdown: the feet's sink (4 um) and creep (<= 30 um a step) move it by
    1e-4; 1e-3 is 0.3 mm. Speed and SS duration: the soft landing spreads over a few ms of
    the 10 ms DS and the touchdown falls on a 0.25 ms MuJoCo step, so the soft walk's speed
    wanders step to step (1.3% from the rigid plant's over 20 steps): 2%. Peak thrust: 3.5 N,
    half its bound as designed, within 0.18 N over 20 steps: 0.25 N. DS normal forces: the
    rear foot's within 0.53 N of its 13 N over 20 steps: 0.75 N; the light front foot still
    carries part of its landing's transient at the DS end, which leaves it up to 0.71 N
    lighter: 1 N, and it stays loaded (0.26 N at least over 20 steps)."""
    rigid, mujoco = walks["rigid"], walks["mujoco"]
    assert not mujoco["fell"] and mujoco["steps_completed"] == 5
    mu_s = robot.params.limits.mu_s
    for ours, theirs in zip(mujoco["steps"], rigid["steps"], strict=True):
        assert ours["step_length_m"] == pytest.approx(theirs["step_length_m"], rel=1e-3)
        assert ours["speed_mps"] == pytest.approx(theirs["speed_mps"], rel=0.02)
        assert ours["ss_duration_s"] == pytest.approx(theirs["ss_duration_s"], rel=0.02)
        assert ours["peak_thrust_n"] == pytest.approx(theirs["peak_thrust_n"], abs=0.25)
        (rear, front), (rigid_rear, rigid_front) = rear_and_front(ours), rear_and_front(theirs)
        assert rear == pytest.approx(rigid_rear, abs=0.75)
        assert front == pytest.approx(rigid_front, abs=1.0) and front > 0.1
        # MuJoCo's elliptic cone is Coulomb's: no foot needs more than mu_s.
        assert ours["max_friction_ratio"]["overall"] <= mu_s * (1 + 1e-9)


@needs_mujoco
def test_a_soft_walk_has_the_same_summary_and_null_where_it_has_no_meaning(walks):
    """The same fields; a soft contact has no impact (eq. (3) has nothing to admit) and one
    friction coefficient (no mu_k): those are null, not invented."""
    rigid, mujoco = walks["rigid"], walks["mujoco"]
    assert set(mujoco) == set(rigid)
    assert all(set(a) == set(b) for a, b in zip(mujoco["steps"], rigid["steps"], strict=True))
    for key in ("inadmissible_impact_steps", "one_foot_impact_steps", "mu_k"):
        assert mujoco[key] is None and rigid[key] is not None, key
    assert all(step["impact"] is None and step["energy_lost_j"] is None
               for step in mujoco["steps"])
    assert all(step["impact"] is not None for step in rigid["steps"])
    assert mujoco["options"]["plant"] == "mujoco"


@needs_mujoco
def test_a_soft_walks_figures_draw_no_kinetic_friction(robot, walked, tmp_path):
    from harpy.sim.figures import CAPTIONS_FILE, write_figures

    result = walked["mujoco"]
    write_figures(result.trajectory, result.summary, robot.params.limits, tmp_path)
    captions = (tmp_path / CAPTIONS_FILE).read_text()
    assert "against mu_s." in captions and "mu_k" not in captions


@needs_mujoco
def test_without_thrust_it_falls_on_mujoco_as_on_the_rigid_plant(robot, gait):
    """The packaged gait's DS plans half the thruster's bound: without it each DS leaves the
    body a little slower, until a step stalls before its touchdown (step 4 of the rigid
    plant, 5 of MuJoCo's, measured), on either plant."""
    falls = {plant: run_walk(robot, gait, WalkOptions(steps=7, plant=plant,
                                                      thrust=False)).summary
             for plant in ("rigid", "mujoco")}
    for summary in falls.values():
        assert summary["fell"] and 3 <= summary["fall_step"] <= 6
        assert summary["fall_cause"] == "no touchdown"
        speeds = [step["speed_mps"] for step in summary["steps"][:summary["fall_step"]]]
        assert np.all(np.diff(speeds) < 0)  # slower step by step


@needs_mujoco
def test_a_campaign_names_its_plant_and_a_sample_replays_on_it(tmp_path):
    """examples/campaign_plants.toml, cut to one sample of one step (pushed in it): its
    variants differ in their plant alone, the sample walks on both, the summary leaves
    eq. (3) null on MuJoCo, and the MuJoCo row replays to the same outcome (what
    ``harpy walk --campaign DIR --sample 0 --variant mujoco`` walks)."""
    from harpy.campaign.campaign import compare_with_row, replay_setup, run_campaign
    from harpy.campaign.spec import Distribution, load_spec

    spec = load_spec(EXAMPLES / "campaign_plants.toml")
    assert [(v.name, v.options) for v in spec.variants] == [
        ("rigid", {"plant": "rigid"}), ("mujoco", {"plant": "mujoco"})]
    spec = dataclasses.replace(spec, samples=1, steps=1, distributions={
        **spec.distributions, "push_step": Distribution("fixed", 0.0)})
    folder = tmp_path / "plants"
    variants = run_campaign(spec, folder, workers=1).summary["variants"]
    assert variants["mujoco"]["success"]["n"] == variants["rigid"]["success"]["n"] == 1
    assert variants["mujoco"]["samples_with_inadmissible_impact"] is None
    assert variants["rigid"]["samples_with_inadmissible_impact"] is not None
    setup, variant, row = replay_setup(folder, 0, "mujoco")
    assert variant.plant == "mujoco"
    replayed = setup.walk(variant).summary
    assert replayed["options"]["plant"] == "mujoco"
    assert compare_with_row(replayed, setup.steps, folder, row).startswith("the same outcome")


@needs_mujoco
def test_the_engine_settings_are_parameters():
    """[mujoco] of a parameter file sets MuJoCo's options; settings MuJoCo would change
    silently, or a step that does not divide the control period, are refused."""
    import mujoco

    params = Parameters.from_dict({"mujoco": {"integrator": "implicitfast", "solver": "CG",
                                              "contact_time_constant": 2e-3}})
    model = mujoco_plant(harpy.load(params=params)).model
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert model.opt.solver == mujoco.mjtSolver.mjSOL_CG
    assert model.pair_solref[:, 0].tolist() == [2e-3, 2e-3]
    assert model.pair_friction[:, 0].tolist() == [params.limits.mu_s] * 2
    for wrong, match in (({"contact_time_constant": 4e-4}, "two steps"),
                         ({"timestep": 3e-4}, "whole number"),
                         ({"cone": "round"}, "one of")):
        with pytest.raises(ParameterError, match=match):
            Parameters.from_dict({"mujoco": wrong})


@needs_mujoco
def test_a_soft_walks_replay_spans_the_walk(robot, walked, tmp_path):
    """The replay of a MuJoCo walk: one offline file whose frames run from the start to the
    walk's end, as a rigid walk's do."""
    import json
    import re

    from harpy.sim.replay import write_replay

    frames = {}
    for plant, result in walked.items():
        path = write_replay(robot, result.trajectory, result.summary, tmp_path / f"{plant}.html")
        page = path.read_text()
        frames[plant] = json.loads(re.search(
            r'<script type="application/json" id="frames">(.*?)</script>', page, re.S)[1])
        assert frames[plant]["t"][0] == pytest.approx(0.0, abs=1e-9)
        assert frames[plant]["t"][-1] == pytest.approx(result.trajectory["t"][-1], abs=0.05)
    assert abs(len(frames["mujoco"]["t"]) - len(frames["rigid"]["t"])) < 0.05 * len(
        frames["rigid"]["t"])
