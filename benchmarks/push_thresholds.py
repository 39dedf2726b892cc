"""Push thresholds by bisection on the nominal body and floor: the largest impulse (N s) on
the torso COM, forward (0 deg) and backward (180 deg), at a phase of step 1, that the walk
survives for 4 steps, for each gait (a packaged name or a file) and configuration.

    python benchmarks/push_thresholds.py [--gaits thrust no-thrust paper] [--phases 0.1 0.5 0.9]
                                         [--ss-thrust] [--tolerance 0.002]

Bisection assumes that a walk which survives an impulse survives every smaller one; the
table gives the interval the bisection ended in (survived, fell).
"""

from __future__ import annotations

import argparse
import warnings


def survives(robot, walking, options) -> bool:
    from harpy.sim.walk import run_walk

    return not run_walk(robot, walking, options).summary["fell"]


def threshold(robot, walking, angle: float, phase: float, base, high: float,
              tolerance: float) -> tuple[float, float]:
    """(largest impulse survived, smallest fallen) from bisection on [0, high]."""
    from dataclasses import replace

    from harpy.sim.walk import Push

    def walks(impulse: float) -> bool:
        push = Push(kind="impulse", magnitude=impulse, angle=angle, step=1, phase=phase)
        return survives(robot, walking, replace(base, push=push))

    if walks(high):
        return high, float("inf")
    low = 0.0
    while high - low > tolerance:
        middle = 0.5 * (low + high)
        low, high = (middle, high) if walks(middle) else (low, middle)
    return low, high


def main() -> None:
    import harpy
    from harpy.control.gait_library import load_walking_gait
    from harpy.sim.walk import WalkOptions

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gaits", nargs="+", default=["thrust", "no-thrust", "paper"])
    parser.add_argument("--phases", nargs="+", type=float, default=[0.1, 0.5, 0.9])
    parser.add_argument("--ss-thrust", action="store_true", help="thrust in SS as well")
    parser.add_argument("--no-thrust", action="store_true", help="thrust off in DS")
    parser.add_argument("--high", type=float, default=0.3, help="N s, bisection's top")
    parser.add_argument("--tolerance", type=float, default=0.002, help="N s")
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # a gait made for other DS settings warns once each
    robot = harpy.load()
    base = WalkOptions(steps=4, ss_thrust=args.ss_thrust, thrust=not args.no_thrust)
    width = max(len(name) for name in args.gaits) + 2
    print(f"{'gait':<{width}}{'push':<10}" + "".join(f"{'phase ' + str(p):>18}"
                                                    for p in args.phases))
    for name in args.gaits:
        walking = load_walking_gait(name)
        for label, angle in (("forward", 0.0), ("backward", 180.0)):
            cells = []
            for phase in args.phases:
                low, high = threshold(robot, walking, angle, phase, base, args.high,
                                      args.tolerance)
                cells.append(f"{low:.3f}-{high:.3f}" if high != float("inf")
                             else f">= {low:.3f}")
            print(f"{name:<{width}}{label:<10}" + "".join(f"{cell:>18}" for cell in cells),
                  flush=True)


if __name__ == "__main__":
    main()
