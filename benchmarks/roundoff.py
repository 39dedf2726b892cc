"""How far round-off moves the reference walks: the largest difference, per trajectory
array, between the walk and the same walk with its SS torques perturbed by a relative
``--noise`` (seeded, a fresh draw at every sample); beside it, how far this tree's walk is
from the references of tests/data (main before the speed work, issue 16).

    python benchmarks/roundoff.py [--noise 1e-15] [--seeds 3]

The first column is how far round-off alone moves each walk (its sensitivity); the second,
how far the kernels' other order of the same arithmetic has moved it. The first sets the
tolerances of tests/test_same_numbers.py: 1e-9 for the default walk, 1e-8 for the pushed
walk, which is seven times as sensitive.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

TESTS = Path(__file__).resolve().parents[1] / "tests"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise", type=float, default=1e-15,
                        help="relative perturbation of each SS torque (default 1e-15, ~5 ulp)")
    parser.add_argument("--seeds", type=int, default=3, help="perturbed walks per reference")
    args = parser.parse_args()
    sys.path.insert(0, str(TESTS))
    from make_reference import REFERENCE_WALKS, sampled

    import harpy
    from harpy.control.gait import load_gait
    from harpy.control.vlip_erg import VlipErgController
    from harpy.sim.walk import run_walk

    robot, gait = harpy.load(), load_gait()
    control = VlipErgController.control
    for name, options in sorted(REFERENCE_WALKS.items()):
        walk = sampled(run_walk(robot, gait, options).trajectory)
        floor: dict[str, float] = {}
        for seed in range(args.seeds):
            rng = np.random.default_rng(seed)

            def perturbed(self, q_s, v_s, rng=rng):
                output = control(self, q_s, v_s)
                output.u[:] *= 1.0 + args.noise * rng.standard_normal(4)
                return output

            VlipErgController.control = perturbed
            try:
                noisy = sampled(run_walk(robot, gait, options).trajectory)
            finally:
                VlipErgController.control = control
            for key, value in walk.items():
                if value.dtype.kind == "f" and value.shape == noisy[key].shape:
                    difference = float(np.nanmax(np.abs(noisy[key] - value), initial=0.0))
                    floor[key] = max(floor.get(key, 0.0), difference)
        with np.load(TESTS / "data" / f"{name}.npz") as reference:
            print(f"{name}: max |difference| per array")
            print(f"  {'array':<22}{f'round-off ({args.noise:g})':>24}{'from the reference':>22}")
            for key in sorted(floor):
                off = float(np.nanmax(np.abs(walk[key] - reference[key]), initial=0.0))
                print(f"  {key:<22}{floor[key]:>24.2e}{off:>22.2e}")
        print()


if __name__ == "__main__":
    main()
