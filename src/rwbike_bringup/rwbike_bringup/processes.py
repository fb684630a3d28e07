"""The one process starter: installed executables in sessions of their own, stopped by pid.

Every place that starts the workspace's processes goes through :class:`ProcessGroup`: the
loop (:mod:`rwbike_bringup.loop`), the study's runs (:mod:`rwbike_bringup.study.runner`),
the bench (:mod:`rwbike_bringup.bench`), the ROS recoverability loop
(:mod:`rwbike_bringup.recover_ros`) and the tests (``tests/conftest.py``'s ``processes``
fixture). A process is an installed executable (``lib/<package>/<executable>``, exactly
what ``ros2 run`` starts; :data:`rwbike_bringup.nodes.NODES` names them) with
``--ros-args`` (:func:`ros_arguments`, the one builder of them), or any command line.

Each process gets a session of its own (a Ctrl-C in the terminal reaches only the program
that started it, which then stops its processes in order: a recorder must close its bag),
its output in ``<log_dir>/<name>.log``, and is stopped by pid: SIGINT, then, if it has not
ended after a timeout, SIGABRT (Python's faulthandler, on in every process, writes each
thread's stack to the log: where it hung; before that, with ``gdb`` on the machine, the
native stacks go to the log too) and SIGKILL to its process group. :meth:`ProcessGroup.stop_all`
stops them one at a time.
:meth:`ProcessGroup.pause` and :meth:`ProcessGroup.resume` freeze and continue one
(SIGSTOP/SIGCONT): the staged start of a lockstep run holds the plant that way
(``docs/architecture.md``, Starting the processes).
"""

from __future__ import annotations

import math
import os
import shlex
import shutil
import signal
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from ament_index_python.packages import get_package_prefix, get_package_share_directory

from rwbike_bringup.nodes import NodeSpec

#: How long a process gets to end after SIGINT before SIGKILL (s).
STOP_TIMEOUT_S = 10.0
#: How long a SIGKILLed process may take to be reaped (s).
KILL_WAIT_S = 5.0
#: How long a process that did not end gets to write its stacks after SIGABRT (s).
ABORT_WAIT_S = 2.0
#: How long gdb may take to write the native stacks of a process that did not end (s).
GDB_WAIT_S = 30.0
#: Environment of every process: unbuffered Python output, rcutils logs without colours,
#: faulthandler on (a crash, or the SIGABRT of a process that would not stop, leaves the
#: stack of every thread in the log).
BASE_ENV = {'PYTHONUNBUFFERED': '1', 'RCUTILS_COLORIZED_OUTPUT': '0',
            'PYTHONFAULTHANDLER': '1'}


def isolate_dds(default_domain_id: int | None = None) -> str | None:
    """Keep this process's and its children's DDS on this host: ``ROS_AUTOMATIC_DISCOVERY_RANGE``
    is LOCALHOST unless set, and ``ROS_DOMAIN_ID`` is ``default_domain_id`` unless set
    (unchanged when None). Call it before a probe is made (its context takes the domain
    then); the domain id in use, None for ROS's default.
    """
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if default_domain_id is not None:
        os.environ.setdefault('ROS_DOMAIN_ID', str(default_domain_id))
    return os.environ.get('ROS_DOMAIN_ID')


def config_dir() -> Path:
    """``share/rwbike_bringup/config`` of the installed package (the default params files)."""
    return Path(get_package_share_directory('rwbike_bringup')) / 'config'


def executable(package: str, name: str) -> Path:
    """The installed executable ``lib/<package>/<name>``, found like ``ros2 run`` does.

    Raises
    ------
    FileNotFoundError
        If it is not installed (the workspace is not built).
    """
    path = Path(get_package_prefix(package)) / 'lib' / package / name
    if not path.exists():
        raise FileNotFoundError(f'{path} is not installed (build the workspace: make setup)')
    return path


def param_text(value) -> str:
    """A parameter value as ``-p name:=<text>`` needs it (YAML: doubles keep their point).

    Raises
    ------
    ValueError
        For a non-finite float (rcl has no spelling of it that means a double).
    """
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f'parameter value {value!r} is not finite')
        return repr(value)
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(param_text(v) for v in value) + ']'
    return str(value)


