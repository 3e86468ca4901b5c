"""Configuration: the shipped files load, bad values are rejected with a one-line error."""

import pathlib
import shutil
import subprocess
import sys

import pytest
import yaml

from hydraulic_arc.core.params import (ConfigError, ControllerParams, DeprecatedConfigWarning,
                                       PlantParams, read_params_file)
from hydraulic_arc.core.setup_config import (CONTROLLERS, SCENARIOS, load_controller, load_plant,
                                        load_scenario, load_setup)

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config'


def test_shipped_files_define_every_scenario_and_controller():
    for scenario in SCENARIOS:
        for controller in CONTROLLERS:
            for gains in ('tuned', 'paper'):
                setup = load_setup(scenario, controller, gains)
                assert setup.controller.controller == controller
    paper = load_controller('arcv', 'paper')
    assert (paper.k1, paper.ks1, paper.gamma_j, paper.gamma_b, paper.gamma_t) == (
        30.0, 400.0, 1e5, 1e5, 1e8)


def test_shipped_floats_are_written_as_floats():
    # ROS 2 rejects an integer literal for a double parameter at start-up.
    for path in CONFIG.glob('*.yaml'):
        for node, values in read_params_file(path).items():
            for key, value in values.items():
                if key.endswith(('_s', '_nm', '_pa', '_v', '_hz')) or key.startswith('k'):
                    assert not isinstance(value, int) or isinstance(value, bool), (path, key)


def _copy_config(tmp_path):
    target = tmp_path / 'config'
    shutil.copytree(CONFIG, target)
    return target


def _edit(path, node, section, change):
    data = yaml.safe_load(path.read_text())
    change(data[node]['ros__parameters'][section])
    path.write_text(yaml.safe_dump(data))


def test_missing_key_is_named(tmp_path):
    cfg = _copy_config(tmp_path)
    _edit(cfg / 'controller.yaml', '/**', 'control', lambda d: d.pop('k1'))
    with pytest.raises(ConfigError, match="missing key 'k1'"):
        load_controller('arcv', 'tuned', cfg)


def test_negative_inertia_is_named(tmp_path):
    cfg = _copy_config(tmp_path)
    _edit(cfg / 'actuator_sim.yaml', '/**', 'plant',
          lambda d: d.update(inertia_kgm2=-3.0))
    with pytest.raises(ConfigError, match="'inertia_kgm2'.*>= 1e-06"):
        load_plant(cfg)


def test_bounds_min_not_below_max_are_named():
    with pytest.raises(ConfigError, match="'inertia_min_kgm2' .* less than 'inertia_max_kgm2'"):
        ControllerParams(inertia_min_kgm2=40.0, inertia_max_kgm2=40.0)
    with pytest.raises(ConfigError, match='disturbance_min_nm'):
        ControllerParams(disturbance_min_nm=10.0, disturbance_max_nm=-10.0)


def test_unknown_names_are_rejected():
    with pytest.raises(ConfigError, match="unknown scenario 'sinus'"):
        load_scenario('sinus')
    with pytest.raises(ConfigError, match="unknown controller 'lqr'"):
        load_controller('lqr')
    with pytest.raises(ConfigError, match="unknown key 'inertia'"):
        PlantParams.from_mapping({'inertia': 3.0}, require_all=False)


def test_wrong_type_is_named():
    with pytest.raises(ConfigError, match="'k1' of ControllerParams must be a number"):
        ControllerParams.from_mapping({'k1': 'thirty'}, require_all=False)


def test_initial_estimate_outside_bounds_and_alpha_checks():
    with pytest.raises(ConfigError, match='inertia_init_kgm2'):
        ControllerParams(inertia_init_kgm2=50.0)
    with pytest.raises(ConfigError, match='alpha_up'):
        ControllerParams(alpha_up=1.0)


def test_user_params_file_overlays_the_gain_set(tmp_path):
    extra = tmp_path / 'mine.yaml'
    extra.write_text('/**:\n  ros__parameters:\n    control:\n      ks1: 1234.0\n')
    params = load_controller('dcarc', 'tuned', params_file=extra)
    assert params.ks1 == 1234.0 and params.k1 == 30.0


def test_old_node_keyed_file_is_still_read_with_a_deprecation_warning(tmp_path):
    old = tmp_path / 'old.yaml'
    old.write_text('controller_node:\n  ros__parameters:\n    control:\n      ks1: 777.0\n')
    with pytest.warns(DeprecatedConfigWarning, match="key the file '/\\*\\*:'"):
        params = load_controller('arcv', 'tuned', params_file=old)
    assert params.ks1 == 777.0


def test_shipped_files_are_keyed_for_any_namespace():
    # ROS 2 applies 'controller_node:' only to a node without namespace.
    for path in CONFIG.glob('*.yaml'):
        assert list(read_params_file(path)) == ['/**'], path


def test_node_own_key_wins_over_the_wildcard(tmp_path):
    both = tmp_path / 'both.yaml'
    both.write_text('/axis/controller_node:\n  ros__parameters:\n    control:\n      ks1: 2.0\n'
                    '/**:\n  ros__parameters:\n    control:\n      ks1: 1.0\n      k1: 3.0\n')
    params = load_controller('arcv', 'tuned', params_file=both)
    assert (params.ks1, params.k1) == (2.0, 3.0)


@pytest.mark.parametrize('argv, message', [
    (['simulate', '--scenario', 'sinus'], "unknown scenario 'sinus'"),
    (['simulate', '--controller', 'lqr'], "unknown controller 'lqr'"),
    (['simulate', '--duration', '-1'], '--duration must be positive'),
    (['simulate', '--params', '/nonexistent.yaml'], 'cannot read'),
])
def test_cli_bad_input_is_one_line_and_nonzero(argv, message):
    proc = subprocess.run([sys.executable, '-m', 'hydraulic_arc', *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith('hydraulic_arc:')
