"""Real-time factor of the full walk (SS HZD + ERG, impact, DS MPC), and the wall time of
``harpy walk`` end to end (5 steps, figures and replay written).

    python benchmarks/walk.py [--repeat 2] [--rounds 3] [--baseline PATH]

Targets (issue 26): real-time factor at least 20 with the QP MPC and the ERG, 5 and 20
steps; ``harpy walk`` at most 2 s with its kernels compiled. The real-time factor is the
simulated time over the wall time of ``run_walk`` (the controllers' set-up included),
walking the paper's gait in every tree (the packaged default before the reserved designs),
so that trees are compared on one walk; ``harpy walk`` walks each tree's default gait, as a
user's would.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time

from compare import names_its_gaits, print_table, run

RTF_ROWS = {"5 steps, QP MPC, ERG": ">= 20", "20 steps, QP MPC, ERG": ">= 20",
            "1 step, CasADi NMPC": ""}
COMMAND_ROW = "harpy walk (5 steps, files)"


def paper_gait():
    """The paper's gait: by name where the tree names its gaits, else its default."""
    from harpy.control.gait import load_gait

    return load_gait("paper") if names_its_gaits() else load_gait()


def measure(args: argparse.Namespace) -> dict[str, list[float]]:
    import scipy.optimize  # noqa: F401  (the trees since e415ba4 import it at their first walk)

    import harpy
    from harpy.sim.walk import WalkOptions, run_walk

    robot, gait = harpy.load(), paper_gait()
    samples: dict[str, list[float]] = {}
    for row, options in zip(RTF_ROWS, (WalkOptions(steps=5), WalkOptions(steps=20),
                                       WalkOptions(steps=1, mpc="nmpc")), strict=True):
        for _ in range(args.repeat if options.mpc == "qp" else 1):
            started = time.perf_counter()
            summary = run_walk(robot, gait, options).summary
            wall = time.perf_counter() - started
            assert not summary["fell"], summary["fall_reason"]
            samples.setdefault(row, []).append(summary["simulated_time_s"] / wall)
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as out:
            started = time.perf_counter()
            # The command as its tree runs it (the console script is the installed tree's).
            subprocess.run([sys.executable, "-m", "harpy.cli", "walk", "--quiet", "--out",
                            f"{out}/walk"], check=True, capture_output=True)
            samples.setdefault(COMMAND_ROW, []).append(time.perf_counter() - started)
    return samples


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=2, help="runs of each row per worker")
    _, samples = run(parser, measure)
    print_table("walk", "RTF", samples, RTF_ROWS, higher_is_better=True)
    print_table("command", "s", samples, {COMMAND_ROW: "<= 2"})


if __name__ == "__main__":
    main()
