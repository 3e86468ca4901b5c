"""The dependency tiers, proved by importing each module with the forbidden packages blocked.

``hydraulic_arc.core`` may import neither rclpy nor matplotlib; ``hydraulic_arc.bags`` may
import the core and the mcap libraries but not rclpy or matplotlib; ``hydraulic_arc.tools``
may import matplotlib (lazily for the ROS parts); only ``hydraulic_arc.nodes`` and the ROS
part of ``tools.demo`` import rclpy. Each check runs in a fresh interpreter with a meta-path
finder that raises ImportError for the blocked names, so an indirect import fails too.
"""

from __future__ import annotations

import ast
import os
import pathlib
import re
import subprocess
import sys

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / 'hydraulic_arc'

BLOCKER = '''
import importlib.abc, sys
BLOCKED = {blocked!r}
class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in BLOCKED:
            raise ImportError('blocked by the tier test: ' + name)
        return None
sys.meta_path.insert(0, Blocker())
import importlib
for module in {modules!r}:
    importlib.import_module(module)
print('ok')
'''


def _modules(tier: str) -> list[str]:
    """Every module of a tier, its subpackages' included (``tools.soak.harness``)."""
    modules = []
    for path in sorted((PACKAGE / tier).rglob('*.py')):
        parts = path.relative_to(PACKAGE.parent).with_suffix('').parts
        if parts[-1] == '__init__':
            parts = parts[:-1]
        modules.append('.'.join(parts))
    return modules


def _import_blocked(modules: list[str], blocked: set[str]) -> subprocess.CompletedProcess:
    code = BLOCKER.format(blocked=sorted(blocked), modules=modules)
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          cwd=PACKAGE.parent, timeout=120)


@pytest.mark.parametrize('tier', ['core', 'bags', 'hardware'])
def test_tier_imports_without_rclpy_and_matplotlib(tier):
    modules = _modules(tier)
    assert len(modules) >= 2, modules
    out = _import_blocked(modules, {'rclpy', 'matplotlib'})
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == 'ok'


def test_tools_import_without_rclpy():
    out = _import_blocked(_modules('tools'), {'rclpy'})
    assert out.returncode == 0, out.stderr[-2000:]


def test_the_blocker_bites():
    """The checks above can fail: a module that needs a blocked package does not import.

    numpy stands in for the forbidden package (every machine has it, with or without ROS);
    with rclpy present, a node module is shown to fail under the rclpy block too.
    """
    out = _import_blocked(['hydraulic_arc.core.plant'], {'numpy'})
    assert out.returncode != 0
    assert 'blocked by the tier test' in out.stderr
    try:
        import rclpy  # noqa: F401
    except ImportError:
        return
    out = _import_blocked(['hydraulic_arc.nodes.controller_node'], {'rclpy'})
    assert out.returncode != 0
    assert 'blocked by the tier test' in out.stderr


BENCHMARKS = PACKAGE.parent / 'benchmarks'


def test_every_benchmark_script_is_described_in_its_readme():
    scripts = sorted(p.name for p in BENCHMARKS.glob('*.py') if p.name != '__init__.py')
    assert 'relay_floor.py' in scripts and 'valve_study.py' in scripts, scripts
    readme = (BENCHMARKS / 'README.md').read_text(encoding='utf-8')
    described = re.findall(r'^\| `(\w+\.py)` \|', readme, re.MULTILINE)
    assert sorted(described) == scripts


def test_the_package_imports_nothing_from_the_benchmarks():
    """benchmarks/ is not installed: a package module that imported it would fail there."""
    from test_import_graph import module_sources

    importers = []
    for name, source in module_sources().items():
        for node in ast.walk(ast.parse(source)):
            names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                     else [node.module or ''] if isinstance(node, ast.ImportFrom) else [])
            if any(n.split('.')[0] == 'benchmarks' for n in names):
                importers.append(name)
    assert importers == []
    assert not (PACKAGE / 'tools' / 'relay_floor.py').exists()


@pytest.mark.parametrize('how', ['module', 'file'])
def test_a_benchmark_runs_as_a_module_and_as_a_file(how):
    # As the README of benchmarks/ says: from the repository root, the package importable
    # (here: this tree on PYTHONPATH, as an install of it would be).
    command = (['-m', 'benchmarks.velocity_study'] if how == 'module'
               else [str(BENCHMARKS / 'velocity_study.py')])
    out = subprocess.run([sys.executable, *command, '--help'], capture_output=True, text=True,
                         cwd=PACKAGE.parent, timeout=120,
                         env={**os.environ, 'PYTHONPATH': str(PACKAGE.parent)})
    assert out.returncode == 0, out.stderr[-2000:]
    assert '--cutoffs' in out.stdout
