"""The shape of ``src/`` that docs/architecture.md promises: module sizes, where nodes are
spun, and project imports at module level only (read from the sources with ``ast``)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / 'src'
MODULES = sorted(p for pkg in SRC.iterdir() if pkg.is_dir()
                 for p in (pkg / pkg.name).rglob('*.py'))
PROJECT_PACKAGES = {p.name for p in SRC.iterdir() if p.is_dir()}
MAX_LINES = 600
#: The modules allowed to spin an executor or node themselves, and why (architecture.md);
#: others wait through the probe's methods.
SPINNERS = {'rwbike_msgs_py/entry.py',     # every executable's main
            'rwbike_bringup/probe.py'}     # an observer interleaving spins with its checks
SPIN_CALLS = {'spin', 'spin_once', 'spin_until_future_complete',
              'spin_once_until_future_complete'}


def _name(path: Path) -> str:
    return path.relative_to(SRC).as_posix().split('/', 1)[1]


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


def test_the_packages_have_modules_to_check():
    assert len(MODULES) > 50 and {'rwbike_msgs_py/entry.py'} <= {_name(p) for p in MODULES}


@pytest.mark.parametrize('path', MODULES, ids=_name)
def test_no_module_is_over_the_limit(path):
    lines = len(path.read_text().splitlines())
    assert lines <= MAX_LINES, f'{_name(path)} has {lines} lines (at most {MAX_LINES})'


def test_only_the_entry_helper_and_the_probe_spin_a_node():
    spinning = set()
    for path in MODULES:
        for node in ast.walk(_tree(path)):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in SPIN_CALLS
                    and ast.unparse(node.func.value).split('.')[-1] in ('rclpy', 'executor')):
                spinning.add(_name(path))
    assert spinning == SPINNERS


@pytest.mark.parametrize('path', MODULES, ids=_name)
def test_project_modules_are_imported_at_module_level(path):
    inside = []
    for func in ast.walk(_tree(path)):
        if not isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(func):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ''] if node.level == 0 else ['.']
            else:
                continue
            if any(n == '.' or n.split('.')[0] in PROJECT_PACKAGES for n in names):
                inside.append(f'{func.name}, line {node.lineno}')
    assert not inside, f'{_name(path)} imports project modules inside functions: {inside}'
