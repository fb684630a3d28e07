"""``rwbike demo``: the paper's study, reproduced (``make demo``).

For now the same as ``rwbike paper`` (the offline reproduction of Tables 2 and 3); it is
to become the full ROS 2 loop, so this module only delegates.
"""

from __future__ import annotations

from rwbike_bringup.commands import paper


def run(args) -> int:
    """Run the reproduction and print it like ``rwbike paper``."""
    return paper.run(args)


def register(subparsers) -> None:
    """Add ``rwbike demo`` to the ``rwbike`` command."""
    parser = subparsers.add_parser(
        'demo', help='the paper\'s study, reproduced (for now: rwbike paper)',
        description='Reproduce the paper\'s Tables 2 and 3 (for now the offline '
                    'reproduction of "rwbike paper").')
    paper.add_arguments(parser)
    parser.set_defaults(func=run)
