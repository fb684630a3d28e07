"""Start the closed loop (plant, IMU filter, controller) as processes, without ``ros2``.

This is what the launch file does, in plain Python: each node is its installed executable
(``install/<pkg>/lib/<pkg>/<exe>``, exactly what ``ros2 run`` starts) with the default
params file of ``share/rwbike_bringup/config/`` and the run's choices on top::

    plant:      rwbike_plant/sim --ros-args --params-file config/plant.yaml \\
                    -p mode:=lockstep -p initial_tilt_deg:=2.0 -p duration_s:=4.0 ...
    imu_filter: rwbike_imu/complementary_filter --ros-args \\
                    --params-file config/imu_filter.yaml -p use_sim_time:=true
    controller: rwbike_control/controller --ros-args --params-file config/controller.yaml \\
                    -p use_sim_time:=true -p sensing:=imu -p strategy:=lqr

(the filter only for ``sensing='imu'``; ``use_sim_time`` is true in lockstep). The nodes
are those of :data:`rwbike_bringup.nodes.LOOP`; the processes are started and stopped by
:class:`rwbike_bringup.processes.ProcessGroup`. From a shell,
``python -m rwbike_bringup.loop --print ...`` prints those command lines and
``python -m rwbike_bringup.loop --mode lockstep --duration 4`` runs them until the plant
finishes (or Ctrl-C). Programs use :func:`start_loop`, which returns a :class:`Loop` that
stops its processes by pid; ``docs/nodes.md`` (Starting the loop) has the whole story.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path

from rwbike_bringup.nodes import LOOP
from rwbike_bringup.processes import ProcessGroup, node_command, shell_line
from rwbike_control.sensing import SENSING_MODES as SENSING
from rwbike_control.strategies import STRATEGIES
from rwbike_plant.sim_params import MODES

#: The loop's choices (this module's and the launch file's arguments): the plant's mode,
#: the controller's sensing and initial strategy; the first of each is the default.
LOOP_CHOICES = {'mode': MODES, 'sensing': SENSING, 'strategy': STRATEGIES}


def loop_commands(mode: str, sensing: str = 'imu', strategy: str = 'lqr',
                  initial_tilt_deg: float = 2.0, duration_s: float = 0.0, *,
                  namespace: str | None = None, plant_params: Mapping | None = None,
                  filter_params: Mapping | None = None,
                  controller_params: Mapping | None = None,
                  configs: Path | None = None) -> dict[str, list[str]]:
    """The command line of each process of the loop.

    Parameters
    ----------
    mode : {'realtime', 'lockstep'}
        The plant's mode; lockstep runs the filter and the controller on sim time.
    sensing : {'imu', 'ideal'}
        The controller's sensing; the filter is started only for ``'imu'``.
    strategy : {'lqr', 'lmpc', 'nmpc'}
        The controller's initial strategy.
    initial_tilt_deg : float
        The plant's initial tilt (°).
    duration_s : float
        Simulated time after which the plant ends the run (s); 0 = until stopped.
    namespace : str, optional
        A namespace for every node (``/bike1``); topics follow it (except ``/clock`` and
        ``/diagnostics``).
    plant_params, filter_params, controller_params : mapping, optional
        Further ``-p`` overrides per node (they win over everything above).
    configs : Path, optional
        Directory of the params files; the installed ``share/rwbike_bringup/config``.

    Returns
    -------
    dict
        ``{'controller': argv, ['imu_filter': argv,] 'plant': argv}``.

    Raises
    ------
    ValueError
        For an unknown mode, sensing or strategy, or a non-finite number.
    """
    for value, allowed, what in ((mode, MODES, 'mode'), (sensing, SENSING, 'sensing'),
                                 (strategy, STRATEGIES, 'strategy')):
        if value not in allowed:
            raise ValueError(f'unknown {what} {value!r}; allowed: {list(allowed)}')
    for value, what in ((initial_tilt_deg, 'initial_tilt_deg'), (duration_s, 'duration_s')):
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f'{what} must be a finite number, got {value!r}')
    sim_time = mode == 'lockstep'
    overrides = {
        'plant': {'mode': mode, 'initial_tilt_deg': float(initial_tilt_deg),
                  'duration_s': float(duration_s),
                  'wait_for': 'ideal' if sensing == 'ideal' else 'imu',
                  **(plant_params or {})},
        'imu_filter': {'use_sim_time': sim_time, **(filter_params or {})},
        'controller': {'use_sim_time': sim_time, 'sensing': sensing, 'strategy': strategy,
                       **(controller_params or {})},
    }
    return {spec.key: node_command(spec, params=overrides[spec.key], configs=configs,
                                   namespace=namespace)
            for spec in LOOP if spec.key != 'imu_filter' or sensing == 'imu'}


def shell_commands(commands: Mapping[str, list[str]]) -> str:
    """The commands as shell lines, each started in the background (``&``)."""
    return '\n'.join(shell_line(argv) + ' &' for argv in commands.values())


class Loop:
    """The processes of one loop: prepared from its command lines, started, stopped by pid.

    Parameters
    ----------
    commands : mapping
        ``{node name: argv}`` (:func:`loop_commands`).
    log_dir : path, optional
        Write each process's output to ``<log_dir>/<node>.log``; otherwise it goes to this
        process's stdout/stderr.
    env : mapping, optional
        Extra environment variables for the processes (e.g. ``ROS_DOMAIN_ID``).

    Attributes
    ----------
    group : rwbike_bringup.processes.ProcessGroup
        The started processes (``group.processes``: ``{node name: subprocess.Popen}``).
    """

    def __init__(self, commands: Mapping[str, list[str]],
                 log_dir: str | os.PathLike | None = None, env: Mapping | None = None):
        self.commands = dict(commands)
        self.group = ProcessGroup(log_dir, env)

    @property
    def processes(self) -> dict[str, subprocess.Popen]:
        """``{node name: subprocess.Popen}`` of the started processes."""
        return self.group.processes

    def start(self, *names: str) -> Loop:
        """Start the named processes (default: every one not started yet, in order).

        In lockstep the plant waits for the controller, so any order works for the loop
        itself. An observer that must see a run from its first sample (a test, a recorder)
        starts the plant (and the filter), waits until it is connected to them,
        :meth:`pause` s the plant, starts the controller, waits until it is connected to it
        too, and :meth:`resume` s the plant: DDS discovery between two processes takes from
        milliseconds to about 3 s here, and each pair discovers each other on its own.
        """
        for name in names or [n for n in self.commands if n not in self.processes]:
            if name not in self.commands:
                raise ValueError(f'no process {name!r} in this loop; it has '
                                 f'{list(self.commands)}')
            if name not in self.processes:
                self.group.start_command(name, self.commands[name])
        return self

    def pause(self, name: str) -> None:
        """Freeze process ``name`` (SIGSTOP by pid); nothing it would publish is lost.

        A test or a recorder holds the plant this way while it connects to the controller:
        a frozen plant cannot start the run.
        """
        self.group.pause(name)

    def resume(self, name: str) -> None:
        """Let a paused process go on (SIGCONT by pid)."""
        self.group.resume(name)

    def wait_plant(self, timeout_s: float | None = None) -> int:
        """Wait for the plant to end (``duration_s`` reached); its exit status.

        Raises
        ------
        subprocess.TimeoutExpired
            If it is still running after ``timeout_s``.
        """
        return self.group.wait('plant', timeout_s)

    def running(self) -> dict[str, bool]:
        """Which started processes are still running."""
        return self.group.running()

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        """Stop every process by pid (SIGINT, then SIGKILL after ``timeout_s``); exit codes."""
        return self.group.stop_all(timeout_s=timeout_s)

    def log_text(self, name: str) -> str:
        """What process ``name`` printed so far ('' without a log directory)."""
        return self.group.log_text(name) if name in self.processes else ''

    def log_tails(self, chars: int = 1500) -> str:
        """The end of every process's log, for error messages."""
        return self.group.log_tails(chars)

    def __enter__(self) -> Loop:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def prepare_loop(mode: str, sensing: str = 'imu', strategy: str = 'lqr',
                 initial_tilt_deg: float = 2.0, duration_s: float = 0.0, *,
                 log_dir: str | os.PathLike | None = None, env: Mapping | None = None,
                 **options) -> Loop:
    """A :class:`Loop` with its command lines, nothing started yet.

    ``mode``, ``sensing``, ``strategy``, ``initial_tilt_deg``, ``duration_s`` and the
    keyword ``options`` (``namespace``, ``plant_params``, ``filter_params``,
    ``controller_params``, ``configs``) are those of :func:`loop_commands`; ``log_dir`` and
    ``env`` those of :class:`Loop`.
    """
    commands = loop_commands(mode, sensing, strategy, initial_tilt_deg, duration_s, **options)
    return Loop(commands, log_dir=log_dir, env=env)


