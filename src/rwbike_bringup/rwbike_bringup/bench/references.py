"""The bench's plain 100 Hz reference loops, each a process of its own beside the ROS runs.

The realtime jitter of the controller (:mod:`rwbike_bringup.bench.ros`) is read against
two plain loops measured over the same wall-clock window: ``time.sleep`` to the next slot
of a fixed grid, and an rclpy timer (``create_timer``) on a single-threaded executor. Each
records ``time.time_ns()`` at every wake-up until SIGINT or SIGTERM and then writes its
stamps as JSON::

    python -m rwbike_bringup.bench.references {sleep,timer} --out FILE [--period-s S]

:class:`References` starts them with the one process starter
(:class:`rwbike_bringup.processes.ProcessGroup`) and reads their stamps.

How the jitter is read against them: docs/benchmarks.md (ros: realtime period jitter).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from rclpy.node import Node

from rwbike_bringup.bench.framework import BenchError, ensure_isolation
from rwbike_bringup.processes import ProcessGroup
from rwbike_msgs_py import entry

#: Kinds of plain reference loops.
REFERENCE_KINDS = ('sleep', 'timer')
#: How long a loop may take to write its stamps after SIGINT (s).
STOP_TIMEOUT_S = 20.0


class References:
    """The plain loops, one process each, while runs go on (:meth:`stop` ends them).

    Parameters
    ----------
    folder : Path
        Where their logs and their stamps go.
    period_s : float
        Their period (s).
    kinds : sequence of str
        Of :data:`REFERENCE_KINDS`.
    """

    def __init__(self, folder: str | os.PathLike, period_s: float,
                 kinds: Sequence[str] = REFERENCE_KINDS):
        self.folder = Path(folder)
        self.group = ProcessGroup(self.folder)
        self.outputs = {kind: self.folder / f'reference-{kind}.json' for kind in kinds}
        for kind, out in self.outputs.items():
            self.group.start_command(
                f'reference-{kind}',
                [sys.executable, '-m', 'rwbike_bringup.bench.references', kind,
                 '--period-s', repr(float(period_s)), '--out', str(out)])

    def stop(self) -> dict[str, list[int]]:
        """Stop every loop (SIGINT by pid) and read its stamps; ``{kind: stamps_ns}``.

        Raises
        ------
        BenchError
            If a loop wrote no stamps (with the end of its log).
        """
        self.group.stop_all(timeout_s=STOP_TIMEOUT_S)
        stamps, errors = {}, []
        for kind, out in self.outputs.items():
            try:
                stamps[kind] = [int(s) for s in json.loads(out.read_text())['stamps_ns']]
            except (OSError, ValueError, KeyError, TypeError):
                log = self.group.log_text(f'reference-{kind}').strip()[-800:]
                code = self.group[f'reference-{kind}'].returncode
                errors.append(f'{kind} (status {code}): {log}')
        if errors:
            raise BenchError('a reference loop gave no stamps: ' + '; '.join(errors))
        return stamps


def sleep_loop(period_s: float, stop: list) -> list[int]:
    """``time.sleep`` to the next slot of a fixed grid (monotonic) until ``stop`` holds
    anything; the wake-up stamps.

    Slots already past are skipped, as an rcl timer does, so that a stall of the process
    shows as one long interval in both references.
    """
    stamps = []
    deadline = time.monotonic()
    while not stop:
        deadline += period_s
        now = time.monotonic()
        if deadline < now:
            deadline += math.ceil((now - deadline) / period_s) * period_s
        time.sleep(deadline - now)
        stamps.append(time.time_ns())
    return stamps


def timer_loop(period_s: float) -> list[int]:
    """An rclpy timer at ``period_s`` on a single-threaded executor until a stop signal;
    the callback stamps."""
    stamps: list[int] = []

    def make_node() -> Node:
        node = Node('bench_reference_timer')
        node.create_timer(period_s, lambda: stamps.append(time.time_ns()))
        return node

    entry.run_node(make_node)
    return stamps


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rwbike_bringup.bench.references {sleep,timer} --out FILE``: a plain loop.

    Runs until SIGINT or SIGTERM, then writes ``{"kind", "period_s", "stamps_ns"}`` (JSON)
    to FILE with ``time.time_ns()`` at every wake-up.
    """
    parser = argparse.ArgumentParser(prog='python -m rwbike_bringup.bench.references')
    parser.add_argument('kind', choices=REFERENCE_KINDS)
    parser.add_argument('--period-s', type=float, default=0.01)
    parser.add_argument('--out', required=True, metavar='FILE', help='where the stamps go')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.period_s) and 0 < args.period_s <= 1.0):
        parser.error(f'--period-s must be in (0, 1] s, got {args.period_s!r}')
    if args.kind == 'sleep':
        stop: list = []

        def on_signal(signum, frame):
            stop.append(signum)
        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        stamps = sleep_loop(args.period_s, stop)
    else:
        ensure_isolation()
        stamps = timer_loop(args.period_s)
    Path(args.out).write_text(json.dumps({'kind': args.kind, 'period_s': args.period_s,
                                          'stamps_ns': stamps}) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
