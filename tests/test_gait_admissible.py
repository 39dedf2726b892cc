"""The two-point impact of a gait: designed admissible, checked, failed when inadmissible.

``examples/gait_020_inadmissible.json`` is the earlier packaged gait (step 0.20 m at
0.40 m/s, hip 0.49 m high), whose impact pulls the rear foot; the packaged gait is
``harpy gait design`` with its default targets (tests/test_cli.py designs it again).
"""

from pathlib import Path

import numpy as np
import pytest

import harpy
from harpy.control.gait import load_gait
from harpy.control.gait_design import GaitTargets
from harpy.sim.gait_check import check_gait, design_impact

INADMISSIBLE = Path(__file__).parents[1] / "examples" / "gait_020_inadmissible.json"
# The NLP meets its bounds to within IPOPT's tolerance (tol = 1e-8; 1e-8 N s measured).
SOLVER_SLACK = 1e-7  # N s
NORMAL = "impact min normal impulse, both feet"
RATIO = "impact max friction ratio, both feet"


@pytest.fixture(scope="module")
def robot():
    return harpy.load()


def _assert_admissible(robot, gait, margin):
    mu = robot.params.limits.mu_s
    for impulse in design_impact(robot, gait):
        assert impulse[1] >= margin - SOLVER_SLACK
        assert abs(impulse[0]) <= mu * impulse[1]


def test_packaged_gait_impact_is_admissible(robot):
    _assert_admissible(robot, load_gait(), GaitTargets().impulse_margin)


def test_check_fails_a_gait_whose_impact_pulls_the_rear_foot(robot):
    gait = load_gait(INADMISSIBLE)
    rear, _ = design_impact(robot, gait)
    assert rear[1] < 0  # what the fixture is for
    check = check_gait(robot, gait, steps=1, stability=False)
    margin = check.margins[NORMAL]
    assert margin.value < margin.limit and not margin.ok and margin.headroom < 0
    assert not check.passed
    text = check.format()
    assert "two-point impact impulses" in text and "verdict: FAIL" in text
    # Design and the one simulated touchdown, each with its rear and arriving impulses.
    assert [label.split()[0] for label, *_ in check.impacts] == ["design", "step"]


def test_check_passes_the_impact_of_an_admissible_gait(robot):
    gait = load_gait()
    _assert_admissible(robot, gait, gait.design["targets"]["impulse_margin"])
    check = check_gait(robot, gait, steps=2, stability=False)
    assert not check.fell
    for name in (NORMAL, RATIO):
        assert check.margins[name].ok, name
    # The simulated touchdowns keep both feet pushed, as designed.
    for _, rear, arriving in check.impacts:
        assert rear[1] > 0 and arriving[1] > 0
    np.testing.assert_allclose(check.impacts[1][1], check.impacts[0][1], rtol=0.3)


def test_an_ensemble_shares_its_virtual_constraints_each_member_admissible(robot):
    """``[design] ensemble_size = 3`` with nominal masses: the nominal body and its torso COM
    5 mm forward and back, one set of virtual constraints, each member its own periodic
    orbit. Checked outside the NLP on each member's own model: its touchdown state lies on
    the shared virtual constraints at s = 1, and its two-point impact (eq. 3) pushes both
    feet with at least the margin, inside the member's cone."""
    from harpy.control.gait_design import design_gait, ensemble_members
    from harpy.params import Parameters

    params = Parameters.from_dict({"design": {"ensemble_size": 3, "ensemble_mass_error": 0.0}})
    designer = harpy.load(params=params)
    members = ensemble_members(designer)
    assert len(members) == 3 and members[0].robot is designer
    gait = design_gait(designer, GaitTargets(), members=members, initial=load_gait())
    record = gait.design["members"]
    assert list(record) == [member.name for member in members]
    durations = [record[member.name]["ss_duration_s"] for member in members]
    assert min(abs(a - b) for a, b in zip(durations, durations[1:] + durations[:1],
                                        strict=True)) > 1e-4  # an orbit each
    joints = [robot.index(name) for name in robot.actuated_joint_names]
    at_touchdown = gait.bezier.value(np.array([1.0]))[:, 0]
    margin, cone = GaitTargets().impulse_margin, params.design.friction_fraction
    for member in members:
        q = np.array(record[member.name]["touchdown_q"])
        v = np.array(record[member.name]["touchdown_v"])
        np.testing.assert_allclose(q[joints], at_touchdown, atol=1e-6)
        impact = member.robot.impact(q, v)
        for impulse in impact.impulses.values():
            assert impulse[1] >= margin - SOLVER_SLACK
            assert abs(impulse[0]) <= member.mu_s * cone * impulse[1] + SOLVER_SLACK
