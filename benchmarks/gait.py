"""Gait design wall time and IPOPT iterations; real-time factor of the paper's loop (HZD, DS MPC).

    python benchmarks/gait.py [--repeat 3]

Target (issue 3): a periodic gait from scratch in under 60 s on this machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import harpy
from harpy.control.ds_mpc import LinearizedMpc
from harpy.control.gait import load_gait
from harpy.control.gait_design import GaitTargets, design_gait
from harpy.control.hzd import HzdController
from harpy.sim.hybrid import HybridSimulator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    robot = harpy.load()

    print(f"{'gait design':<36}{'median s':>10}{'max s':>10}{'iterations':>12}  target")
    # Near its default targets only: the admissible-impact constraint leaves other step
    # lengths (0.16, 0.28, 0.32 m) without a solution (README, known limits).
    for targets in (GaitTargets(),):
        times, iterations = [], []
        for _ in range(args.repeat):
            started = time.perf_counter()
            gait = design_gait(robot, targets)
            times.append(time.perf_counter() - started)
            iterations.append(gait.design["ipopt_iterations"])
        label = f"step {targets.step_length} m at {targets.speed} m/s"
        verdict = "met" if max(times) < 60 else "MISSED"
        print(f"{label:<36}{statistics.median(times):>10.2f}{max(times):>10.2f}"
              f"{statistics.median(iterations):>12.0f}  < 60 s: {verdict}")

    gait = load_gait()
    simulator = HybridSimulator(robot, gait, HzdController(robot, gait),
                                LinearizedMpc(robot, gait))
    print(f"\n{'SS + impact + DS MPC, 20 steps':<36}{'wall s':>10}{'sim s':>10}{'RTF':>12}")
    runs = []
    for _ in range(args.repeat):
        started = time.perf_counter()
        log = simulator.run(20)
        runs.append((time.perf_counter() - started, log.t[-1]))
    wall, simulated = sorted(runs)[len(runs) // 2]
    print(f"{'median run':<36}{wall:>10.2f}{simulated:>10.2f}{simulated / wall:>12.2f}")


if __name__ == "__main__":
    main()
