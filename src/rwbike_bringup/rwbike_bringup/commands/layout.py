"""``rwbike layout``: print or write a shipped viewer layout, moved to a namespace if asked.

The layouts are installed in ``share/rwbike_bringup/layouts`` (:mod:`rwbike_bringup.layouts`,
docs/viewers.md); they name the topics of a graph in the root namespace. For a robot started
with ``--ros-args -r __ns:=/bike1``, ``rwbike layout foxglove --namespace /bike1 -o
bike1.json`` writes a copy that reads ``/bike1/state/true`` and so on.
"""

from __future__ import annotations

import argparse
import os
import sys

from rwbike_bringup import layouts
from rwbike_bringup.errors import CommandError


def run(args) -> int:
    """Print the layout, or write it to ``--output``."""
    text = layouts.read_layout(args.viewer, args.namespace)
    if args.output is None:
        sys.stdout.write(text)
        return 0
    if os.path.isdir(args.output):
        raise CommandError(f'--output {args.output!r} is a directory; give a file name', 2)
    if os.path.exists(args.output) and not args.force:
        raise CommandError(f'--output {args.output!r} exists; pass --force to overwrite it', 2)
    try:
        with open(args.output, 'w', encoding='utf-8') as handle:
            handle.write(text)
    except OSError as exc:
        raise CommandError(f'cannot write --output {args.output!r}: {exc.strerror}') from None
    print(f'{args.viewer} layout written to {args.output}')
    return 0


def _namespace(text: str) -> str:
    try:
        return layouts.check_namespace(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(subparsers) -> None:
    """Add ``rwbike layout`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'layout', help='print or write a viewer layout (Foxglove/Lichtblick, PlotJuggler)',
        description='Print the shipped layout of a viewer (installed in '
                    'share/rwbike_bringup/layouts), or write it to a file; with --namespace, '
                    'for a graph started in that namespace.')
    parser.add_argument('viewer', choices=sorted(layouts.LAYOUT_FILES),
                        help='foxglove (also Lichtblick) or plotjuggler')
    parser.add_argument('--namespace', type=_namespace, default=None, metavar='NS',
                        help='the namespace the nodes run in, e.g. /bike1')
    parser.add_argument('-o', '--output', metavar='FILE', default=None,
                        help='write the layout to FILE instead of printing it')
    parser.add_argument('--force', action='store_true', help='overwrite FILE if it exists')
    parser.set_defaults(func=run)
