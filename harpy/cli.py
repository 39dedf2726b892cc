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
