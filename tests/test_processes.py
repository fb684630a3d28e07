"""The one process starter (``rwbike_bringup.processes``), the probe
(``rwbike_bringup.probe``) and the wait for the recorder (``rwbike_bringup.recorder``).

The starter is tried on real processes: small Python programs whose behaviour on a signal
is known (they say what they saw in their output), an installed node refusing a parameter,
and the real recorder seen by a probe on the ROS graph. Every wait is for a condition.
"""

from __future__ import annotations

import math
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest
from std_msgs.msg import Float64

from rwbike_bringup.nodes import NODES
from rwbike_bringup.probe import Probe, ProbeTimeoutError
from rwbike_bringup.processes import (
    ProcessGroup,
    executable,
    node_command,
    param_text,
    ros_arguments,
)
from rwbike_bringup.recorder import RecorderWatch, ready_topic, record_command
from rwbike_msgs_py import contract

WAIT_S = 30.0

#: A program that says it runs, then waits; on SIGINT it says so (and, given a file name,
#: whether that file exists) and ends with status 0.
POLITE = '''
import os, signal, sys, time
def on_int(*_):
    seen = sys.argv[1] if len(sys.argv) > 1 else ''
    print('sigint', 'after' if seen and os.path.exists(seen) else 'before', flush=True)
    sys.exit(0)
signal.signal(signal.SIGINT, on_int)
print('running', flush=True)
while True:
    time.sleep(0.01)
'''
#: A program that ignores SIGINT (it must be killed).
STUBBORN = '''
import signal, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
print('running', flush=True)
while True:
    time.sleep(0.01)
'''
#: A program that writes a file when it ends on SIGINT.
MARKS_ITS_END = '''
import signal, sys, time
def on_int(*_):
    open(sys.argv[1], 'w').write('ended')
    sys.exit(0)
signal.signal(signal.SIGINT, on_int)
print('running', flush=True)
while True:
    time.sleep(0.01)
'''


def _python(code: str, *args: str) -> list[str]:
    return [sys.executable, '-c', code, *args]


def _said(group: ProcessGroup, which, line: str) -> bool:
    """Whether a process printed ``line`` (a whole line: its command line, echoed in its
    log, holds the same words)."""
    return line in group.log_text(which).splitlines()


def _until(predicate, what: str) -> None:
    end = time.monotonic() + WAIT_S
    while not predicate():
        assert time.monotonic() < end, f'timed out waiting for {what}'
        time.sleep(0.01)


def _state(pid: int) -> str:
    """The process's state letter from /proc (R, S, T = stopped, Z ...)."""
    return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]


# --- --ros-args -----------------------------------------------------------------------------

@pytest.mark.parametrize('value,text', [
    (True, 'true'), (False, 'false'), (2, '2'), (2.0, '2.0'), (1e-5, '1e-05'),
    ('imu', 'imu'), ([1.0, 0, 2.5], '[1.0,0,2.5]'), ((True, False), '[true,false]'),
])
def test_parameter_values_are_written_as_rcl_reads_them(value, text):
    assert param_text(value) == text


@pytest.mark.parametrize('value', [math.nan, math.inf, -math.inf, [1.0, math.nan]])
def test_a_non_finite_parameter_value_is_refused(value):
    with pytest.raises(ValueError, match='is not finite'):
        param_text(value)


def test_ros_arguments_in_order_and_none_without_anything_to_say():
    assert ros_arguments() == []
    args = ros_arguments('/c/plant.yaml', {'mode': 'lockstep', 'duration_s': 4.0},
                         namespace='/bike1', remaps={'a': 'b'}, node_name='p2',
                         log_level='rcl:=debug')
    assert args == ['--ros-args', '--params-file', '/c/plant.yaml', '-p', 'mode:=lockstep',
                    '-p', 'duration_s:=4.0', '-r', '__ns:=/bike1', '-r', 'a:=b',
                    '-r', '__node:=p2', '--log-level', 'rcl:=debug']


def test_a_node_command_is_its_file_its_args_then_its_params_file_and_overrides(tmp_path):
    spec = NODES['plant']
    argv = node_command(spec, '--x', params={'mode': 'lockstep'}, configs=tmp_path)
    assert argv == [str(executable(spec.package, spec.executable)), '--x', '--ros-args',
                    '--params-file', str(tmp_path / 'plant.yaml'), '-p', 'mode:=lockstep']
    assert '--params-file' not in node_command(spec, default_params=False)


