"""The workspace itself: packages colcon recognises, manifests catkin_pkg accepts, and
executables where ``ros2 run`` looks for them."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

from rwbike_bringup.nodes import NODES
from rwbike_bringup.processes import executable

WORKSPACE = Path(__file__).resolve().parents[1]
PACKAGES = ('rwbike_msgs_py', 'rwbike_plant', 'rwbike_imu', 'rwbike_control', 'rwbike_bringup')
#: Every executable of the table of nodes, and the ``rwbike`` command.
EXECUTABLES = [(spec.package, spec.executable) for spec in NODES.values()] + [
    ('rwbike_bringup', 'rwbike')]


def test_colcon_lists_every_package_as_ament_python():
    out = subprocess.run(['colcon', 'list'], cwd=WORKSPACE, check=True, capture_output=True,
                         text=True).stdout
    found = {line.split()[0]: line.split()[-1] for line in out.splitlines() if line.strip()}
    assert found == {p: '(ros.ament_python)' for p in PACKAGES}


@pytest.mark.parametrize('package', PACKAGES)
def test_package_xml_is_valid_for_catkin_pkg(package):
    manifest = parse_package(str(WORKSPACE / 'src' / package / 'package.xml'))
    manifest.validate()
    assert manifest.package_format == 3
    assert [e.content for e in manifest.exports if e.tagname == 'build_type'] == ['ament_python']


@pytest.mark.parametrize('package,name', EXECUTABLES)
def test_executables_are_installed_where_ros2_run_finds_them(package, name):
    path = executable(package, name)
    assert path == WORKSPACE / 'install' / package / 'lib' / package / name
    assert os.access(path, os.X_OK)


def test_rwbike_command_is_on_path_once_sourced():
    # A fresh shell that only sources install/setup.bash, as the README says.
    script = f'source {WORKSPACE}/install/setup.bash && command -v rwbike && python3 -c ' \
             '"import numpy, rclpy, rwbike_plant.model; print(rclpy.__name__)"'
    env = {'HOME': os.environ.get('HOME', '/tmp'), 'PATH': '/usr/bin:/bin'}
    out = subprocess.run(['bash', '-c', script], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[0] == shutil.which('rwbike')
    assert out[1] == 'rclpy'
