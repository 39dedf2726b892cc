"""Thrust in single support for push recovery (beyond the paper): the torques it adds leave
the outputs' dynamics as they were, its thrust stays where the stance foot keeps its cone,
and it walks through a backward push that stalls the paper's controller."""

import numpy as np
import pytest

from harpy.control.gait import load_gait
from harpy.control.recovery import RecoveryTerms
from harpy.control.vlip_erg import VlipErgController
from harpy.dynamics.contact_model import AIR, MODE_CODES
from harpy.sim.hybrid import PHASE_SS
from harpy.sim.walk import Push, WalkOptions, run_walk

GAIT = "paper"
AIR_CODE = MODE_CODES[AIR]


@pytest.fixture(scope="module")
def gait():
    return load_gait(GAIT)


def test_the_recovery_torques_keep_the_outputs_second_derivatives(robot, gait, rng):
    """y'' of the VLIP outputs under (u + F thrust_torques, F) equals y'' under (u, 0), by
    central differences of y' along the pinned dynamics."""
    controller = VlipErgController(robot, gait, recovery=True)
    ss = controller.ss
    for k in rng.choice(len(gait.ss_q) - 10, 4, replace=False) + 5:
        q_s, v_s = gait.ss_q[k, 2:] + rng.normal(0, 0.01, 5), gait.ss_v[k, 2:]
        q, v = ss.embed(q_s, v_s)
        terms = RecoveryTerms(*controller._recovery_kernel(q, v, controller._vlip_values,
                                                           robot.inertia))
        u, thrust = rng.normal(0, 0.3, 4), 2.5

        def output_acceleration(u, thrust, q_s=q_s, v_s=v_s):
            a_s = ss.forward_dynamics(q_s, v_s, u, thrust=thrust)[0]
            h = 1e-6
            ahead, behind = (controller.vlip_terms(*ss.embed(q_s + sign * h * v_s,
                                                             v_s + sign * h * a_s))
                             for sign in (1.0, -1.0))
            return (ahead.outputs.dy - behind.outputs.dy) / (2 * h)

        np.testing.assert_allclose(output_acceleration(u + thrust * terms.thrust_torques,
                                                       thrust),
                                   output_acceleration(u, 0.0), rtol=1e-5, atol=1e-4)
        # The stance force the recovery plans with is the pinned model's.
        force = (terms.force_offset + terms.force_per_torque @ u
                 + terms.force_per_thrust * thrust)
        np.testing.assert_allclose(force, ss.forward_dynamics(q_s, v_s, u, thrust=thrust)[1],
                                   rtol=1e-9, atol=1e-9)
        assert terms.momentum == pytest.approx(robot.foot_momentum(q, v, "right"), abs=1e-13)


def test_the_recovery_walks_through_a_backward_push_that_stalls_the_paper_s_walk(robot, gait):
    push = Push(kind="impulse", magnitude=0.1, angle=180.0, step=1, phase=0.1)
    paper = run_walk(robot, gait, WalkOptions(steps=3, push=push))
    assert paper.summary["fell"] and paper.summary["fall_step"] == 1
    recovered = run_walk(robot, gait, WalkOptions(steps=3, push=push, ss_thrust=True))
    assert not recovered.summary["fell"], recovered.summary["fall_reason"]
    assert recovered.summary["steps"][1]["peak_ss_thrust_n"] > 1.0
    # In SS the thrust comes while the stance foot is on the ground, and leaves it loaded
    # and inside its cone.
    samples = recovered.trajectory
    ss = (samples["phase"] == PHASE_SS) & (np.abs(samples["thrust"]) > 0.1)
    assert ss.sum() > 20
    left = samples["stance_is_left"][ss]
    assert np.all(np.where(left, samples["modes"][ss, 0], samples["modes"][ss, 1]) != AIR_CODE)
    stance = np.where(left[:, None], samples["forces"][ss, :2], samples["forces"][ss, 2:])
    settings, mu_s = robot.params.recovery, robot.params.limits.mu_s
    assert stance[:, 1].min() > 0.5 * settings.min_normal_force
    assert np.all(np.abs(stance[:, 0]) <= mu_s * stance[:, 1])