def test_an_executable_that_is_not_installed_is_named():
    with pytest.raises(FileNotFoundError, match='rwbike_plant/lib/rwbike_plant/nope is not '
                                                'installed'):
        executable('rwbike_plant', 'nope')


# --- ProcessGroup -----------------------------------------------------------------------------

def test_a_process_logs_to_its_file_and_stops_on_sigint_with_its_status(tmp_path):
    with ProcessGroup(tmp_path, echo_commands=True) as group:
        proc = group.start_command('polite', _python(POLITE))
        _until(lambda: _said(group, proc, 'running'), 'the program to run')
        assert group.running() == {'polite': True}
        assert group.stop('polite') == 0
        log = (tmp_path / 'polite.log').read_text()
        assert log.startswith('$ ') and sys.executable in log.splitlines()[0]
        assert 'sigint before' in log.splitlines()
        assert group.ended() == {'polite': 0}


def test_a_process_that_ignores_sigint_is_killed_and_leaves_its_stack(tmp_path):
    with ProcessGroup(tmp_path) as group:
        proc = group.start_command('stubborn', _python(STUBBORN))
        _until(lambda: _said(group, proc, 'running'), 'the program to run')
        # SIGABRT first: faulthandler writes where the program was; it then dies of it.
        assert group.stop(proc, timeout_s=0.5) == -signal.SIGABRT
    log = (tmp_path / 'stubborn.log').read_text()
    assert 'Fatal Python error: Aborted' in log, log
    assert 'File "<string>", line 6 in <module>' in log, log   # its time.sleep


@pytest.mark.skipif(shutil.which('gdb') is None, reason='gdb is not on this machine')
def test_with_gdb_a_hung_process_leaves_its_native_stacks_too(tmp_path):
    with ProcessGroup(tmp_path) as group:
        proc = group.start_command('stubborn', _python(STUBBORN))
        _until(lambda: _said(group, proc, 'running'), 'the program to run')
        assert group.stop(proc, timeout_s=0.5) == -signal.SIGABRT
    log = (tmp_path / 'stubborn.log').read_text()
    native = log[log.index(f'--- native stacks of pid {proc.pid} (gdb) ---'):]
    assert 'nanosleep' in native, native                  # time.sleep, in the C library
    assert native.index('--- end of native stacks ---') < native.index('Fatal Python error')


def test_a_process_that_ignores_sigabrt_too_is_killed(tmp_path):
    code = STUBBORN.replace('import signal, time\n',
                            'import signal, time\nsignal.signal(signal.SIGABRT, signal.SIG_IGN)\n')
    with ProcessGroup(tmp_path) as group:
        proc = group.start_command('stubborn', _python(code))
        _until(lambda: _said(group, proc, 'running'), 'the program to run')
        assert group.stop(proc, timeout_s=0.5) == -signal.SIGKILL


def test_a_paused_process_is_stopped_and_goes_on_when_resumed(tmp_path):
    with ProcessGroup(tmp_path) as group:
        proc = group.start_command('polite', _python(POLITE))
        _until(lambda: _said(group, proc, 'running'), 'the program to run')
        group.pause('polite')
        _until(lambda: _state(proc.pid) == 'T', 'the stopped state')
        group.resume(proc)
        _until(lambda: _state(proc.pid) != 'T', 'the process going on')
        group.pause('polite')   # a paused process still ends on stop: continued first
        assert group.stop_all() == {'polite': 0}


def test_stop_all_stops_the_last_ones_after_the_others(tmp_path):
    mark = tmp_path / 'first-ended'
    with ProcessGroup(tmp_path) as group:
        last = group.start_command('last', _python(POLITE, str(mark)))
        first = group.start_command('first', _python(MARKS_ITS_END, str(mark)))
        for proc in (last, first):
            _until(lambda p=proc: _said(group, p, 'running'), 'the programs to run')
        assert group.stop_all(last=['last']) == {'last': 0, 'first': 0}
        assert _said(group, 'last', 'sigint after')


def test_stop_all_stops_one_at_a_time_the_last_started_first(tmp_path):
    mark = tmp_path / 'second-ended'
    with ProcessGroup(tmp_path) as group:
        first = group.start_command('first', _python(POLITE, str(mark)))
        second = group.start_command('second', _python(MARKS_ITS_END, str(mark)))
        for proc in (first, second):
            _until(lambda p=proc: _said(group, p, 'running'), 'the programs to run')
        assert group.stop_all() == {'first': 0, 'second': 0}
        assert _said(group, 'first', 'sigint after')   # signalled once the second had ended


