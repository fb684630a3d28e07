"""The table of the nodes (``rwbike_bringup.nodes``) and what must agree with it: the
installed executables and params files, the launch file, ``docs/nodes.md``.

The launch file cannot be run here (``ros2 launch`` is not part of the workspace), so its
source is read: it must build its nodes from the table and its choices from
``rwbike_bringup.loop.LOOP_CHOICES``, and name none of their values itself (a copy of its
own would drift from the table unseen).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from rwbike_bringup import loop
from rwbike_bringup.nodes import LOOP, NODES, node
from rwbike_bringup.processes import config_dir, executable

WORKSPACE = Path(__file__).resolve().parents[1]
LAUNCH = WORKSPACE / 'src' / 'rwbike_bringup' / 'launch' / 'rwbike.launch.py'
NODES_MD = WORKSPACE / 'docs' / 'nodes.md'


@pytest.mark.parametrize('key', sorted(NODES))
def test_every_executable_is_installed_with_its_params_file(key):
    spec = NODES[key]
    assert spec.key == key
    assert executable(spec.package, spec.executable).is_file()
    if spec.params_file is not None:
        assert (config_dir() / spec.params_file).is_file()
        assert (WORKSPACE / 'src' / 'rwbike_bringup' / 'config' / spec.params_file).is_file()


def test_the_loop_is_the_plant_the_filter_and_the_controller_with_params_files():
    assert [s.key for s in LOOP] == ['controller', 'imu_filter', 'plant']
    assert all(s.params_file and s.node_name for s in LOOP)


def test_an_unknown_key_is_refused_naming_the_known_ones():
    with pytest.raises(ValueError, match="no executable 'recorde' in the table; it has "
                                         "plant, imu_filter, controller"):
        node('recorde')


def _launch_tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text())


def test_the_launch_file_imports_the_table_and_the_choices():
    imports = {(n.module, a.name) for n in ast.walk(_launch_tree())
               if isinstance(n, ast.ImportFrom) for a in n.names}
    assert ('rwbike_bringup.nodes', 'LOOP') in imports
    assert ('rwbike_bringup.loop', 'LOOP_CHOICES') in imports


def test_the_launch_file_names_no_package_executable_params_file_or_choice_itself():
    tree = _launch_tree()
    # Its per-node overrides are keyed by the table's keys (the controller's key is also
    # its executable's name): those keys may be literals, nothing else of the table.
    keyed = {id(k) for d in ast.walk(tree) if isinstance(d, ast.Dict) for k in d.keys
             if isinstance(k, ast.Constant) and k.value in {spec.key for spec in LOOP}}
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
               and isinstance(n.value, str) and id(n) not in keyed}
    own = {value for spec in LOOP
           for value in (spec.package, spec.executable, spec.params_file)}
    own |= {choice for choices in loop.LOOP_CHOICES.values() for choice in choices}
    assert strings & own == set(), strings & own


def test_the_launch_file_builds_each_node_from_its_table_entry():
    tree = _launch_tree()
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and isinstance(n.func, ast.Name) and n.func.id == 'Node']
    assert len(calls) == 1
    keywords = {k.arg: ast.unparse(k.value) for k in calls[0].keywords if k.arg}
    assert keywords['package'] == 'spec.package'
    assert keywords['executable'] == 'spec.executable'
    assert keywords['name'] == 'spec.node_name'
    assert 'spec.params_file' in keywords['parameters']
    loops = [n for n in ast.walk(tree) if isinstance(n, ast.comprehension)]
    assert any(ast.unparse(c.iter) == 'LOOP' for c in loops)
    assert any(ast.unparse(c.iter) == 'LOOP_CHOICES.items()' for c in loops)


def _executables_table() -> list[list[str]]:
    """The rows of the table under '## The executables' in docs/nodes.md."""
    text = NODES_MD.read_text()
    section = text.split('\n## The executables', 1)[1].split('\n## ', 1)[0]
    rows = [line for line in section.splitlines() if line.startswith('| ')]
    return [[cell.strip().strip('`') for cell in row.strip('|').split('|')]
            for row in rows[1:]]   # (the header; the rule line starts with '|-')


def test_docs_nodes_md_lists_the_table_exactly():
    expected = [[spec.key, spec.ros2_run, spec.node_name or '-', spec.params_file or '-']
                for spec in NODES.values()]
    assert _executables_table() == expected


def test_every_ros2_run_in_docs_nodes_md_is_in_the_table():
    known = {spec.ros2_run for spec in NODES.values()}
    mentioned = set(re.findall(r'ros2 run [a-z_]+ [a-z_]+', NODES_MD.read_text()))
    assert mentioned <= known, mentioned - known
    assert {spec.ros2_run for spec in LOOP} <= mentioned
