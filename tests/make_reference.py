"""Writes the reference walks that tests/test_same_numbers.py compares against (issue 16):
the default walk (5 steps) and a pushed walk whose feet slide (the plant's generic modes):
their summaries, and every tenth sample of their trajectories and the last. The summary's
extremes (peak torques, least normal forces, ...) cover every sample, and an error at one
sample shows in all later ones.

The references are main at b5c69d3, before the speed work, with the two fixes of
``reference.patch`` (beside them in tests/data) and nothing else:

- a foot that starts to stick is held on the ground plane (``plant.ground_anchor``), not up
  to GROUND_SLACK below it;
- a Bezier polynomial at a scalar phase is evaluated in its Bernstein form. The power form
  that b5c69d3 used there loses 5e-13 m in the degree-12 fit r(s) of the VLIP (against
  exact rational arithmetic; the Bernstein form: 3e-16), which the ERG's gains made 2e-10
  N m in the torques and the walk 1e-7 m/s by its fifth step.

To re-make them (only after a change that is meant to change the numbers; say so in the
commit), from the repository's root:

    git worktree add /tmp/reference b5c69d3
    git -C /tmp/reference apply "$PWD/tests/data/reference.patch"
    PYTHONPATH=/tmp/reference python tests/make_reference.py

The JSON records the commit of the tree that ran and the SHA-256 of its diff (``DIFF``,
whose options make it the same whatever git's configuration), which the test checks
against reference.patch, written by that command.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
from pathlib import Path

import numpy as np

import harpy
from harpy.cli import parse_push
from harpy.control.gait import load_gait
from harpy.sim.walk import WalkOptions, run_walk

# N s forward on the torso COM late in step 2 (0.21 m/s for 0.7 kg): its touchdown comes
# early and fast, and a foot slides.
PUSH = "impulse=0.15,step=2,phase=0.9"
# name -> options
REFERENCE_WALKS = {
    "default_walk": WalkOptions(steps=5),
    "pushed_walk": WalkOptions(push=parse_push(PUSH)),
}
# Every this many control samples (and the last) are kept in the reference.
EVERY = 10
# The tree's changes since its commit, as reference.patch holds them.
DIFF = ("diff", "--no-color", "--no-ext-diff", "--no-textconv", "--no-relative", "--no-renames",
        "--full-index", "--src-prefix=a/", "--dst-prefix=b/", "--unified=3",
        "--diff-algorithm=myers", "--indent-heuristic", "HEAD")


def sampled(trajectory: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every EVERY-th sample and the last of each array, with the indices kept as
    ``index`` (the control samples) and ``vlip_index`` (the VLIP records)."""
    def rows(n: int) -> np.ndarray:
        return np.unique(np.r_[0:n:EVERY, n - 1])

    index, vlip_index = rows(len(trajectory["t"])), rows(len(trajectory["vlip_t"]))
    kept = {key: value[vlip_index if key.startswith("vlip_") else index]
            for key, value in trajectory.items()}
    return {**kept, "index": index, "vlip_index": vlip_index}


def patch_sha256(diff: str) -> str:
    return hashlib.sha256(diff.encode()).hexdigest()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent / "data"))
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def git(*command: str) -> str:
        return subprocess.run(["git", *command], capture_output=True, text=True, check=True,
                              cwd=Path(harpy.__file__).parent).stdout

    tree = {"commit": git("rev-parse", "HEAD").strip(), "patch_sha256": patch_sha256(git(*DIFF))}
    robot, gait = harpy.load(), load_gait("paper")
    for name, options in REFERENCE_WALKS.items():
        result = run_walk(robot, gait, options)
        (out / f"{name}.json").write_text(json.dumps({"tree": tree, "summary": result.summary}))
        np.savez_compressed(out / f"{name}.npz", **sampled(result.trajectory))
        print(f"{name}: {len(result.trajectory['t'])} samples, from {tree}")


if __name__ == "__main__":
    main()