def ros_arguments(params_file: str | os.PathLike | None = None,
                  params: Mapping[str, object] | None = None, *,
                  namespace: str | None = None, remaps: Mapping[str, str] | None = None,
                  node_name: str | None = None, log_level: str | None = None) -> list[str]:
    """``--ros-args`` for a params file, ``-p`` overrides (later wins), namespace, remaps,
    a node name and a log level, in that order; ``[]`` when there is nothing to say.

    Parameters
    ----------
    params_file : path, optional
        ``--params-file``.
    params : mapping, optional
        ``{name: value}``, each as ``-p name:=value`` (:func:`param_text`).
    namespace : str, optional
        ``-r __ns:=<namespace>``.
    remaps : mapping, optional
        ``{from: to}``, each as ``-r from:=to``.
    node_name : str, optional
        ``-r __node:=<node_name>``.
    log_level : str, optional
        ``--log-level <log_level>`` (e.g. ``debug`` or ``rcl:=debug``).
    """
    args = []
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for name, value in (params or {}).items():
        args += ['-p', f'{name}:={param_text(value)}']
    if namespace:
        args += ['-r', f'__ns:={namespace}']
    for src, dst in (remaps or {}).items():
        args += ['-r', f'{src}:={dst}']
    if node_name is not None:
        args += ['-r', f'__node:={node_name}']
    if log_level is not None:
        args += ['--log-level', log_level]
    return ['--ros-args', *args] if args else []


def node_command(spec: NodeSpec, *args: str, params: Mapping | None = None,
                 default_params: bool = True, configs: str | os.PathLike | None = None,
                 **ros_options) -> list[str]:
    """The command line of an executable of the table: its file, ``args``, ``--ros-args``.

    Parameters
    ----------
    spec : NodeSpec
        From :data:`rwbike_bringup.nodes.NODES`.
    *args : str
        Its own arguments (before ``--ros-args``).
    params : mapping, optional
        ``-p`` overrides (after the params file: they win).
    default_params : bool
        Start from its default params file (when it has one).
    configs : path, optional
        Directory of the params files; the installed ``share/rwbike_bringup/config``.
    **ros_options
        ``namespace``, ``remaps``, ``node_name``, ``log_level`` of :func:`ros_arguments`.
    """
    params_file = None
    if default_params and spec.params_file is not None:
        params_file = Path(config_dir() if configs is None else configs) / spec.params_file
    return [str(executable(spec.package, spec.executable)), *args,
            *ros_arguments(params_file, params, **ros_options)]


def shell_line(argv: Sequence[str]) -> str:
    """A command line as one shell line."""
    return shlex.join(argv)


Which = str | subprocess.Popen


