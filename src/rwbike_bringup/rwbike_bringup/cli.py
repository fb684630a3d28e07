"""The ``rwbike`` command: model, design, simulate, paper, demo, analyze, compare, bag,
layout, recoverable, sweep.

Each subcommand lives in its own module of :mod:`rwbike_bringup.commands` with a
``register(subparsers)`` function that adds its parser and sets ``func``; ``func(args)``
returns the exit code. A command module parses its arguments, calls the library
(``rwbike_bringup`` and the other packages) and prints; it holds no computation of its
own. A ``ValueError`` (bad input) becomes a one-line message and exit 2.

The commands and what they compute: README.md; the modules: docs/architecture.md.
"""

from __future__ import annotations

import argparse
import sys

from rwbike_bringup.commands import (
    analyze,
    bag,
    compare,
    demo,
    design,
    layout,
    model,
    paper,
    recoverable,
    simulate,
    sweep,
)
from rwbike_bringup.errors import CommandError

#: Subcommand modules, in the order ``rwbike --help`` lists them.
SUBCOMMANDS = (model, design, simulate, paper, demo, analyze, compare, bag, layout,
               recoverable, sweep)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog='rwbike',
        description='Reaction-wheel bicycle robot: model, controller design, simulation, '
                    'the paper\'s reproduction, and analysis of recorded bags.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    sub.required = True
    for module in SUBCOMMANDS:
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rwbike`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(f'rwbike {args.command}: error: {exc}', file=sys.stderr)
        return exc.code
    except ValueError as exc:
        print(f'rwbike {args.command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'rwbike {args.command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
