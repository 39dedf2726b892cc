"""Microseconds per DS controller step: the linearised MPC on ProxSuite, the same QP on
OSQP, and the CasADi NMPC (IPOPT), over DS phases from perturbed post-impact states.

    python benchmarks/mpc.py [--phases 30] [--nmpc-phases 3]

Target (issue 5): the ProxSuite MPC step (linearise + build + solve) at most 300 us median.
"""

from __future__ import annotations

import argparse

import numpy as np

import harpy
from harpy.control.ds_mpc import LinearizedMpc
from harpy.control.ds_nmpc import NonlinearMpc
from harpy.control.gait import load_gait
from harpy.control.hzd import HzdController
from harpy.sim.hybrid import HybridSimulator
from harpy.sim.scenarios import perturbed_post_impact


def run(robot, gait, controller, phases: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    simulator = HybridSimulator(robot, gait, HzdController(robot, gait), controller)
    errors = []
    for _ in range(phases):
        q, v = perturbed_post_impact(robot, gait, hip_velocity=rng.normal(0, 0.03, 2),
                                     torso_rate=rng.normal(0, 0.5))
        report = simulator.double_support_phase(q, v)[2]
        errors.append(report.invariance_error)
    return controller.stats, np.array(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--phases", type=int, default=30)
    parser.add_argument("--nmpc-phases", type=int, default=3)
    args = parser.parse_args()
    robot, gait = harpy.load(), load_gait()
    # Warm-up phase (first QP initialisations, CasADi code generation) not counted.
    rows = []
    for name, make, phases in (
        ("ProxSuite (linearised MPC)", lambda: LinearizedMpc(robot, gait), args.phases),
        ("OSQP (same QP)", lambda: LinearizedMpc(robot, gait, solver="osqp"), args.phases),
        ("CasADi NMPC (IPOPT)", lambda: NonlinearMpc(robot, gait), args.nmpc_phases),
    ):
        controller = make()
        run(robot, gait, controller, 1, seed=99)
        controller.stats.step_us.clear()
        controller.stats.solve_us.clear()
        stats, errors = run(robot, gait, controller, phases)
        rows.append((name, np.median(stats.step_us), np.max(stats.step_us),
                     np.median(stats.solve_us), len(stats.fallbacks), np.median(errors),
                     np.median(errors[:args.nmpc_phases])))
    base = rows[0][1]
    print(f"{'DS controller step':<28}{'median us':>11}{'max us':>11}{'solve us':>10}"
          f"{'ratio':>9}{'fallbacks':>10}{'end error':>10}{'common':>8}")
    for name, median, worst, solve, fallbacks, error, common in rows:
        print(f"{name:<28}{median:>11.0f}{worst:>11.0f}{solve:>10.0f}{median / base:>9.2f}"
              f"{fallbacks:>10d}{error:>10.3f}{common:>8.3f}")
    verdict = "met" if base <= 300 else "MISSED"
    print(f"\ntarget: ProxSuite step <= 300 us median: {verdict}")
    print("end error: median distance to x_s0 at the end of DS, in tracking scales, over each"
          f" row's phases; common: over the first {args.nmpc_phases}, which every row ran")


if __name__ == "__main__":
    main()