def start_loop(mode: str, sensing: str = 'imu', strategy: str = 'lqr',
               initial_tilt_deg: float = 2.0, duration_s: float = 0.0, **options) -> Loop:
    """Start the loop's processes; returns at once (in lockstep the plant waits for the
    controller). Arguments as :func:`prepare_loop`.

    Returns
    -------
    Loop
        Use it as a context manager, or call :meth:`Loop.stop`.
    """
    loop = prepare_loop(mode, sensing, strategy, initial_tilt_deg, duration_s, **options)
    try:
        return loop.start()
    except BaseException:
        loop.stop()
        raise


def main(argv: list[str] | None = None) -> int:
    """``python -m rwbike_bringup.loop``: print or run the loop's command lines."""
    parser = argparse.ArgumentParser(
        prog='python -m rwbike_bringup.loop',
        description='Start the rwbike loop (plant, IMU filter, controller) without ros2.')
    parser.add_argument('--mode', choices=MODES, default='realtime')
    parser.add_argument('--sensing', choices=SENSING, default='imu')
    parser.add_argument('--strategy', choices=STRATEGIES, default='lqr')
    parser.add_argument('--tilt', type=float, default=2.0, dest='initial_tilt_deg',
                        help='initial tilt (deg)')
    parser.add_argument('--duration', type=float, default=0.0, dest='duration_s',
                        help='simulated seconds before the plant stops (0 = until Ctrl-C)')
    parser.add_argument('--namespace', default=None)
    parser.add_argument('--print', action='store_true',
                        help='print the shell commands instead of running them')
    args = parser.parse_args(argv)
    try:
        commands = loop_commands(args.mode, args.sensing, args.strategy,
                                 args.initial_tilt_deg, args.duration_s,
                                 namespace=args.namespace)
    except ValueError as exc:
        print(f'{parser.prog}: error: {exc}', file=sys.stderr)
        return 2
    if args.print:
        print(shell_commands(commands))
        return 0
    loop = Loop(commands)
    try:
        loop.start()
        return loop.wait_plant()
    except KeyboardInterrupt:
        return 0
    finally:
        loop.stop()


if __name__ == '__main__':
    sys.exit(main())
