"""The ``harpy`` command line.

User mistakes (a bad file, a bad parameter, an unknown name) print one line saying what is
wrong and what to do, and exit with status 2; they never show a traceback.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from harpy.errors import HarpyError


def _load_params(path: str | None):
    from harpy.params import Parameters

    return Parameters.from_toml(path) if path else Parameters()


def _info(args: argparse.Namespace) -> int:
    import harpy
    from harpy.params import describe_parameters

    params = _load_params(args.params)
    print(harpy.load(params=params))
    print()
    print(describe_parameters(params))
    return 0


def _urdf(args: argparse.Namespace) -> int:
    from harpy.dynamics.urdf import urdf_text

    text = urdf_text(_load_params(args.params))
    if args.out:
        Path(args.out).write_text(text)
        print(f"wrote {args.out}")
    else:
        sys.stdout.write(text)
    return 0


def _gait_design(args: argparse.Namespace) -> int:
    import time

    import harpy
    from harpy.control.gait_design import GaitTargets, design_gait
    from harpy.sim.gait_check import check_gait

    robot = harpy.load(params=_load_params(args.params))
    targets = GaitTargets(step_length=args.step_length, speed=args.speed)
    print(f"designing a gait: step {targets.step_length} m at {targets.speed} m/s"
          " (CasADi + IPOPT) ...", flush=True)
    started = time.perf_counter()
    gait = design_gait(robot, targets)
    design = gait.design
    print(f"solved in {time.perf_counter() - started:.1f} s, {design['ipopt_iterations']} IPOPT"
          f" iterations; cost {design['cost']:.4g} (N m)^2 s, cost of transport"
          f" {design['cost_of_transport']:.3f}")
    path = gait.save(args.out)
    print(f"wrote {path}; checking it by simulation ...", flush=True)
    check = check_gait(robot, gait)
    print(check.format())
    return 0 if check.passed else 1


def _gait_check(args: argparse.Namespace) -> int:
    import harpy
    from harpy.control.gait import load_gait
    from harpy.sim.gait_check import check_gait

    params = _load_params(args.params)
    gait = load_gait(args.file, params)
    print(f"checking {args.file or 'the packaged default gait'} by simulation ...", flush=True)
    check = check_gait(harpy.load(params=params), gait, steps=args.steps)
    print(check.format())
    return 0 if check.passed else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="harpy", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)

    info = commands.add_parser("info", help="print the model summary and every parameter")
    info.add_argument("--params", help="TOML file of parameter overrides")
    info.set_defaults(run=_info)

    urdf = commands.add_parser("urdf", help="write the URDF for a parameter set")
    urdf.add_argument("--params", help="TOML file of parameter overrides")
    urdf.add_argument("--out", help="output path (default: standard output)")
    urdf.set_defaults(run=_urdf)

    gait = commands.add_parser("gait", help="offline gait design and checking")
    gait_commands = gait.add_subparsers(dest="gait_command", required=True)
    design = gait_commands.add_parser("design", help="find a periodic gait (CasADi + IPOPT)")
    design.add_argument("--step-length", type=float, default=0.20, help="m (default 0.20)")
    design.add_argument("--speed", type=float, default=0.40, help="m/s (default 0.40)")
    design.add_argument("--out", required=True, help="gait JSON file to write")
    design.add_argument("--params", help="TOML file of parameter overrides")
    design.set_defaults(run=_gait_design)
    check = gait_commands.add_parser(
        "check", help="simulate a gait: margins, Poincare eigenvalues, verdict (exit 1: FAIL)")
    check.add_argument("file", nargs="?", help="gait JSON (default: the packaged gait)")
    check.add_argument("--steps", type=int, default=3, help="steps to simulate (default 3)")
    check.add_argument("--params", help="TOML file of parameter overrides")
    check.set_defaults(run=_gait_check)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except HarpyError as error:
        print(f"harpy {args.command}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
