"""Wall time and real-time factor of the full walk (SS HZD + ERG, impact, DS MPC).

    python benchmarks/walk.py [--repeat 3]

Targets (issue 6): real-time factor at least 1 with the QP MPC (goal 10); 20 steps stable.
"""

from __future__ import annotations

import argparse
import statistics
import time

import harpy
from harpy.control.gait import load_gait
from harpy.sim.walk import WalkOptions, run_walk


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    robot, gait = harpy.load(), load_gait()
    print(f"{'walk':<26}{'wall s':>9}{'sim s':>8}{'RTF':>7}{'fell':>6}  target")
    for label, options in (("5 steps, QP MPC", WalkOptions(steps=5)),
                           ("20 steps, QP MPC", WalkOptions(steps=20)),
                           ("1 step, CasADi NMPC", WalkOptions(steps=1, mpc="nmpc"))):
        runs = []
        for _ in range(args.repeat if options.mpc == "qp" else 1):
            started = time.perf_counter()
            summary = run_walk(robot, gait, options).summary
            runs.append((time.perf_counter() - started, summary))
        wall = statistics.median(w for w, _ in runs)
        summary = runs[0][1]
        simulated = summary["simulated_time_s"]
        target = ("RTF >= 1: " + ("met" if simulated / wall >= 1 else "MISSED")
                  if options.mpc == "qp" else "")
        print(f"{label:<26}{wall:>9.2f}{simulated:>8.2f}{simulated / wall:>7.2f}"
              f"{summary['fell']!s:>6}  {target}")


if __name__ == "__main__":
    main()
