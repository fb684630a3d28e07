"""Helpers for tests that run real rclpy nodes in separate processes.

- :class:`ProcessGroup` starts the installed executables (``install/<pkg>/lib/<pkg>/<exe>``,
  exactly what ``ros2 run`` starts) with ``--ros-args``, logs their output to files and
  stops them by pid (SIGINT, then SIGKILL).
- :class:`TestNode` is a node in the test process with a private executor and helpers to
  spin until a condition holds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

WORKSPACE = Path(__file__).resolve().parents[1]


def executable(package: str, name: str) -> Path:
    """Path of an installed executable, looked up like ``ros2 run`` does (ament index)."""
    from ament_index_python.packages import get_package_prefix
    path = Path(get_package_prefix(package)) / 'lib' / package / name
    if not path.exists():
        raise FileNotFoundError(f'{path} is not installed; run make setup')
    return path


def ros_args(params: dict | None = None, remaps: dict | None = None,
             params_file: str | os.PathLike | None = None, name: str | None = None,
             log_level: str | None = None) -> list[str]:
    """``--ros-args`` for parameters, remaps, a params file, a node name."""
    args = ['--ros-args']
    if params_file is not None:
        args += ['--params-file', str(params_file)]
    for key, value in (params or {}).items():
        if isinstance(value, bool):
            value = 'true' if value else 'false'
        elif isinstance(value, (list, tuple)):
            value = '[' + ','.join(str(v) for v in value) + ']'
        args += ['-p', f'{key}:={value}']
    for src, dst in (remaps or {}).items():
        args += ['-r', f'{src}:={dst}']
    if name is not None:
        args += ['-r', f'__node:={name}']
    if log_level is not None:
        args += ['--log-level', log_level]
    return args


class ProcessGroup:
    """Processes a test started; :meth:`stop_all` ends every one of them by pid."""

    def __init__(self, log_dir: Path):
        self.log_dir = Path(log_dir)
        self.procs: list[tuple[str, subprocess.Popen, Path]] = []

    def start(self, package: str, exe: str, *extra: str, params: dict | None = None,
              remaps: dict | None = None, params_file=None, name: str | None = None,
              env: dict | None = None) -> subprocess.Popen:
        """Start ``<package>/<exe>`` with the given ROS arguments; returns the Popen."""
        cmd = [str(executable(package, exe)), *extra]
        if params or remaps or params_file or name:
            cmd += ros_args(params, remaps, params_file, name)
        return self.start_cmd(cmd, label=name or exe, env=env)

    def start_cmd(self, cmd: list[str], label: str, env: dict | None = None
                  ) -> subprocess.Popen:
        """Start an arbitrary command in this group (output to ``<label>.log``)."""
        log = self.log_dir / f'{label}-{len(self.procs)}.log'
        full_env = dict(os.environ, PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
        full_env.update(env or {})
        with open(log, 'wb') as out:
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=full_env,
                                    start_new_session=True)
        self.procs.append((label, proc, log))
        return proc

    def log_of(self, proc: subprocess.Popen) -> str:
        """Everything the process has printed so far."""
        for _, p, log in self.procs:
            if p is proc:
                return log.read_text(errors='replace')
        raise KeyError(proc)

    def stop(self, proc: subprocess.Popen, sig: int = signal.SIGINT,
             timeout: float = 10.0) -> int:
        """Send ``sig`` to the process (by pid), wait, SIGKILL if it does not end."""
        if proc.poll() is None:
            try:
                os.kill(proc.pid, sig)
            except ProcessLookupError:
                pass
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)
        return proc.returncode

    def stop_all(self) -> None:
        """Stop every process of the group (reverse start order)."""
        for _, proc, _ in reversed(self.procs):
            self.stop(proc, timeout=5.0)
        for _, proc, _ in self.procs:  # children a process left behind in its group
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass

    def dump_logs(self) -> str:
        """All logs, for assertion messages."""
        return '\n'.join(f'--- {label} (pid {p.pid}, rc {p.poll()}) ---\n'
                         + log.read_text(errors='replace')[-4000:]
                         for label, p, log in self.procs)


class TestNode:
    """An rclpy node living in the test process, with its own executor."""

    __test__ = False  # not a pytest test class

    def __init__(self, context, name: str = 'test_probe'):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.context = context
        self.node = Node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin_for(self, seconds: float) -> None:
        """Process callbacks for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, predicate, timeout: float = 20.0, what: str = 'condition') -> None:
        """Process callbacks until ``predicate()`` is true; AssertionError after ``timeout``."""
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                raise AssertionError(f'timed out after {timeout:.0f} s waiting for {what}')
            self.executor.spin_once(timeout_sec=0.05)

    def wait(self, predicate, timeout: float = 20.0) -> bool:
        """Process callbacks until ``predicate()`` is true or ``timeout`` passes; its value.

        For waits whose outcome the test then checks in detail (a timeout is not a failure
        in itself here: the assertions that follow say what is missing).
        """
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.05)
        return True

    def collect(self, msg_type, topic: str, qos=10) -> list:
        """Subscribe and append every message received on ``topic`` to the returned list."""
        received: list = []
        self.node.create_subscription(msg_type, topic, received.append, qos)
        return received

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
