"""Microseconds per ERG update (the generic governor, four VLIP constraints) and per sample of
the SS controller, standard and with the ERG, next to the plain HZD controller.

    python benchmarks/erg.py [--number 20000]
"""

from __future__ import annotations

import argparse
import statistics
import timeit

import numpy as np

import harpy
from harpy.control.erg import ExplicitReferenceGovernor
from harpy.control.gait import load_gait
from harpy.control.hzd import Gains, HzdController
from harpy.control.interface import Measurement
from harpy.control.vlip_erg import VlipErgController, vlip_constraints


def median_us(function, number: int) -> float:
    return statistics.median(timeit.repeat(function, repeat=7, number=number)) / number * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=20000)
    args = parser.parse_args()
    mass, gains, gravity_force = 0.7, Gains.critically_damped(), 6.6
    erg = ExplicitReferenceGovernor(np.diag([mass * gains.kp, mass]), kappa=2000.0, eta=0.002,
                                    dt=1e-3)
    constraints = vlip_constraints(mass, gains, (1.0 - gravity_force, 12.0 - gravity_force),
                                   (0.30, 0.50))
    x = np.array([0.478, 0.0])
    cases = {"reference reached (no move)": 0.478, "moving toward r": 0.49,
             "constraint active (halving)": 0.60}
    print(f"{'call':<40}{'median us':>10}")
    for name, r in cases.items():
        def update(r=r):
            erg.reset(0.478)
            erg.update(x, r, constraints)

        print(f"{'ERG update, ' + name:<40}{median_us(update, args.number):>10.1f}")

    robot, gait = harpy.load(), load_gait()
    measurement = Measurement(gait.ss_q[20], gait.ss_v[20], contact=(False, True))
    number = max(args.number // 20, 100)
    hzd = HzdController(robot, gait)
    baseline = median_us(lambda: hzd.control(0.0, measurement), number)
    print(f"{'SS sample, plain HZD (baseline)':<40}{baseline:>10.1f}")
    for name, use_erg in (("standard (w = r)", False), ("with the ERG", True)):
        controller = VlipErgController(robot, gait, use_erg=use_erg)
        controller.start(0.0, measurement)
        us = median_us(lambda c=controller: c.control(0.0, measurement), number)
        print(f"{'SS sample, ' + name:<40}{us:>10.1f}   {us / baseline:.2f}x the baseline")


if __name__ == "__main__":
    main()
