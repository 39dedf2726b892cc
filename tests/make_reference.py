"""Writes the reference walks that tests/test_same_numbers.py compares against (issue 16):
the default walk (5 steps) and the pushed walk of tests/test_walk.py, whose feet slide (the
plant's generic modes): their summaries without the timing fields, and every tenth sample of
their trajectories and the last. The summary's extremes (peak torques, least normal forces, ...)
cover every sample, and an error at one sample shows in all later ones.

    python tests/make_reference.py [--out tests/data]

Made from main at b5c69d3, before the speed work, with one physics fix applied to that
tree: a foot that starts to stick is held on the ground plane (``plant.ground_anchor``), not
up to GROUND_SLACK below it. Run it on a tree only to re-make the reference after a change
that is meant to change the numbers, and say so in the commit.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import numpy as np
from test_walk import PUSH

import harpy
from harpy.control.gait import load_gait
from harpy.sim.walk import Push, WalkOptions, run_walk, without_timing

# name -> options; the push is the one of tests/test_walk.py that makes a foot slide.
REFERENCE_WALKS = {
    "default_walk": WalkOptions(steps=5),
    "pushed_walk": WalkOptions(push=Push.parse(PUSH)),
}
# Every this many control samples (and the last) are kept in the reference.
EVERY = 10


def sampled(trajectory: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every EVERY-th sample and the last of each array, with the indices kept as
    ``index`` (the control samples) and ``vlip_index`` (the VLIP records)."""
    def rows(n: int) -> np.ndarray:
        return np.unique(np.r_[0:n:EVERY, n - 1])

    index, vlip_index = rows(len(trajectory["t"])), rows(len(trajectory["vlip_t"]))
    kept = {key: value[vlip_index if key.startswith("vlip_") else index]
            for key, value in trajectory.items()}
    return {**kept, "index": index, "vlip_index": vlip_index}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent / "data"))
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    def git(*command: str) -> str:
        return subprocess.run(["git", *command], capture_output=True, text=True,
                              cwd=Path(harpy.__file__).parent).stdout.strip()

    commit = git("rev-parse", "--short", "HEAD")
    if git("status", "--porcelain", "--untracked-files=no"):
        commit += " with uncommitted changes"
    robot, gait = harpy.load(), load_gait()
    for name, options in REFERENCE_WALKS.items():
        result = run_walk(robot, gait, options)
        summary = without_timing(result.summary)
        (out / f"{name}.json").write_text(json.dumps({"commit": commit, "summary": summary},
                                                     indent=None))
        np.savez_compressed(out / f"{name}.npz", **sampled(result.trajectory))
        print(f"{name}: {len(result.trajectory['t'])} samples, from {commit}")


if __name__ == "__main__":
    main()
