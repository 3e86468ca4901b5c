"""A lean install: the nodes and ``demo`` need no package of the ``tools`` extra.

``install_requires`` holds what the nodes and ``python -m hydraulic_arc demo`` import; the
commissioning and study verbs' packages (optuna, Dask, matplotlib, scipy) are the extra
``[tools]``. The command line imports a verb's module only when that verb is called, and a
verb whose extra is missing exits 2 with the one pip line to run. Each check runs in a fresh
interpreter; a missing package is played by a meta-path finder that raises
ModuleNotFoundError for it, as the import system does for a package that is not installed.
"""

from __future__ import annotations

import json
import pathlib
import runpy
import subprocess
import sys

import pytest
import setuptools

from hydraulic_arc.tools.cli import TOOLS_EXTRA, TOOLS_INSTALL

ROOT = pathlib.Path(__file__).resolve().parents[1]
HEAVY = ('optuna', 'dask', 'distributed', 'matplotlib')

MISSING = '''
import importlib.abc, sys
MISSING = {missing!r}
class Missing(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in MISSING:
            raise ModuleNotFoundError(f'No module named {{name!r}}', name=name)
        return None
sys.meta_path.insert(0, Missing())
'''

LOADED = '''
import json, runpy, sys
sys.argv = ['hydraulic_arc', *{argv!r}]
try:
    runpy.run_module('hydraulic_arc', run_name='__main__', alter_sys=True)
except SystemExit as exc:
    code = exc.code
print(json.dumps({{'code': code, 'modules': sorted(sys.modules)}}))
'''


def _python(code: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout)


def _loaded_by(argv: list[str], first: str = '') -> dict:
    """Run ``python -m hydraulic_arc ARGV``; return its exit code and what it imported."""
    out = _python(first + LOADED.format(argv=argv))
    assert out.returncode == 0, out.stderr[-2000:]
    run = json.loads(out.stdout.strip().splitlines()[-1])
    run['loaded'] = {m.split('.')[0] for m in run['modules']}
    return run


@pytest.mark.parametrize('argv', [['--help'], ['demo', '--help']], ids=' '.join)
def test_help_imports_no_package_of_the_tools_extra(argv):
    run = _loaded_by(argv)
    assert run['code'] == 0
    assert 'hydraulic_arc' in run['loaded']
    assert not set(HEAVY) & set(run['loaded']), run['loaded']


def test_the_sys_modules_check_sees_a_heavy_import():
    """The check above can fail: a module that imports matplotlib shows it in sys.modules."""
    run = _loaded_by(['--help'], first='import hydraulic_arc.tools.plotting\n')
    assert 'matplotlib' in run['loaded']


