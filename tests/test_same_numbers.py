"""The walk computes the same numbers as main before the speed work (issue 16): the
summaries and the sampled trajectories of the reference walks in tests/data (written by
tests/make_reference.py) agree exactly in every discrete outcome (steps, contact modes,
events, flags), and every number x within ATOL + RTOL |x_reference|; the first step to
1e-9.

Why not 1e-9 for the whole walk: since the speed work, the plant and the controllers
evaluate the same equations through CasADi instead of Pinocchio, in another order. At the
first sample the torques differ from the reference's by 4e-15 N m; after the first plant
period the states differ by one ulp (9e-16 m/s), which the controller's feedback turns into
7e-13 N m at once and the unstable torso between impacts grows: 2.3e-10 N in the forces by
the end of the first step, 1.2e-7 m/s in v and 1.1e-7 N by the fifth (3e-8 relative), with
DS commands then rounding to the neighbouring 1e-8 quantum. ``python
benchmarks/roundoff.py`` prints the table, and how far a relative 1e-15 on the torques alone
moves the walk (3e-10 to 2e-9 m/s). Matching 1e-9 throughout would take the reference's
order of arithmetic, operation by operation. The tolerance, in the units of each number
(m, rad, N, N s, s, ...), is 1e-7 absolute (a tenth of the plant's contact tolerance,
``GROUND_TOLERANCE``, 1e-6 m) and 1e-6 of the reference value; the new order uses at most
a fifth of it (0.08 in the default walk, 0.19 in the pushed walk's forces)."""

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


def test_the_first_step_computes_the_reference_numbers_to_1e_9(robot):
    """The default walk's first step (SS with the ERG, the touchdown and its impact, the DS
    with the MPC) to the issue's 1e-9 in every array: the walk has not yet grown the new
    order of arithmetic past it there (measured: 2.3e-10 N in the forces, 8e-11 m/s in v;
    by the end of the second step 1.8e-8 m/s), so any change of the equations shows at this
    scale. (The pushed walk's first step is the same walk: its push comes at step 2.)"""
    name = "default_walk"
    trajectory = sampled(run_walk(robot, load_gait(), REFERENCE_WALKS[name]).trajectory)
    with np.load(DATA / f"{name}.npz") as reference:
        first = reference["step"] == 0
        end = reference["t"][first].max()
        first_vlip = reference["vlip_t"] <= end
        assert first.sum() > 60 and first_vlip.sum() > 50  # the whole first step is kept
        for key in reference.files:
            rows = first_vlip if key.startswith("vlip_") else first
            np.testing.assert_allclose(trajectory[key][rows], reference[key][rows], rtol=0,
                                       atol=1e-9, err_msg=key)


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
