"""One config finder, one scenario lookup, and no import cycle between cli and the tools."""

import os
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hydraulic_arc.core import params, setup_config  # noqa: E402
from hydraulic_arc.core.errors import ConfigError  # noqa: E402


def test_finder_prefers_the_override_then_the_source_tree(monkeypatch, tmp_path):
    monkeypatch.setenv('HYDRAULIC_ARC_CONFIG_DIR', str(tmp_path))
    assert params.find_config_dir() == tmp_path
    monkeypatch.delenv('HYDRAULIC_ARC_CONFIG_DIR')
    assert params.find_config_dir() == ROOT / 'config'


def test_one_scenario_lookup_with_file_and_duration(tmp_path):
    base = setup_config.load_scenario('p2p')
    shorter = setup_config.load_scenario('p2p', duration_s=0.5)
    assert shorter == base.replace(duration_s=0.5) and shorter != base
    shutil.copy(ROOT / 'config' / 'scenarios.yaml', tmp_path / 'scenarios.yaml')
    elsewhere = setup_config.load_scenario('p2p', scenarios_file=tmp_path / 'scenarios.yaml')
    assert elsewhere == base
    with pytest.raises(ConfigError, match='must be named scenarios.yaml'):
        setup_config.load_scenario('p2p', scenarios_file=tmp_path / 'other.yaml')
    with pytest.raises(ConfigError, match="unknown scenario 'nope' .known: .*p2p"):
        setup_config.load_scenario('nope')


def test_node_helper_is_the_same_lookup():
    pytest.importorskip('rclpy')
    from hydraulic_arc.nodes.common import load_named_scenario

    assert load_named_scenario('sine_dist', '', 2.0) == setup_config.load_scenario(
        'sine_dist', duration_s=2.0)


@pytest.mark.parametrize('module', ['analysis', 'replay', 'montecarlo', 'bench', 'paper'])
def test_tools_import_without_the_cli(module):
    # The tools raise CliError from core.errors; importing one must not pull in cli.
    code = (f'import sys, hydraulic_arc.tools.{module}; '
            "sys.exit('hydraulic_arc.tools.cli' in sys.modules)")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    assert subprocess.run([sys.executable, '-c', code], env=env).returncode == 0, module
