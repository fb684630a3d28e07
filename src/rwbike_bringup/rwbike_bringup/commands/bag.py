"""``rwbike bag``: bag utilities. ``rwbike bag info BAG`` validates a bag and describes it.

``rwbike bag recover BAG`` rebuilds a bag whose recording was killed before it was closed
(:func:`rwbike_msgs_py.bag_recover.recover_bag`): the damaged file is kept as
``<name>.mcap.damaged``, or the recovered bag goes to ``--output DIR``.

The bags themselves: docs/nodes.md and docs/reproduction.md.
"""

from __future__ import annotations

from rwbike_bringup import arguments
from rwbike_bringup.output import format_table, print_json
from rwbike_msgs_py import bag, bag_recover


def register(subparsers) -> None:
    """Add ``rwbike bag`` and its actions to the ``rwbike`` command."""
    parser = subparsers.add_parser('bag', help='bag utilities (info, recover)',
                                   description='Utilities for rwbike\'s MCAP bags.')
    actions = parser.add_subparsers(dest='action', metavar='ACTION')
    actions.required = True
    info = actions.add_parser(
        'info', help='validate a bag and list its topics',
        description='Check a bag (metadata.yaml, MCAP summary, counts, message definitions) '
                    'and print its topics, types, message counts, QoS and time span.')
    info.add_argument('bag', metavar='BAG', help='bag directory (or .mcap file)')
    arguments.add_json(info)
    info.set_defaults(func=run_info)
    recover = actions.add_parser(
        'recover', help='rebuild a bag whose recording was killed before it closed',
        description='Rebuild the MCAP summary and indexes and metadata.yaml of a bag whose '
                    'recorder was killed (no footer, maybe a cut-off last chunk), so that '
                    'rosbags, ros2 bag and the mcap tools read it again, and report what '
                    'was kept and lost. The damaged file is kept as <name>.mcap.damaged '
                    '(or the original is left untouched with --output). An intact bag is '
                    'left as it is.')
    recover.add_argument('bag', metavar='BAG',
                         help='bag directory, one of its .mcap files, or a lone .mcap file')
    recover.add_argument('-o', '--output', metavar='DIR', default=None,
                         help='write the recovered bag to this new directory instead of in '
                              'place')
    arguments.add_json(recover)
    recover.set_defaults(func=run_recover)


def run_info(args) -> int:
    """``rwbike bag info``: a BagError (invalid bag) becomes exit 2 through the CLI."""
    info = bag.bag_info(args.bag)
    if args.json:
        print_json(info.as_dict())
        return 0
    print(f'bag:       {info.path}')
    print(f'files:     {", ".join(str(f) for f in info.files)}')
    print(f'messages:  {info.message_count}')
    print(f'duration:  {info.duration_s:.3f} s (log time {info.start_time_ns} .. '
          f'{info.end_time_ns} ns)')
    rows = []
    for t in info.topics.values():
        qos = ', '.join(f'{q.reliability.name.lower()}/{q.durability.name.lower()}'
                        for q in t.offered_qos_profiles) or '-'
        rows.append([t.name, t.msgtype, str(t.message_count), qos])
    print(format_table(['topic', 'type', 'messages', 'offered QoS'], rows))
    return 0


def run_recover(args) -> int:
    """``rwbike bag recover``: a file that is not MCAP (BagRecoveryError) becomes exit 2."""
    report = bag_recover.recover_bag(args.bag, args.output)
    if args.json:
        print_json(report.as_dict())
        return 0
    if not report.changed:
        print(f'{report.output}: intact, nothing to recover ({report.message_count} '
              f'messages)')
        return 0
    print(f'recovered {report.source} -> {report.output}: {report.message_count} messages '
          f'kept')
    rows = [[topic, str(n)] for topic, n in report.messages_per_topic.items()]
    if rows:
        print(format_table(['topic', 'messages kept'], rows))
    for f in report.files:
        if f.rewritten:
            kept = f' (damaged original kept as {f.damaged})' if f.damaged else ''
            print(f'{f.path}: rewritten from {f.chunks_kept} complete chunks{kept}')
        else:
            print(f'{f.path}: intact, kept as it was')
        for part in f.lost:
            print(f'  lost: {part.detail}')
        if f.orphan_messages:
            print(f'  lost: {f.orphan_messages} messages whose channel record was lost')
        if not f.lost and not f.complete_before:
            print('  nothing cut off: the file ends after a complete record (messages the '
                  'recorder still held in memory were never written)')
    if report.metadata is not None:
        backup = (f' (the old one kept as {report.metadata_backup})'
                  if report.metadata_backup else '')
        print(f'{report.metadata}: written{backup}')
    return 0
