"""Gait design wall time (CasADi + IPOPT, from scratch) of the default targets.

    python benchmarks/gait.py [--repeat 1] [--rounds 3] [--baseline PATH]

Target (issue 16): ``harpy gait design`` of the default targets in at most 5 s. Only the
default targets: the admissible-impact constraint leaves other step lengths (0.16, 0.28,
0.32 m) without a solution (README, known limits).
"""

from __future__ import annotations

import argparse
import time

from compare import print_table, run

ROW = "step 0.3 m at 0.45 m/s (default)"


def measure(args: argparse.Namespace) -> dict[str, list[float]]:
    import harpy
    from harpy.control.gait_design import GaitTargets, design_gait

    robot = harpy.load()
    samples: dict[str, list[float]] = {ROW: [], "IPOPT iterations": []}
    for _ in range(args.repeat):
        started = time.perf_counter()
        gait = design_gait(robot, GaitTargets())
        samples[ROW].append(time.perf_counter() - started)
        samples["IPOPT iterations"].append(gait.design["ipopt_iterations"])
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=1, help="designs per worker")
    _, samples = run(parser, measure)
    print_table("gait design", "s", {tree: {ROW: rows[ROW]} for tree, rows in samples.items()},
                {ROW: "<= 5"})
    print_table("gait design", "iters", {tree: {"IPOPT iterations": rows["IPOPT iterations"]}
                                         for tree, rows in samples.items()},
                {"IPOPT iterations": ""})


if __name__ == "__main__":
    main()
