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
