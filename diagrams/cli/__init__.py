"""The one console command, ``microcmm``.

Each subcommand lives in its own module exposing ``register(subparsers)``; that
function adds an argparse sub-parser and sets ``func`` (called with the parsed
namespace, returns an exit code). Modules are imported lazily so that
``microcmm --help`` stays fast and a broken optional part does not break the rest.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from diagrams.cli.common import UserError

# One module per subcommand, in the order ``microcmm --help`` lists them.
SUBCOMMAND_MODULES = [
    "diagrams.cli.preset",
    "diagrams.cli.kinematics",
    "diagrams.cli.workspace",
    "diagrams.cli.calibrate",
    "diagrams.cli.uncertainty",
    "diagrams.cli.simulate",
    "diagrams.cli.emulate",
    "diagrams.cli.hw",
    "diagrams.cli.measure",
    "diagrams.cli.campaign",
    "diagrams.cli.run",
    "diagrams.cli.acceptance",
    "diagrams.cli.serve",
    "diagrams.cli.panel",
    "diagrams.cli.reproduce",
    "diagrams.cli.bench",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="microcmm",
        description="Tetrahedral micro-CMM: presets, kinematics, workspace, "
        "uncertainty, simulation, hardware and benchmarks.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # not written yet
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"microcmm {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as exc:
        # Config and input validation errors name the field and the value.
        print(f"microcmm {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
