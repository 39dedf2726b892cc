"""The walk computes the same numbers as main before the speed work (issue 16): the
summaries and the sampled trajectories of the reference walks in tests/data (written by
tests/make_reference.py) agree exactly in every discrete outcome (steps, contact modes,
events, flags), and every number x within ATOL + RTOL |x_reference|.

Why not 1e-9: since the speed work, the SS plant and controllers evaluate the same
equations through CasADi instead of Pinocchio, in another order. D_s has a condition number
of 360 to 920 along the gait, so the torques differ from the reference's in their 14th
digit; the walk amplifies that (an unstable torso between impacts) to 1.1e-7 m/s in v and
1.1e-7 N in the forces at the end of an SS, 3e-8 relative (``python
benchmarks/roundoff.py`` prints the table, and how far a relative 1e-15 on the torques
alone moves the walk: 5e-10 to 3e-9 m/s). Matching 1e-9 would take the reference's order of
arithmetic. The tolerance is ten times what the new order does, in the units of each
number (m, rad, N, N s, s, ...): 1e-7 absolute, a tenth of the plant's contact tolerance
(``GROUND_TOLERANCE``, 1e-6 m), and 1e-6 of the reference value."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from make_reference import REFERENCE_WALKS, sampled

from harpy.control.gait import load_gait
from harpy.sim.walk import run_walk, without_timing

DATA = Path(__file__).parent / "data"
ATOL, RTOL = 1e-7, 1e-6  # in the units of each number (m, rad, N, J, s, ...)


def assert_same(value, reference, where: str = "summary") -> None:
    """Equal structure, strings and flags; numbers within ATOL + RTOL |reference| (None and
    inf alike).
    A field added to the summary since the reference (``fall_cause``) is not compared."""
    if isinstance(reference, dict):
        assert isinstance(value, dict) and value.keys() >= reference.keys(), where
        for key in reference:
            assert_same(value[key], reference[key], f"{where}.{key}")
    elif isinstance(reference, list | tuple):
        assert isinstance(value, list | tuple) and len(value) == len(reference), where
        for i, (a, b) in enumerate(zip(value, reference, strict=True)):
            assert_same(a, b, f"{where}[{i}]")
    elif isinstance(reference, float) and not isinstance(value, bool):
        assert isinstance(value, int | float), where
        assert (value == reference if math.isinf(reference)
                else abs(value - reference) <= ATOL + RTOL * abs(reference)), (
                    where, value, reference)
    else:
        assert value == reference, (where, value, reference)


@pytest.mark.parametrize("name", sorted(REFERENCE_WALKS))
def test_the_walk_computes_the_reference_numbers(robot, name):
    result = run_walk(robot, load_gait(), REFERENCE_WALKS[name])
    # JSON's round trip: tuples as lists, inf as Infinity, exactly as the reference was kept.
    summary = json.loads(json.dumps(without_timing(result.summary)))
    assert_same(summary, json.loads((DATA / f"{name}.json").read_text())["summary"])
    trajectory = sampled(result.trajectory)
    with np.load(DATA / f"{name}.npz") as reference:
        assert trajectory.keys() == set(reference.files)
        for key in reference.files:
            assert trajectory[key].shape == reference[key].shape, key
            np.testing.assert_allclose(trajectory[key], reference[key], rtol=RTOL,
                                       atol=ATOL, err_msg=key)
