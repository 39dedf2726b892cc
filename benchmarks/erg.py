"""Microseconds per ERG update (the generic governor, four VLIP constraints).

    python benchmarks/erg.py [--number 20000]
"""

from __future__ import annotations

import argparse
import statistics
import timeit

import numpy as np

from harpy.control.erg import ExplicitReferenceGovernor, LinearConstraints


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=20000)
    args = parser.parse_args()
    mass, kp, kd = 0.7, 1600.0, 80.0
    erg = ExplicitReferenceGovernor(np.diag([mass * kp, mass]), kappa=2000.0, eta=0.002,
                                    dt=1e-3)
    constraints = LinearConstraints(
        c_x=np.array([[mass * kp, mass * kd], [-mass * kp, -mass * kd], [-1.0, 0.0],
                      [1.0, 0.0]]),
        c_w=np.array([-mass * kp, mass * kp, 0.0, 0.0]),
        c_lim=np.array([5.4, 5.6, 0.50, -0.30]))
    x = np.array([0.478, 0.0])
    cases = {"reference reached (no move)": 0.478, "moving toward r": 0.49,
             "constraint active (halving)": 0.60}
    print(f"{'ERG update':<32}{'median us':>10}")
    for name, r in cases.items():
        def update(r=r):
            erg.reset(0.478)
            erg.update(x, r, constraints)

        times = timeit.repeat(update, repeat=7, number=args.number)
        print(f"{name:<32}{statistics.median(times) / args.number * 1e6:>10.1f}")


if __name__ == "__main__":
    main()
