"""The walk computes the same numbers as main before the speed work (issue 16): the
summaries and the sampled trajectories of the reference walks in tests/data (written by
tests/make_reference.py from b5c69d3 with the two fixes of tests/data/reference.patch)
agree exactly in every discrete outcome (steps, contact modes, events, flags), and in every
number, whole walk long:

- the default walk to the issue's 1e-9 (in the units of each number: m, rad, N, N s, s...).
  Measured: 1.1e-10 m/s in v, 3.4e-12 in the summary. A relative 1e-15 on every SS torque
  moves it by up to 1.4e-10 (``python benchmarks/roundoff.py``): the kernels' other order of
  the same arithmetic moves it less than round-off alone would;
- the pushed walk to 1e-8. Measured: 5.2e-10. Its push, a foot that slides and an early,
  fast touchdown make it seven times as sensitive: the same relative 1e-15 moves it by up to
  9.6e-10, so 1e-9 would leave it no margin over round-off.

The DS commands are quantised to 1e-8 (``mpc.input_resolution``): one that lay within the
kernels' difference of a rounding boundary would move by a whole quantum and fail the
default walk's test. None does in these walks.
"""

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from make_reference import REFERENCE_WALKS, patch_sha256, sampled

from harpy.control.gait import load_gait
from harpy.sim.walk import run_walk, without_timing

DATA = Path(__file__).parent / "data"
REFERENCE_COMMIT = "b5c69d3"  # main before the speed work
TOLERANCE = {"default_walk": 1e-9, "pushed_walk": 1e-8}  # in the units of each number


def assert_same(value, reference, tolerance: float, where: str = "summary") -> None:
    """Equal structure, strings and flags; numbers within ``tolerance`` (None and inf alike).
    A field added to the summary since the reference (``fall_cause``) is not compared."""
    if isinstance(reference, dict):
        assert isinstance(value, dict) and value.keys() >= reference.keys(), where
        for key in reference:
            assert_same(value[key], reference[key], tolerance, f"{where}.{key}")
    elif isinstance(reference, list | tuple):
        assert isinstance(value, list | tuple) and len(value) == len(reference), where
        for i, (a, b) in enumerate(zip(value, reference, strict=True)):
            assert_same(a, b, tolerance, f"{where}[{i}]")
    elif isinstance(reference, float) and not isinstance(value, bool):
        assert isinstance(value, int | float), where
        assert (value == reference if math.isinf(reference)
                else abs(value - reference) <= tolerance), (where, value, reference)
    else:
        assert value == reference, (where, value, reference)


@pytest.mark.parametrize("name", sorted(REFERENCE_WALKS))
def test_the_references_are_main_before_the_speed_work_with_the_two_fixes(name):
    tree = json.loads((DATA / f"{name}.json").read_text())["tree"]
    assert tree["commit"].startswith(REFERENCE_COMMIT)
    assert tree["patch_sha256"] == patch_sha256((DATA / "reference.patch").read_text())


# The pushed walk's stance foot leaves the ground for 0.2 ms, where the phase of the
# measured hip (the default) and of leg odometry (the reference's, which assumed the foot
# held) part: it is walked with the phase from the legs, the default walk with both.
WALKS = {"default_walk": [REFERENCE_WALKS["default_walk"],
                          replace(REFERENCE_WALKS["default_walk"], phase_from_legs=True)],
         "pushed_walk": [replace(REFERENCE_WALKS["pushed_walk"], phase_from_legs=True)]}


@pytest.mark.parametrize(("name", "options"), [(name, options) for name in sorted(WALKS)
                                               for options in WALKS[name]])
def test_the_walk_computes_the_reference_numbers(robot, name, options):
    tolerance = TOLERANCE[name]
    result = run_walk(robot, load_gait("paper"), options)
    # JSON's round trip: tuples as lists, inf as Infinity, exactly as the reference was kept.
    summary = json.loads(json.dumps(without_timing(result.summary)))
    reference = without_timing(json.loads((DATA / f"{name}.json").read_text())["summary"])
    assert_same(summary, reference, tolerance)
    trajectory = sampled(result.trajectory)
    with np.load(DATA / f"{name}.npz") as reference:
        assert trajectory.keys() == set(reference.files)
        for key in reference.files:
            assert trajectory[key].shape == reference[key].shape, key
            np.testing.assert_allclose(trajectory[key], reference[key], rtol=0,
                                       atol=tolerance, err_msg=key)
