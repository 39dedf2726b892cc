"""Microseconds per DS controller step: the linearised MPC on ProxSuite, the same QP on
OSQP, and the CasADi NMPC (IPOPT), over DS phases from perturbed post-impact states, and
the ProxSuite MPC's steps in the default walk.

    python benchmarks/mpc.py [--phases 30] [--nmpc-phases 3] [--rounds 3] [--baseline PATH]

Target (issue 16): the ProxSuite MPC step (linearise + build + solve) at most 200 us median
(goal 150).

Each DS phase from a perturbed state is a walk of its own (``double_support_phase``): since
26266f1 a walk starts its QPs cold, where trees before it warm-started them from the phase
before. Across that commit, compare the default walk's row, whose phases warm-start from
each other in every tree.
"""

from __future__ import annotations

import argparse

import numpy as np
from compare import print_table, run

ROWS = {"ProxSuite (linearised MPC)": "<= 200", "OSQP (same QP)": "",
        "CasADi NMPC (IPOPT)": "", "ProxSuite, in the default walk": "<= 200"}


def _phases(robot, gait, controller, phases: int, seed: int = 0) -> None:
    from harpy.control.hzd import HzdController
    from harpy.sim.hybrid import HybridSimulator
    from harpy.sim.scenarios import perturbed_post_impact

    rng = np.random.default_rng(seed)
    simulator = HybridSimulator(robot, gait, HzdController(robot, gait), controller)
    for _ in range(phases):
        q, v = perturbed_post_impact(robot, gait, hip_velocity=rng.normal(0, 0.03, 2),
                                     torso_rate=rng.normal(0, 0.5))
        simulator.double_support_phase(q, v)


def measure(args: argparse.Namespace) -> dict[str, list[float]]:
    import harpy
    from harpy.control.ds_mpc import LinearizedMpc
    from harpy.control.ds_nmpc import NonlinearMpc
    from harpy.control.gait import load_gait
    from harpy.sim.walk import WalkOptions, build_simulator

    robot, gait = harpy.load(), load_gait()
    samples = {}
    for row, make, phases in (
            ("ProxSuite (linearised MPC)", lambda: LinearizedMpc(robot, gait), args.phases),
            ("OSQP (same QP)", lambda: LinearizedMpc(robot, gait, solver="osqp"), args.phases),
            ("CasADi NMPC (IPOPT)", lambda: NonlinearMpc(robot, gait), args.nmpc_phases)):
        controller = make()
        _phases(robot, gait, controller, 1, seed=99)  # warm-up: QP set-up, code generation
        controller.stats.step_us.clear()
        _phases(robot, gait, controller, phases)
        samples[row] = list(controller.stats.step_us)
    simulator = build_simulator(robot, gait, WalkOptions(steps=5))
    simulator.run(5)
    samples["ProxSuite, in the default walk"] = list(simulator.ds_controller.stats.step_us)
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--phases", type=int, default=30)
    parser.add_argument("--nmpc-phases", type=int, default=3)
    _, samples = run(parser, measure)
    print_table("DS controller step", "us", samples, ROWS)


if __name__ == "__main__":
    main()
