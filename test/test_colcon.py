"""colcon build of the package (ament_python) and the layout of its install tree."""

import pathlib
import py_compile
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
LAUNCH_FILES = sorted((ROOT / 'launch').glob('*.launch.py'))


@pytest.mark.parametrize('path', LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_files_compile(path, tmp_path):
    """launch is not installable here: the launch files must at least be valid Python."""
    py_compile.compile(str(path), cfile=str(tmp_path / 'out.pyc'), doraise=True)


def test_launch_files_exist():
    assert {p.name for p in LAUNCH_FILES} >= {'sim_axis.launch.py', 'rig.launch.py'}


def test_colcon_build_installs_the_ros_layout(tmp_path):
    pytest.importorskip('colcon_core', reason='colcon is not installed '
                        '(pip install colcon-core colcon-ros colcon-python-setup-py)')
    pytest.importorskip('colcon_ros', reason='colcon-ros is not installed')
    src = tmp_path / 'ws' / 'src' / 'hydraulic_arc'
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(
        '.venv', '.git', 'build', 'install', 'log', '__pycache__', '*.egg-info',
        '.pytest_cache', '.hypothesis', 'out', '*.mcap', '*.npz'))
    ws = tmp_path / 'ws'
    colcon = pathlib.Path(sys.executable).with_name('colcon')
    cmd = ([str(colcon)] if colcon.exists()
           else [sys.executable, '-m', 'colcon_core.command'])
    out = subprocess.run(cmd + ['build', '--base-paths', 'src', '--event-handlers',
                                'console_direct-'],
                         cwd=ws, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
    prefix = ws / 'install' / 'hydraulic_arc'
    lib = prefix / 'lib' / 'hydraulic_arc'
    nodes = ['controller_node', 'actuator_sim_node']
    if (ROOT / 'hydraulic_arc' / 'nodes' / 'recorder_node.py').is_file():
        nodes.append('recorder_node')
    for name in nodes:
        assert (lib / name).is_file(), f'lib/hydraulic_arc/{name} missing'
        # The README's rig install: the nodes start with the interpreter that ran colcon
        # (a venv's, with the pip-only dependencies), not whatever python3 is on the PATH.
        shebang = (lib / name).read_text().splitlines()[0]
        interpreter = pathlib.Path(shebang[2:].split()[0])
        assert interpreter.parent == pathlib.Path(sys.executable).parent, shebang
    # Only the package is installed: test/ and benchmarks/ stay in the source tree.
    site = [p.name for p in (prefix / 'lib').glob('python*/site-packages/*')]
    assert 'hydraulic_arc' in site and 'benchmarks' not in site and 'test' not in site, site
    share = prefix / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / 'hydraulic_arc').is_file()
    assert (share / 'hydraulic_arc' / 'package.xml').is_file()
    for folder, pattern in (('config', '*.yaml'), ('config', '*.json'), ('config', '*.xml'),
                            ('launch', '*.py')):
        expected = {p.name for p in (ROOT / folder).glob(pattern)}
        installed = {p.name for p in (share / 'hydraulic_arc' / folder).glob(pattern)}
        assert expected and expected <= installed, f'{folder}: {expected - installed}'
