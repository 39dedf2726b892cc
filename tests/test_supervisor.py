"""The supervisor's phase machine from measurements alone, the SS controller's phase from the
measured hip, and the rigid plant behind the Plant protocol."""

import numpy as np
import pytest

from harpy.control.ds_mpc import LinearizedMpc, NominalDsController
from harpy.control.gait import load_gait
from harpy.control.hzd import HzdController
from harpy.control.interface import Command, Measurement
from harpy.control.supervisor import PHASE_DS, PHASE_SS, Supervisor
from harpy.sim.hybrid import HybridSimulator
from harpy.sim.plant import ContactPlant


@pytest.fixture(scope="module")
def gait():
    return load_gait()


def test_the_walk_s_phases_are_the_supervisor_s_from_the_contact_switches(robot, gait):
    """Every DS lasts the gait's DS samples and starts at the sample after the plant's
    touchdown; the logged stance alternates and each logged torque is the phase
    controller's, relabelled to the physical joints."""
    log = HybridSimulator(robot, gait, HzdController(robot, gait),
                          LinearizedMpc(robot, gait)).run(3)
    assert not log.fell, log.fall_reason
    arrays = log.arrays()
    phase, step = arrays["phase"], arrays["step"]
    for k in range(3):
        in_ds = (phase == PHASE_DS) & (step == k)
        assert in_ds.sum() == round(gait.ds_duration * robot.params.control.rate)
        first = np.flatnonzero(in_ds)[0]
        touchdown = log.steps[k].t_start + log.steps[k].ss_duration
        assert arrays["t"][first] == pytest.approx(touchdown, abs=1e-12)
    stance_left = arrays["stance_is_left"][phase == PHASE_SS]
    steps = step[phase == PHASE_SS]
    assert all(stance_left[steps == k].all() == (k % 2 == 1) for k in range(3))


def test_the_supervisor_arms_the_swing_foot_only_past_its_guard(robot, gait):
    """A closing swing switch before the guard phase is a scuff (SS goes on); past it, the
    touchdown (DS starts). Commands are in the physical legs."""
    supervisor = Supervisor(robot, gait, HzdController(robot, gait),
                            NominalDsController(gait), robot.params.control.period)
    early, late = gait.ss_q[10], gait.ss_q[-3]
    start = Measurement(gait.q0, gait.v0, (True, True))
    supervisor.reset(0.0, start)
    command = supervisor.control(0.0, Measurement(early, gait.ss_v[10], (True, True)))
    assert command.diagnostics.phase == PHASE_SS and command.arm is None
    command = supervisor.control(1e-3, Measurement(late, gait.ss_v[-3], (False, True)))
    assert command.arm == "left"
    command = supervisor.control(2e-3, Measurement(late, gait.ss_v[-3], (True, True)))
    sample = command.diagnostics
    assert sample.phase == PHASE_DS and sample.started and sample.stance == "left"
    assert sample.stance_x == pytest.approx(robot.foot_position(late, "left")[0])
    # In DS the canonical stance is the left leg: the torques are relabelled back.
    u, thrust = gait.nominal_ds_input(0.0)
    np.testing.assert_array_equal(command.u, robot.swap_inputs(u))
    assert command.thrust == thrust


def test_the_phase_follows_the_measured_hip_and_leg_odometry_follows_the_leg(robot, gait):
    """On a pinned state both phase estimates agree; when the stance foot has slid 1 cm
    backward under an unchanged posture, the measured hip is 1 cm behind and its phase
    with it, while leg odometry sees nothing."""
    measured, legs = (HzdController(robot, gait, phase_from_legs=flag) for flag in (False,
                                                                                     True))
    q, v = gait.ss_q[30].copy(), gait.ss_v[30].copy()
    pinned = [c.output_terms(q, v) for c in (measured, legs)]
    assert pinned[0].theta == pytest.approx(pinned[1].theta, abs=1e-15)
    np.testing.assert_allclose(pinned[0].y, pinned[1].y, rtol=0, atol=1e-14)
    slid = q.copy()
    slid[0] -= 0.01
    terms = [c.output_terms(slid, v) for c in (measured, legs)]
    assert terms[0].theta == pytest.approx(pinned[0].theta - 0.01, abs=1e-15)
    assert terms[1].theta == pytest.approx(pinned[1].theta, abs=1e-15)
    assert measured.phase(slid) == pytest.approx(legs.phase(slid) - 0.01, abs=1e-15)


def test_an_armed_touchdown_ends_the_period_after_its_impact(robot, gait):
    """The plant applies the touchdown's complementarity impact itself and returns there:
    both feet at rest on the ground (J v+ = 0), kinetic energy lost, never gained."""
    plant = ContactPlant(robot, substeps=2)
    touchdown_q, touchdown_v = gait.ss_q[-2], gait.ss_v[-2]
    measurement = plant.reset(touchdown_q, touchdown_v)
    assert measurement.contact == (False, True)
    step = plant.advance(Command(gait.ss_u[-2], 0.0, arm="left"), 0.05)
    assert step.touchdown and 0.0 < step.duration < 0.05
    assert step.measurement.contact == (True, True)
    impact = step.impacts[-1]
    assert impact.landing == "left" and set(impact.feet) == {"left", "right"}
    velocity = robot.contacts(("left", "right")).jacobian(impact.q) @ impact.v_plus
    np.testing.assert_allclose(velocity, 0.0, atol=1e-12)
    assert (robot.energy(impact.q, impact.v_plus).kinetic
            < robot.energy(impact.q, impact.v_minus).kinetic)
    np.testing.assert_array_equal(step.measurement.v, impact.v_plus)