def test_names_are_unique_in_a_group(tmp_path):
    with ProcessGroup(tmp_path) as group:
        group.start_command('p', _python('print(1)'))
        with pytest.raises(ValueError, match="a process 'p' was started already"):
            group.start_command('p', _python('print(2)'))
        second = group.start_command('p', _python('print(2)'), unique=True)
        assert group.name_of(second) == 'p-2'
        with pytest.raises(ValueError, match="no process 'q' in this group; it has "
                                             r"\['p', 'p-2'\]"):
            group.log_text('q')


def test_an_installed_node_gets_its_ros_arguments(tmp_path):
    with ProcessGroup(tmp_path) as group:
        proc = group.start('rwbike_imu', 'complementary_filter',
                           params={'time_constant_s': -1.0})
        assert group.wait(proc, WAIT_S) == 2
        assert 'time_constant_s' in group.log_text('complementary_filter')
        assert "-p time_constant_s:=-1.0" in ' '.join(group.commands['complementary_filter'])


# --- the probe ---------------------------------------------------------------------------------

def test_the_probe_collects_what_another_node_publishes_and_stops_listening():
    with Probe('test_probe_a') as a, Probe('test_probe_b') as b:
        received = a.collect(Float64, 'test/probe', contract.COMMAND_QOS)
        pub = b.node.create_publisher(Float64, 'test/probe', contract.COMMAND_QOS)
        b.spin_until(lambda: pub.get_subscription_count() >= 1, timeout=WAIT_S,
                     what='the subscription')
        pub.publish(Float64(data=1.5))
        a.spin_until(lambda: received, timeout=WAIT_S, what='the message')
        assert [m.data for m in received] == [1.5]
        a.unsubscribe_all()
        assert not list(a.node.subscriptions)


def test_the_probe_drops_a_subscription_after_its_callback():
    with Probe('test_probe_c') as a, Probe('test_probe_d') as b:
        seen: list = []
        sub = a.subscribe(Float64, 'test/drop', lambda m: (seen.append(m), a.drop(sub)),
                          contract.COMMAND_QOS)
        pub = b.node.create_publisher(Float64, 'test/drop', contract.COMMAND_QOS)
        b.spin_until(lambda: pub.get_subscription_count() >= 1, timeout=WAIT_S,
                     what='the subscription')
        pub.publish(Float64(data=1.0))
        a.spin_until(lambda: seen, timeout=WAIT_S, what='the message')
        a.spin_once(0.0)
        assert sub not in list(a.node.subscriptions)


def test_a_probe_wait_says_whether_and_spin_until_raises_naming_what():
    with Probe('test_probe_e') as probe:
        assert probe.wait(lambda: True, timeout=0.0)
        assert not probe.wait(lambda: False, timeout=0.1)
        with pytest.raises(ProbeTimeoutError, match='waiting for the impossible'):
            probe.spin_until(lambda: False, timeout=0.1, what='the impossible')


# --- the recorder ------------------------------------------------------------------------------

def test_the_recorder_is_seen_subscribing_on_the_graph(processes, ros_node, tmp_path):
    topics = ['test/recorded', '/test/recorded2']
    watch = RecorderWatch(ros_node)
    assert watch.topic == ready_topic() == f'/{NODES["recorder"].node_name}/ready'
    recorder = processes.start_command('recorder', record_command(
        tmp_path / 'bag', topics, discovery_interval_s=0.05))
    pubs = [ros_node.node.create_publisher(Float64, t, contract.COMMAND_QOS) for t in topics]

    def alive():
        assert recorder.poll() is None, processes.log_tails()
    assert watch.wait(topics, WAIT_S, check=alive) == set(), processes.log_tails()
    assert watch.subscribed(topics + ['/test/never']) == {'/test/recorded', '/test/recorded2'}
    assert watch.missing(['/test/never']) == {'/test/never'}
    assert watch.wait(['/test/never'], 0.2) == {'/test/never'}
    if not watch.publishes_ready():   # a recorder without a ready topic: the graph decides
        assert watch.missing(topics, final=True) == set()
    else:
        ros_node.spin_until(watch.ready, timeout=WAIT_S, what='the recorder ready')
    watch.close()
    for pub in pubs:
        ros_node.node.destroy_publisher(pub)
    assert processes.stop(recorder) == 0
