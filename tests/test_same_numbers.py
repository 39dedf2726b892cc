"""The walk computes the same numbers as main before the speed work (issue 16): the
summaries and the sampled trajectories of the reference walks in tests/data (written by
tests/make_reference.py) agree to 1e-9."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from make_reference import REFERENCE_WALKS, sampled

from harpy.control.gait import load_gait
from harpy.sim.walk import run_walk, without_timing

DATA = Path(__file__).parent / "data"
TOLERANCE = 1e-9  # absolute, in the units of each number (m, rad, N, J, s, ...)


def assert_same(value, reference, where: str = "summary") -> None:
    """Equal structure, strings and flags; numbers within TOLERANCE (None and inf alike).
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
                else abs(value - reference) <= TOLERANCE), (where, value, reference)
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
            np.testing.assert_allclose(trajectory[key], reference[key], rtol=0,
                                       atol=TOLERANCE, err_msg=key)
