"""``rwbike_bringup.loop``: the loop's command lines (the processes are in test_system.py)."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from rwbike_bringup import loop
from rwbike_bringup.nodes import NODES
from rwbike_bringup.processes import config_dir, executable


@pytest.mark.parametrize('mode,sensing', [('lockstep', 'imu'), ('lockstep', 'ideal'),
                                          ('realtime', 'imu'), ('realtime', 'ideal')])
def test_commands_use_the_installed_executables_and_params_files(mode, sensing):
    commands = loop.loop_commands(mode, sensing, 'nmpc', 1.5, 4.0)
    assert list(commands) == (['controller', 'imu_filter', 'plant'] if sensing == 'imu'
                              else ['controller', 'plant'])
    sim_time = 'true' if mode == 'lockstep' else 'false'
    for name, argv in commands.items():
        spec = NODES[name]
        assert argv[0] == str(executable(spec.package, spec.executable))
        # The params file first, the run's choices after it (the later value wins).
        assert argv[1:4] == ['--ros-args', '--params-file', str(config_dir() / spec.params_file)]
        assert Path(argv[3]).is_file()
    assert f'use_sim_time:={sim_time}' in commands['controller']
    assert {'sensing:=' + sensing, 'strategy:=nmpc'} <= set(commands['controller'])
    assert {'mode:=' + mode, 'initial_tilt_deg:=1.5', 'duration_s:=4.0',
            'wait_for:=' + sensing} <= set(commands['plant'])


def test_overrides_and_namespace_come_last():
    commands = loop.loop_commands('lockstep', 'ideal', 'lqr', 2.0, namespace='/bike1',
                                  controller_params={'horizon': 10, 'q_diag': [1.0, 0, 2.0, 0]},
                                  plant_params={'truth_rate_hz': 1000.0})
    ctrl = commands['controller']
    assert ctrl[-6:] == ['-p', 'horizon:=10', '-p', 'q_diag:=[1.0,0,2.0,0]', '-r',
                         '__ns:=/bike1']
    assert 'truth_rate_hz:=1000.0' in commands['plant']
    text = loop.shell_commands(commands)
    assert [shlex.split(line)[:-1] for line in text.splitlines()] == list(commands.values())


@pytest.mark.parametrize('args,match', [
    (('walk', 'imu', 'lqr'), "unknown mode 'walk'; allowed: \\['realtime', 'lockstep'\\]"),
    (('lockstep', 'lidar', 'lqr'), "unknown sensing 'lidar'"),
    (('lockstep', 'imu', 'pid'), "unknown strategy 'pid'; allowed: \\['lqr', 'lmpc', 'nmpc'\\]"),
    (('lockstep', 'imu', 'lqr', float('nan')), 'initial_tilt_deg must be a finite number'),
])
def test_bad_choices_are_refused(args, match):
    with pytest.raises(ValueError, match=match):
        loop.loop_commands(*args)


def test_cli_prints_the_commands(capsys):
    assert loop.main(['--print', '--mode', 'lockstep', '--sensing', 'ideal']) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and lines[0].endswith('&') and 'controller' in lines[0]


def test_an_unknown_process_name_is_refused():
    with pytest.raises(ValueError, match="no process 'recorder'"):
        loop.prepare_loop('lockstep', 'ideal').start('recorder')