def test_top_level_help_lists_every_verb_without_importing_them():
    from hydraulic_arc.tools.cli import EXTRA_VERBS

    out = subprocess.run([sys.executable, '-m', 'hydraulic_arc', '--help'],
                         capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr
    run = _loaded_by(['--help'])
    for name, module, _, _, _ in EXTRA_VERBS:
        assert name in out.stdout
        assert module not in run['modules']
    # A verb's own --help imports its module (its options are defined there).
    assert 'hydraulic_arc.tools.tune' in _loaded_by(['tune', '--help'])['modules']


@pytest.mark.parametrize('verb, argv, missing', [
    ('tune', ['--scenario', 'sine', '--runs', '1', '--budget', '1'], {'optuna'}),
    ('paper', ['--no-figures', '--robust-runs', '0'], {'matplotlib'}),
    ('montecarlo', ['--scenario', 'sine', '--runs', '2', '--seed', '1'],
     {'dask', 'distributed'}),
])
def test_a_verb_without_its_extra_exits_2_with_the_pip_line(verb, argv, missing, tmp_path):
    code = (MISSING.format(missing=sorted(missing))
            + 'import sys\nfrom hydraulic_arc.tools.cli import main\n'
            + f'sys.exit(main({[verb, *argv, "--out", str(tmp_path / "out")]!r}))\n')
    out = _python(code)
    assert out.returncode == 2, (out.stdout + out.stderr)[-2000:]
    # (montecarlo's progress bar may precede the error on its line)
    errors = [line for line in out.stderr.splitlines() if 'hydraulic_arc: error:' in line]
    assert len(errors) == 1, out.stderr[-2000:]
    assert TOOLS_INSTALL in errors[0]
    assert 'Traceback' not in out.stderr


def test_a_missing_package_outside_the_extra_is_not_hidden():
    """Only the extra's packages get the pip line: a missing numpy still fails loudly."""
    code = (MISSING.format(missing=['ruckig'])
            + 'import sys\nfrom hydraulic_arc.tools.cli import main\n'
            + "sys.exit(main(['simulate', '--scenario', 'p2p', '--duration', '0.01']))\n")
    out = _python(code)
    assert out.returncode == 1, out.stderr[-2000:]
    assert "No module named 'ruckig'" in out.stderr
    assert TOOLS_INSTALL not in out.stderr


def test_the_nodes_and_demo_import_without_the_tools_extra():
    pytest.importorskip('rclpy')
    modules = ['hydraulic_arc.nodes.controller_node', 'hydraulic_arc.nodes.actuator_sim_node',
               'hydraulic_arc.nodes.recorder_node', 'hydraulic_arc.nodes.composed',
               'hydraulic_arc.tools.demo', 'hydraulic_arc.tools.cli']
    code = (MISSING.format(missing=sorted(TOOLS_EXTRA))
            + f'import importlib\nfor m in {modules!r}:\n    importlib.import_module(m)\n'
            + "print('ok')\n")
    out = _python(code)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == 'ok'


def _setup_arguments(monkeypatch) -> dict:
    captured: dict = {}
    monkeypatch.setattr(setuptools, 'setup', lambda **kwargs: captured.update(kwargs))
    monkeypatch.chdir(ROOT)
    runpy.run_path(str(ROOT / 'setup.py'))
    return captured


def _names(requirements: list[str]) -> set[str]:
    import re

    return {re.split(r'[<>=!~\[; ]', r, maxsplit=1)[0].lower() for r in requirements}


def test_install_requires_leaves_the_tools_to_the_extra(monkeypatch):
    setup = _setup_arguments(monkeypatch)
    base = _names(setup['install_requires'])
    tools = _names(setup['extras_require']['tools'])
    assert tools == set(TOOLS_EXTRA)
    assert not base & tools, base & tools
    assert {'numpy', 'pyyaml', 'numba', 'ruckig', 'mcap', 'mcap-ros2-support'} <= base


def test_only_the_package_is_installed(monkeypatch):
    packages = _setup_arguments(monkeypatch)['packages']
    assert 'hydraulic_arc.nodes' in packages and 'hydraulic_arc.tools.soak' in packages
    assert all(p == 'hydraulic_arc' or p.startswith('hydraulic_arc.') for p in packages), \
        packages


#: The rosdep keys of package.xml that bring a Python distribution, and which one.
ROSDEP_PYTHON = {'python3-numpy': 'numpy', 'python3-yaml': 'pyyaml', 'python3-scipy': 'scipy',
                 'python3-matplotlib': 'matplotlib'}


def test_a_rig_gets_every_requirement_from_rosdep_or_the_rig_requirements(monkeypatch):
    """install_requires = package.xml's rosdep keys + requirements-rig.txt, with one pin."""
    import re
    import xml.etree.ElementTree as ET

    setup = _setup_arguments(monkeypatch)
    keys = [e.text for e in ET.parse(ROOT / 'package.xml').getroot().iter('exec_depend')]
    python_keys = [k for k in keys if k.startswith('python3-')]
    assert set(python_keys) <= set(ROSDEP_PYTHON), 'a key to check against rosdep: ' + \
        ', '.join(sorted(set(python_keys) - set(ROSDEP_PYTHON)))
    from_apt = {ROSDEP_PYTHON[k] for k in python_keys}
    lines = [line.split('#')[0].strip()
             for line in (ROOT / 'requirements-rig.txt').read_text().splitlines()]
    rig = [line for line in lines if line]
    base = _names(setup['install_requires'])
    assert _names(rig) == base - from_apt, (sorted(_names(rig)), sorted(base - from_apt))
    numba = next(r for r in rig if r.startswith('numba'))
    assert re.search(r'<\s*0\.62', numba), numba      # the release that supports numpy 1.26
    readme = (ROOT / 'README.md').read_text(encoding='utf-8')
    assert 'venv/bin/pip install -r src/hydraulic_arc/requirements-rig.txt' in readme
    assert 'python3 -m venv --system-site-packages' in readme
    assert 'pip install --user' not in readme