class ProcessGroup:
    """Processes started together, each with its log, stopped by pid.

    Parameters
    ----------
    log_dir : path, optional
        Each process writes to ``<log_dir>/<name>.log``; without it, to this process's
        stdout and stderr.
    env : mapping, optional
        Environment of the processes on top of this one's and :data:`BASE_ENV` (e.g.
        ``ROS_DOMAIN_ID``).
    echo_commands : bool
        Write each command line (``$ ...``) as the first line of its log.

    Attributes
    ----------
    processes : dict
        ``{name: subprocess.Popen}`` in start order.
    commands : dict
        ``{name: argv}`` of the started processes.
    logs : dict
        ``{name: Path}`` of their logs (with a log directory).
    """

    def __init__(self, log_dir: str | os.PathLike | None = None,
                 env: Mapping[str, str] | None = None, echo_commands: bool = False):
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.env = {**os.environ, **BASE_ENV, **(env or {})}
        self.echo_commands = echo_commands
        self.processes: dict[str, subprocess.Popen] = {}
        self.commands: dict[str, list[str]] = {}
        self.logs: dict[str, Path] = {}
        self.paused: set[str] = set()

    # --- starting ------------------------------------------------------------------------

    def start(self, package: str, executable_name: str, *args: str,
              params: Mapping | None = None, params_file: str | os.PathLike | None = None,
              remaps: Mapping | None = None, node_name: str | None = None,
              namespace: str | None = None, log_level: str | None = None,
              name: str | None = None, env: Mapping | None = None) -> subprocess.Popen:
        """Start the installed ``<package>/<executable_name>`` with ``args`` and
        ``--ros-args`` (:func:`ros_arguments`); its Popen.

        ``name`` (default: ``node_name`` or the executable's name, with ``-2``, ``-3`` ...
        when taken) names its log and its entry in :attr:`processes`; ``env`` adds to the
        group's environment.
        """
        argv = [str(executable(package, executable_name)), *args,
                *ros_arguments(params_file, params, namespace=namespace, remaps=remaps,
                               node_name=node_name, log_level=log_level)]
        return self.start_command(name or node_name or executable_name, argv, env=env,
                                  unique=name is None)

    def start_command(self, name: str, argv: Sequence[str], env: Mapping | None = None,
                      unique: bool = False) -> subprocess.Popen:
        """Start any command line as process ``name``; its Popen.

        Raises
        ------
        ValueError
            If ``name`` is taken (and not ``unique``: then ``-2``, ``-3`` ... is added).
        """
        if name in self.processes:
            if not unique:
                raise ValueError(f'a process {name!r} was started already in this group')
            name = next(f'{name}-{i}' for i in range(2, len(self.processes) + 3)
                        if f'{name}-{i}' not in self.processes)
        argv = [str(a) for a in argv]
        full_env = {**self.env, **(env or {})}
        options = dict(stdin=subprocess.DEVNULL, env=full_env, start_new_session=True)
        if self.log_dir is None:
            proc = subprocess.Popen(argv, **options)
        else:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            self.logs[name] = self.log_dir / f'{name}.log'
            header = ('$ ' + shell_line(argv) + '\n') if self.echo_commands else ''
            self.logs[name].write_text(header)
            # Appending: what this starter adds to the log later (native stacks) stays.
            with open(self.logs[name], 'ab') as out:
                proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, **options)
        self.processes[name] = proc
        self.commands[name] = argv
        return proc

    # --- watching --------------------------------------------------------------------------

    def name_of(self, which: Which) -> str:
        """The name of a process of this group (given by name or by its Popen)."""
        if isinstance(which, str):
            if which not in self.processes:
                raise ValueError(f'no process {which!r} in this group; it has '
                                 f'{list(self.processes)}')
            return which
        for name, proc in self.processes.items():
            if proc is which:
                return name
        raise ValueError(f'process {getattr(which, "pid", which)} is not of this group')

    def __getitem__(self, name: str) -> subprocess.Popen:
        return self.processes[self.name_of(name)]

    def __contains__(self, name: str) -> bool:
        return name in self.processes

    def pids(self) -> dict[str, int]:
        """``{name: pid}`` of the started processes."""
        return {name: proc.pid for name, proc in self.processes.items()}

    def running(self) -> dict[str, bool]:
        """Which started processes are still running."""
        return {name: proc.poll() is None for name, proc in self.processes.items()}

    def ended(self, ignore: Iterable[str] = ()) -> dict[str, int]:
        """``{name: exit code}`` of the processes that have ended (but those in ``ignore``)."""
        ignore = set(ignore)
        return {name: proc.returncode for name, proc in self.processes.items()
                if name not in ignore and proc.poll() is not None}

    def wait(self, which: Which, timeout_s: float | None = None) -> int:
        """Wait for a process to end; its exit code (``subprocess.TimeoutExpired`` after
        ``timeout_s``)."""
        return self[self.name_of(which)].wait(timeout=timeout_s)

    def log_text(self, which: Which) -> str:
        """What a process printed so far ('' without a log directory)."""
        path = self.logs.get(self.name_of(which))
        return path.read_text(errors='replace') if path is not None and path.exists() else ''

    def log_tails(self, chars: int | None = 4000, lines: int | None = None) -> str:
        """The end of every log (the last ``chars`` characters or ``lines`` lines), each
        under a line with its name, pid and exit code: for error messages."""
        parts = []
        for name, proc in self.processes.items():
            text = self.log_text(name).rstrip()
            if lines is not None:
                text = '\n'.join(text.splitlines()[-lines:])
            elif chars is not None:
                text = text[-chars:]
            parts.append(f'--- {name} (pid {proc.pid}, exit code {proc.poll()}) ---\n'
                         + (text or '(no output)'))
        return '\n'.join(parts)

    # --- pausing and stopping ------------------------------------------------------------------

    def pause(self, which: Which) -> None:
        """Freeze a process (SIGSTOP by pid): nothing it would publish is lost meanwhile."""
        name = self.name_of(which)
        os.kill(self.processes[name].pid, signal.SIGSTOP)
        self.paused.add(name)

    def resume(self, which: Which) -> None:
        """Let a paused process go on (SIGCONT by pid)."""
        name = self.name_of(which)
        os.kill(self.processes[name].pid, signal.SIGCONT)
        self.paused.discard(name)

    def _signal(self, name: str, sig: int) -> None:
        proc = self.processes[name]
        if proc.poll() is not None:
            return
        try:
            os.kill(proc.pid, sig)
            if name in self.paused:   # a stopped process handles the signal once continued
                os.kill(proc.pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
        self.paused.discard(name)

    def _reap(self, name: str, timeout_s: float) -> None:
        """Wait ``timeout_s`` for a process to end; SIGABRT it, then SIGKILL its group."""
        proc = self.processes[name]
        try:
            proc.wait(timeout=max(0.05, timeout_s))
        except subprocess.TimeoutExpired:
            _abort(proc, self.logs.get(name))
            _kill_group(proc)
            try:
                proc.wait(timeout=KILL_WAIT_S)
            except subprocess.TimeoutExpired:
                pass

    def stop(self, which: Which, sig: int = signal.SIGINT,
             timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """Send ``sig`` to a process (by pid), wait, SIGKILL if it does not end; its exit
        code (None if even SIGKILL did not end it)."""
        name = self.name_of(which)
        self._signal(name, sig)
        self._reap(name, timeout_s)
        return self.processes[name].returncode

    def stop_all(self, last: Iterable[str] = (), timeout_s: float = STOP_TIMEOUT_S
                 ) -> dict[str, int | None]:
        """Stop every process, one at a time, the last started first and those named in
        ``last`` (e.g. a recorder) at the end; ``{name: exit code}``.

        Each gets SIGINT by pid and ``timeout_s`` to end (then SIGABRT and SIGKILL, as
        :meth:`stop`) before the next one is signalled: when several nodes destroy their DDS
        participants at the same moment, Fast DDS 2.14 can deadlock one of them
        (``docs/nodes.md``, Stopping a node). Then whatever a process left behind in its own
        process group is killed too.
        """
        last = [n for n in last if n in self.processes]
        first = [n for n in reversed(self.processes) if n not in last]
        for name in first + last:
            self._signal(name, signal.SIGINT)
            self._reap(name, timeout_s)
        for proc in self.processes.values():   # children a process left behind
            _kill_group(proc)
        return {name: proc.returncode for name, proc in self.processes.items()}

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()


def _abort(proc: subprocess.Popen, log: Path | None = None) -> None:
    """SIGABRT a process that would not stop and give it a moment to print its stacks.

    With a log and ``gdb`` on this machine, the native stack of each of its threads goes to
    the log first (where in the middleware it hangs, below Python's frames).
    """
    gdb = shutil.which('gdb')
    if log is not None and gdb is not None and proc.poll() is None:
        try:
            stacks = subprocess.run([gdb, '-p', str(proc.pid), '-batch', '-nx',
                                     '-ex', 'thread apply all bt'], capture_output=True,
                                    text=True, timeout=GDB_WAIT_S, stdin=subprocess.DEVNULL)
            with open(log, 'a') as out:
                out.write(f'\n--- native stacks of pid {proc.pid} (gdb) ---\n{stacks.stdout}'
                          f'{stacks.stderr}--- end of native stacks ---\n')
        except (OSError, subprocess.SubprocessError):
            pass
    try:
        os.kill(proc.pid, signal.SIGABRT)
        proc.wait(timeout=ABORT_WAIT_S)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        pass


def _kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL the process group a process of ours leads (its own session)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
