"""No import circles in the package, function-level imports included.

The tiers (test_layout) say which packages a module may import; this says that the modules
of ``hydraulic_arc`` import each other as a tree (a directed graph without cycles), so each
one reads on its own. Imports are found with :mod:`ast` over every module, at any depth
(inside functions, under ``if TYPE_CHECKING:``): a late import hides a circle from Python but
not from this walk.
"""

from __future__ import annotations

import ast
import pathlib
from typing import Dict, List, Optional, Set

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = 'hydraulic_arc'


def module_sources() -> Dict[str, str]:
    """Return ``{dotted module name: source}`` for every module of the package."""
    sources = {}
    for path in sorted((ROOT / PACKAGE).rglob('*.py')):
        parts = list(path.relative_to(ROOT).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts.pop()
        sources['.'.join(parts)] = path.read_text(encoding='utf-8')
    return sources


def _is_package(name: str, modules: Set[str]) -> bool:
    return any(m.startswith(name + '.') for m in modules)


def import_graph(sources: Dict[str, str]) -> Dict[str, Set[str]]:
    """Return the package-internal import edges ``{module: {modules it imports}}``.

    ``from pkg import name`` is an edge to ``pkg.name`` where that is a module, else to
    ``pkg``; relative imports are resolved against the importing module's package.
    """
    modules = set(sources)
    graph: Dict[str, Set[str]] = {m: set() for m in modules}
    for name, source in sources.items():
        package = name if _is_package(name, modules) else name.rpartition('.')[0]
        for node in ast.walk(ast.parse(source)):
            targets: List[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ''
                if node.level:
                    anchor = package.split('.')
                    anchor = anchor[:len(anchor) - (node.level - 1)]
                    base = '.'.join(anchor + ([base] if base else []))
                for alias in node.names:
                    sub = f'{base}.{alias.name}'
                    targets.append(sub if sub in modules else base)
            for target in targets:
                # `import a.b.c` names the deepest module of the package that exists.
                while target and target not in modules:
                    target = target.rpartition('.')[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def find_cycle(graph: Dict[str, Set[str]]) -> Optional[List[str]]:
    """Return one import circle as ``[a, b, ..., a]``, or None when there is none."""
    state: Dict[str, int] = {}  # 1: on the current path, 2: done
    path: List[str] = []

    def visit(node: str) -> Optional[List[str]]:
        state[node] = 1
        path.append(node)
        for succ in sorted(graph.get(node, ())):
            if state.get(succ) == 1:
                return path[path.index(succ):] + [succ]
            if succ not in state:
                found = visit(succ)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def test_the_package_has_no_import_circle():
    graph = import_graph(module_sources())
    # The walk sees the package: the node imports the core, the bag writer the wire module.
    assert 'hydraulic_arc.core.axis' in graph['hydraulic_arc.nodes.controller_node']
    assert 'hydraulic_arc.bags.wire' in graph['hydraulic_arc.bags.rosbag_mcap']
    cycle = find_cycle(graph)
    assert cycle is None, 'import circle: ' + ' -> '.join(cycle)


@pytest.mark.parametrize('sources, expected', [
    # The two circles this test was written against, as they were: function-level imports.
    ({'p.bags.wire': 'def f():\n    from p.bags import rosbag_mcap as rb\n',
      'p.bags.rosbag_mcap': 'def g():\n    from p.bags import wire\n',
      'p.bags': ''},
     ['p.bags.rosbag_mcap', 'p.bags.wire', 'p.bags.rosbag_mcap']),
    ({'p.core.excitation': 'def f():\n    from p.core.simulation import ActuatorSim\n',
      'p.core.simulation': 'def g():\n    from .excitation import simulate\n',
      'p.core': ''},
     ['p.core.excitation', 'p.core.simulation', 'p.core.excitation']),
    # A longer one through a plain `import a.b`.
    ({'p.a': 'import p.b\n', 'p.b': 'from p import c\n', 'p.c': 'import p.a as x\n', 'p': ''},
     ['p.a', 'p.b', 'p.c', 'p.a']),
])
def test_the_walk_finds_a_circle(sources, expected):
    """The check can fail: circles hidden in functions or spelled relatively are found."""
    assert find_cycle(import_graph(sources)) == expected


def test_the_walk_passes_a_tree():
    sources = {'p.a': 'import p.b\nfrom p import c\n', 'p.b': 'def f():\n    import p.c\n',
               'p.c': 'import numpy\n', 'p': ''}
    assert find_cycle(import_graph(sources)) is None


#: The tiers, lowest first: a module may import its own tier and those below it, never one
#: above (the package's face, ``hydraulic_arc/__init__.py``, sits below them all).
TIERS = ('hydraulic_arc', 'hydraulic_arc.core', 'hydraulic_arc.bags', 'hydraulic_arc.hardware',
         'hydraulic_arc.nodes',
         'hydraulic_arc.tools', 'hydraulic_arc.__main__')


def tier_of(module: str) -> int:
    """Return the index in :data:`TIERS` of the tier a module belongs to."""
    best = 0
    for i, tier in enumerate(TIERS):
        if module == tier or module.startswith(tier + '.'):
            best = i
    return best


def upward_imports(graph: Dict[str, Set[str]]) -> List[str]:
    """Return every import from a lower tier to a higher one, as 'a -> b'."""
    return sorted(f'{a} -> {b}' for a, targets in graph.items() for b in targets
                  if tier_of(b) > tier_of(a))


def test_no_import_runs_up_the_tiers():
    graph = import_graph(module_sources())
    assert tier_of('hydraulic_arc.tools.soak.harness') == TIERS.index('hydraulic_arc.tools')
    assert upward_imports(graph) == []


def test_the_tier_walk_finds_an_upward_import():
    """The check can fail: a core module importing a bags module is reported."""
    sources = {'hydraulic_arc.core.axis': 'from hydraulic_arc.bags.wire import parse\n',
               'hydraulic_arc.bags.wire': 'import hydraulic_arc.core.axis\n',
               'hydraulic_arc.core': '', 'hydraulic_arc.bags': ''}
    assert upward_imports(import_graph(sources)) == [
        'hydraulic_arc.core.axis -> hydraulic_arc.bags.wire']
