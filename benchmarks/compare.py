"""The benchmarks' harness: a benchmark's ``measure(args)`` runs in worker processes, one at a
time, alternating between this tree and a pinned baseline tree (``--baseline PATH``, e.g.
made with ``git worktree add ../baseline b5c69d3``), so that both see the same machine load.
Each worker imports ``harpy`` from its tree (PYTHONPATH) and returns lists of samples by row;
``print_table`` prints their medians and the ratio baseline / new.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
Samples = dict[str, list[float]]


def run(parser: argparse.ArgumentParser, measure: Callable[[argparse.Namespace], Samples]
        ) -> tuple[argparse.Namespace, dict[str, Samples]]:
    """Parse the benchmark's options and the harness's; return the samples by tree
    ("baseline", "new") and row. In a worker, print its samples and exit."""
    parser.add_argument("--baseline", metavar="PATH",
                        help="a tree of harpy to measure too, alternating with this one")
    parser.add_argument("--rounds", type=int, default=3,
                        help="worker processes per tree, alternating (default 3)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(measure(args)))
        sys.exit(0)
    trees = {"new": ROOT}
    if args.baseline:
        trees = {"baseline": Path(args.baseline).resolve(), **trees}
    samples: dict[str, Samples] = {label: {} for label in trees}
    script = Path(sys.argv[0]).resolve()
    for tree in trees.values():
        _warm_up(tree)
    for round_ in range(args.rounds):
        for label, tree in trees.items():
            print(f"round {round_ + 1}/{args.rounds}: {label} ({tree})", file=sys.stderr)
            # Outside the tree: the working folder must not shadow PYTHONPATH's harpy.
            done = subprocess.run([sys.executable, str(script), *sys.argv[1:], "--worker"],
                                  env=_importing(tree), cwd=tempfile.gettempdir(),
                                  capture_output=True, text=True)
            if done.returncode != 0:
                sys.exit(f"the {label} worker failed:\n{done.stderr}")
            for row, values in json.loads(done.stdout.splitlines()[-1]).items():
                samples[label].setdefault(row, []).extend(values)
    return args, samples


# One step of the default walk, so that no measured walk runs on the virtual machine while
# its kernels compile (a kernel not in the cache does), then a wait for its compiles, which
# a process does not wait for when it ends. (The gait design's node functions compile
# before its first design ends.)
_WARM_UP = """
import harpy
from harpy.control.gait import load_gait
from harpy.sim.walk import WalkOptions, run_walk

run_walk(harpy.load(), load_gait(), WalkOptions(steps=1))
try:
    from harpy.dynamics.kernel import wait_for_compiles
except ImportError:  # a tree from before the compiled kernels (the baseline)
    pass
else:
    wait_for_compiles()
"""


def names_its_gaits() -> bool:
    """Whether the harpy imported names its packaged gaits (``load_gait("paper")``); trees
    from before the names (0a5d256) had one, the paper's gait."""
    try:
        from harpy.control.gait import packaged_gaits  # noqa: F401
    except ImportError:
        return False
    return True


def _warm_up(tree: Path) -> None:
    subprocess.run([sys.executable, "-c", _WARM_UP], env=_importing(tree),
                   cwd=tempfile.gettempdir(), check=True, capture_output=True)


def _importing(tree: Path) -> dict[str, str]:
    """The environment of a process that imports ``harpy`` from ``tree``."""
    return {**os.environ, "PYTHONPATH": str(tree)}


def print_table(title: str, unit: str, samples: dict[str, Samples], rows: dict[str, str],
                higher_is_better: bool = False) -> None:
    """Medians of ``rows`` (name -> target, e.g. ">= 10", or "") for each tree, the speed-up
    of the new tree over the baseline, and whether the new median meets the target."""
    labels = list(samples)
    header = f"{title:<36}{'n':>5}" + "".join(f"{label + ' ' + unit:>18}" for label in labels)
    print(header + (f"{'speed-up':>10}" if "baseline" in samples else "") + "  target")
    for row, target in rows.items():
        if not all(samples[label].get(row) for label in labels):
            continue  # not measured in this run (e.g. --nmpc-phases 0)
        medians = {label: statistics.median(samples[label][row]) for label in labels}
        line = f"{row:<36}{len(samples['new'][row]):>5}" + "".join(
            f"{medians[label]:>18.3f}" for label in labels)
        if "baseline" in samples:
            ratio = medians["new"] / medians["baseline"]
            line += f"{ratio if higher_is_better else 1 / ratio:>10.2f}"
        if target:
            relation, bound = target.split()
            met = (medians["new"] >= float(bound) if relation == ">="
                   else medians["new"] <= float(bound))
            line += f"  {target}: {'met' if met else 'MISSED'}"
        print(line)
    print("(n: samples a row and tree, from alternating worker processes; medians)\n")
