"""Every bag carries its provenance (docs/recording.md); here the ones simulate writes."""

import dataclasses

import yaml

from hydraulic_arc import __version__
from hydraulic_arc.bags import recording
from hydraulic_arc.core.params import ControllerParams
from hydraulic_arc.core.safety import SafetyParams
from hydraulic_arc.core.setup_config import load_controller, load_safety, load_setup
from hydraulic_arc.tools.cli import main


def test_simulate_bag_record_names_the_run_and_its_every_value(tmp_path, capsys):
    bag = tmp_path / 'run.mcap'
    assert main(['simulate', '--scenario', 'p2p', '--duration', '0.05', '--sample-period',
                 '0.002', '--out', str(bag), '--json']) == 0
    info = recording.bag_metadata(bag)[recording.METADATA_NAME]
    assert (info['controller'], info['scenario'], info['sample_period_s'], info['version'],
            info['source']) == ('arcv', 'p2p', '0.002', __version__, 'simulate')
    # params is a params file of every control.* and safety.* value, read independently.
    (key, body), = yaml.safe_load(info['params']).items()
    assert key == '/**'
    values = body['ros__parameters']
    assert set(values['control']) == {f.name for f in dataclasses.fields(ControllerParams)}
    assert set(values['safety']) == {f.name for f in dataclasses.fields(SafetyParams)}
    assert values['control']['ks1'] == 4000.0           # the shipped 2 ms gains were used
    stored = SafetyParams(**values['safety'])
    assert stored == load_safety().replace(command_ramp_s=0.0)   # simulate ramps nothing
    # ... and the offline tools read it as a params file: the same controller back.
    params_file = tmp_path / 'from_bag.yaml'
    params_file.write_text(info['params'])
    assert load_controller('arcv', params_file=params_file) == \
        load_controller('arcv', sample_period_s=0.002)
    assert info['gains'] == 'tuned'


def test_format_1_records_still_rebuild_the_setup():
    setup = load_setup('sine', 'pid')
    old = {'format': '1', 'simulated_plant': 'true', 'params': yaml.safe_dump({
        'actuator_sim_node': {'ros__parameters': {'plant': setup.plant.to_mapping(),
                                                  'sensor': setup.sensor.to_mapping()}},
        'controller_node': {'ros__parameters': {'control': setup.controller.to_mapping()}},
        '/**': {'ros__parameters': {'scenarios': {'sine': setup.scenario.to_mapping()}}}})}
    assert recording.run_setup_from_metadata(old) == setup
    control, safety = recording.controller_params_from_metadata(old)
    assert control == setup.controller and safety == SafetyParams()
    new = recording.run_metadata(setup, 'simulate')
    assert recording.run_setup_from_metadata(new) == setup
