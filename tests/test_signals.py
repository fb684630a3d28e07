"""Ctrl-C and SIGTERM end every executable cleanly, however many arrive and whenever.

Each executable is started as ``ros2 run`` starts it (installed script, a session of its
own, :class:`rwbike_bringup.processes.ProcessGroup`), then signalled in the patterns users
and tools produce: one SIGINT; two at once; a burst; the terminal's Ctrl-C to the process
group followed by ``ros2 launch``'s own SIGINT to the pid; SIGTERM; SIGINT then SIGTERM
(launch escalating); and a storm of SIGINTs until the process is gone, which is sure to
reach it during ``destroy_node``, rclpy's shutdown and the interpreter's finalization. The
moments are conditions seen in the process's output: ``building`` is rcl's debug line for the node's
creation (the node's constructor is still running: the controller builds its strategies
then), ``running`` the node's own start-up line, and ``finishing`` (the plant) its line
saying its ``duration_s`` is over. The verdict: exit status 0, and no traceback, error or
fatal line. Last, the entry helper's other promise: ``--ros-args`` that rcl cannot parse are
refused in one line, status 2, as a refused parameter is (the node tests check those).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from rwbike_bag.cdr import FLOAT64, float64_cdr
from rwbike_bag.qos import make_qos
from rwbike_bag.writer import TopicSpec, write_bag
from rwbike_bringup.nodes import NODES

pytestmark = pytest.mark.timeout(120)

#: Longest wait for a process to reach a moment or to exit (s): a bound, not a measure.
WAIT_S = 60.0
#: Gap between two signals of a burst or a storm (s).
GAP_S = 0.005
#: Output of rcl's debug log when a node is created (``--log-level rcl:=debug``).
BUILDING_LINE = '[rcl]: Initializing node'

#: Node (key of the table of nodes) -> its own start-up line.
START_LINES = {
    'plant': '[plant]: plant: ',
    'imu_filter': '[imu_filter]: complementary filter: ',
    'controller': '; supervisor: ',
    'recorder': '[rwbike_recorder]: recording ',
    'player': '[rwbike_player]: playing ',
}
#: Executable -> (package, node's own start-up line).
EXECUTABLES = {NODES[key].executable: (NODES[key].package, line)
               for key, line in START_LINES.items()}


def _kill(pid: int, sig: int = signal.SIGINT) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:  # it has exited already: nothing left to stop
        pass


def _once(proc):
    _kill(proc.pid)


def _twice(proc):
    _kill(proc.pid)
    _kill(proc.pid)


def _burst(proc):
    for _ in range(5):
        _kill(proc.pid)
        time.sleep(GAP_S * 4)


def _group_then_pid(proc):
    try:
        os.killpg(proc.pid, signal.SIGINT)  # the terminal's Ctrl-C: the whole group
    except ProcessLookupError:
        pass
    _kill(proc.pid)  # then ros2 launch's own SIGINT to the process


def _sigterm(proc):
    _kill(proc.pid, signal.SIGTERM)


def _int_then_term(proc):
    _kill(proc.pid)
    _kill(proc.pid, signal.SIGTERM)


def _storm(proc):
    end = time.monotonic() + WAIT_S
    while proc.poll() is None and time.monotonic() < end:
        _kill(proc.pid)
        time.sleep(GAP_S)


PATTERNS = {'once': _once, 'twice': _twice, 'burst': _burst,
            'group_then_pid': _group_then_pid, 'sigterm': _sigterm,
            'int_then_term': _int_then_term, 'storm': _storm}


def _start(processes, tmp_path, exe: str, *ros_args: str):
    package, _ = EXECUTABLES[exe]
    if exe == 'record':
        extra = ['-o', str(tmp_path / 'recorded'), '--all']
    elif exe == 'play':
        source = tmp_path / 'source'
        write_bag(source, [TopicSpec('/signals/x', FLOAT64, (make_qos(),))],
                      [('/signals/x', 1_000_000_000 + k * 50_000_000, float64_cdr(k))
                       for k in range(20)])
        extra = [str(source), '--loop']
    else:
        extra = []
    if ros_args:
        extra += ['--ros-args', *ros_args]
    return processes.start(package, exe, *extra)


def _wait_for_line(processes, proc, text: str) -> None:
    end = time.monotonic() + WAIT_S
    while text not in processes.log_text(proc):
        assert proc.poll() is None, f'ended before {text!r}:\n{processes.log_text(proc)}'
        assert time.monotonic() < end, f'no {text!r} yet:\n{processes.log_text(proc)}'
        time.sleep(0.01)


def _assert_clean_exit(processes, proc) -> None:
    try:
        rc = proc.wait(timeout=WAIT_S)
    except Exception:
        raise AssertionError('still running after the signals:\n'
                             + processes.log_text(proc)) from None
    log = processes.log_text(proc)
    # Fast DDS's shared-memory transport logs an Error when a port's lock file is left by
    # a process killed earlier (SIGKILL tests leave them in /dev/shm); it falls back and the
    # node works: that line is the transport's, not the node's way of ending.
    bad = [line for line in log.splitlines()
           if ('Traceback' in line or 'error' in line.lower() or '[FATAL]' in line)
           and 'RTPS_TRANSPORT_SHM' not in line]
    assert rc == 0 and not bad, f'exit status {rc}, {bad}:\n{log}'


@pytest.mark.parametrize('pattern', sorted(PATTERNS))
@pytest.mark.parametrize('exe', sorted(EXECUTABLES))
def test_signals_while_running_end_cleanly(processes, tmp_path, exe, pattern):
    proc = _start(processes, tmp_path, exe)
    _wait_for_line(processes, proc, EXECUTABLES[exe][1])
    PATTERNS[pattern](proc)
    _assert_clean_exit(processes, proc)


@pytest.mark.parametrize('pattern', ['once', 'group_then_pid', 'storm'])
@pytest.mark.parametrize('exe', sorted(EXECUTABLES))
def test_signals_while_the_node_is_built_end_cleanly(processes, tmp_path, exe, pattern):
    proc = _start(processes, tmp_path, exe, '--log-level', 'rcl:=debug')
    _wait_for_line(processes, proc, BUILDING_LINE)
    PATTERNS[pattern](proc)
    _assert_clean_exit(processes, proc)


@pytest.mark.parametrize('pattern', ['once', 'storm'])
def test_signals_while_the_plant_ends_its_run_end_cleanly(processes, tmp_path, pattern):
    proc = _start(processes, tmp_path, 'sim', '-p', 'duration_s:=0.5',
                  '-p', 'hold_until_controller:=false')
    _wait_for_line(processes, proc, '[plant]: finished at t = ')
    PATTERNS[pattern](proc)
    _assert_clean_exit(processes, proc)


def test_the_plant_ends_its_run_by_itself_with_status_0(processes, tmp_path):
    proc = _start(processes, tmp_path, 'sim', '-p', 'duration_s:=0.5',
                  '-p', 'hold_until_controller:=false')
    _assert_clean_exit(processes, proc)


@pytest.mark.parametrize('exe', ['sim', 'complementary_filter', 'controller'])
def test_ros_arguments_rcl_cannot_parse_are_refused_in_one_line(processes, tmp_path, exe):
    proc = _start(processes, tmp_path, exe, '-p', 'no_value_given')
    assert proc.wait(timeout=WAIT_S) == 2, processes.log_text(proc)
    log = processes.log_text(proc)
    assert f"{exe}: error: failed to initialize rcl: Couldn't parse parameter override rule: " \
           "'-p no_value_given'" in log and 'Traceback' not in log, log


#: A stop signal whose C handler runs after ``signal``'s table became ``SIG_IGN``: another
#: thread was already inside the handler (under load, as in a suite beside another). The
#: script sets the kernel's handler back to CPython's by hand so that the order is certain.
RACE_SCRIPT = '''
import ctypes, os, signal, sys, time
from rwbike_msgs_py import shutdown
libc = ctypes.CDLL(None).signal
libc.argtypes, libc.restype = (ctypes.c_int, ctypes.c_void_p), ctypes.c_void_p
sig = int(sys.argv[1])
signal.signal(sig, lambda *args: None)
c_handler = libc(sig, 1)
if sys.argv[2] == 'shutdown':
    shutdown.ignore_stop_signals()
signal.signal(sig, signal.SIG_IGN)
libc(sig, c_handler)
os.kill(os.getpid(), sig)
time.sleep(0.05)
print('end')
'''


@pytest.mark.parametrize(('sig', 'how', 'reported'), [
    (signal.SIGINT, 'shutdown', False), (signal.SIGTERM, 'shutdown', False),
    (signal.SIGINT, 'plain', True), (signal.SIGUSR1, 'shutdown', True)])
def test_a_stop_signal_racing_the_final_ignore_is_not_reported(sig, how, reported):
    """``ignore_stop_signals`` drops CPython's "ignored due to race condition" report for the
    stop signals, and only for them (the plain script shows the report is really made)."""
    done = subprocess.run([sys.executable, '-c', RACE_SCRIPT, str(int(sig)), how],
                          capture_output=True, text=True, timeout=WAIT_S)
    assert done.returncode == 0 and done.stdout == 'end\n', done
    assert (f'Signal {int(sig)} ignored due to race condition' in done.stderr) is reported, \
        done.stderr
