"""Long unpushed walks of every packaged gait on the nominal body and floor: for each, the
steps walked, the steps whose impact eq. (3) could not hold or in which a foot slid, the
joint-stop and joint-rate events, the last step's speed, the least normal force and the
largest friction ratio of the walk.

    python benchmarks/long_walks.py [--steps 100] [--gaits thrust no-thrust ...]

A gait designed for zero thrust is walked without thrust, as ``harpy gait check`` walks it.
"""

from __future__ import annotations

import argparse
import time
import warnings


def main() -> None:
    import harpy
    from harpy.control.gait import packaged_gaits
    from harpy.control.gait_library import load_walking_gait, nominal_gait
    from harpy.sim.gait_check import designed_with_thrust
    from harpy.sim.walk import WalkOptions, run_walk

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--gaits", nargs="+", default=list(packaged_gaits()))
    args = parser.parse_args()
    warnings.simplefilter("ignore")  # a gait made for other DS settings warns once each
    robot = harpy.load()
    for name in args.gaits:
        walking = load_walking_gait(name)
        thrust = designed_with_thrust(nominal_gait(walking))
        started = time.perf_counter()
        summary = run_walk(robot, walking, WalkOptions(steps=args.steps, thrust=thrust)).summary
        steps = summary["steps"]
        stops = sum(len(step["joint_limit_events"]) for step in steps)
        rates = sum(len(step["joint_rate_events"]) for step in steps)
        least = min(min(step["min_normal_force_n"].values()) for step in steps)
        friction = max(step["max_friction_ratio"]["overall"] for step in steps)
        print(f"{name:<18} thrust {'on ' if thrust else 'off'}  {summary['steps_completed']}"
              f"/{args.steps} steps{', FELL' if summary['fell'] else ''}; inadmissible impacts"
              f" {summary['inadmissible_impact_steps']}, slips {summary['slip_steps']},"
              f" joint stops {stops}, joint rates {rates}; last speed"
              f" {steps[-1]['speed_mps']:.4f} m/s, least normal force {least:.3f} N, largest"
              f" friction ratio {friction:.3f} ({time.perf_counter() - started:.1f} s)",
              flush=True)


if __name__ == "__main__":
    main()
