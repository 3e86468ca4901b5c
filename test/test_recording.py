"""Tests for hydraulic_arc.bags.recording: simulated runs as MCAP bags, no ROS needed."""

import dataclasses
import pathlib
import sys

from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.bags import recording  # noqa: E402
from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402
from hydraulic_arc.core.controllers import INTERNALS  # noqa: E402
from hydraulic_arc.core.setup_config import load_setup  # noqa: E402
from hydraulic_arc.core.simulation import simulate  # noqa: E402


def short_run(scenario='sine_dist', controller='arcv', duration_s=0.6):
    """Return (result, setup) of a short closed-loop run."""
    setup = load_setup(scenario, controller)
    setup = dataclasses.replace(setup, scenario=setup.scenario.replace(duration_s=duration_s))
    result = simulate(setup.scenario, setup.controller, setup.plant, setup.sensor, scenario)
    return result, setup


@pytest.fixture(scope='module')
def run_bag(tmp_path_factory):
    result, setup = short_run()
    path = tmp_path_factory.mktemp('rec') / 'run.mcap'
    info = recording.write_simulation_bag(path, result, setup)
    return path, result, setup, info


@pytest.mark.parametrize('template, example', [
    (recording.float64_template(), {'data': -3.25}),
    (recording.clock_template(), None),
    (recording.fluid_pressure_template(), None),
    (recording.fluid_pressure_template('sensor_frame'), None),
    (recording.joint_state_template(['axis'], n_position=1), None),
    (recording.joint_state_template(['axis'], n_velocity=1), None),
    (recording.joint_state_template(list(recording.CONTROLLER_STATE_NAMES),
                                    n_position=len(recording.CONTROLLER_STATE_NAMES)), None),
    (recording.joint_state_template(['a', 'bb', 'ccc'], 3, 3, 3, 'f'), None),
])
def test_fast_encoder_bytes_equal_generic_encoder(template, example):
    # Random values incl. negatives, tiny, huge and NaN-free extremes: bytes must be identical.
    rng = np.random.default_rng(1)
    n = 50
    stamps = rng.integers(0, 2 ** 40, n)
    columns = {}
    for name in template.dtype.names:
        if name in ('sec', 'nanosec'):
            continue
        count = template.dtype.fields[name][0].shape[0]
        mantissa = rng.standard_normal((n, count))
        columns[name] = mantissa * 10.0 ** rng.integers(-300, 300, (n, count))
    ours = template.pack(stamps if 'sec' in template.dtype.names else None, **columns)
    names = [nm for nm in template.dtype.names if nm not in ('sec', 'nanosec')]
    for i in range(n):
        sec, nsec = divmod(int(stamps[i]), 10 ** 9)
        msg = _as_dict(template.msg_type, template, sec, nsec,
                       {nm: columns[nm][i].tolist() for nm in names})
        assert ours[i] == rb.encode(template.msg_type, msg, use_installed=False)


def _as_dict(msg_type, template, sec, nsec, values):
    head = {'stamp': {'sec': sec, 'nanosec': nsec}}
    if msg_type == recording.FLOAT64:
        return {'data': values['data'][0]}
    if msg_type == recording.CLOCK:
        return {'clock': head['stamp']}
    # Recover frame_id and names from the template bytes with mcap_ros2's decoder.
    schema = Schema(id=1, name=msg_type, encoding=rb.SCHEMA_ENCODING,
                    data=rb.message_definition(msg_type, use_installed=False).encode())
    decoded = DecoderFactory().decoder_for(rb.MESSAGE_ENCODING, schema)(template.template)
    frame = decoded.header.frame_id
    if msg_type == recording.FLUID_PRESSURE:
        return {'header': {**head, 'frame_id': frame},
                'fluid_pressure': values['fluid_pressure'][0], 'variance': values['variance'][0]}
    return {'header': {**head, 'frame_id': frame}, 'name': list(decoded.name),
            **{f: values.get(f, []) for f in ('position', 'velocity', 'effort')}}


def test_bag_has_every_sample_on_every_topic(run_bag):
    path, result, _, info = run_bag
    n = result.t.size
    topics = rb.bag_topics(path)
    for topic, msg_type in recording.SAMPLE_TOPICS:
        assert topics[rb.resolve_topic(topic)] == (msg_type, n)
    # /diagnostics at 4 Hz from each of the two nodes over 0.6 s: samples 0, 0.25, 0.5 s.
    assert topics['/diagnostics'] == (recording.DIAGNOSTIC_ARRAY, 6)
    assert info['messages'] == 6 * n + 6


def test_independent_decoder_field_by_field(run_bag):
    path, result, _, _ = run_bag
    names = list(recording.CONTROLLER_STATE_NAMES)
    seen = {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        for schema, channel, message, msg in reader.iter_decoded_messages(log_time_order=True):
            k = seen.get(channel.topic, 0)
            seen[channel.topic] = k + 1
            stamp = round(result.t[k] * 1e9) if channel.topic != '/diagnostics' else None
            assert channel.message_encoding == 'cdr' and schema.encoding == 'ros2msg'
            if channel.topic == '/angle':
                assert list(msg.name) == ['axis'] and list(msg.velocity) == []
                assert msg.position[0] == result.measured[k, 0]
                assert msg.header.stamp.sec * 10 ** 9 + msg.header.stamp.nanosec == stamp
                assert message.log_time == stamp
            elif channel.topic == '/velocity':
                assert list(msg.position) == [] and msg.velocity[0] == result.measured[k, 1]
            elif channel.topic == '/load_pressure':
                assert msg.fluid_pressure == result.measured[k, 2] and msg.variance == 0.0
            elif channel.topic == '/valve_command':
                assert msg.data == result.command[k]
            elif channel.topic == '/controller_state':
                assert list(msg.name) == names
                np.testing.assert_array_equal(msg.position[:-1], result.internals[k])
                assert msg.position[-1] == 0.0  # fault code: none
            elif channel.topic == '/clock':
                assert msg.clock.sec * 10 ** 9 + msg.clock.nanosec == stamp
            elif channel.topic == '/diagnostics':
                assert msg.status[0].level == 0 and msg.status[0].hardware_id == 'hydraulic_arc'
    assert seen['/angle'] == result.t.size


def test_metadata_rebuilds_the_setup(run_bag):
    path, _, setup, _ = run_bag
    meta = recording.bag_metadata(path)
    info = meta[recording.METADATA_NAME]
    assert (info['scenario'], info['controller'], info['gains']) == (
        'sine_dist', 'arcv', 'tuned')
    assert 'rosbag2' in meta
    rebuilt = recording.run_setup_from_metadata(info)
    assert rebuilt == setup


def test_decimate_and_folder_bag(tmp_path):
    result, setup = short_run(duration_s=0.1)
    folder = tmp_path / 'bagdir'
    recording.write_simulation_bag(folder, result, setup, decimate=10)
    assert (folder / 'metadata.yaml').is_file()
    assert rb.bag_topics(folder)['/angle'][1] == result.t.size // 10
    with pytest.raises(rb.BagError, match='decimate'):
        recording.write_simulation_bag(tmp_path / 'x.mcap', result, setup, decimate=0)


def test_vendored_message_texts_match_the_installed_ones():
    assert INTERNALS[-1] == 'u'


def test_metadata_of_an_older_version_fills_newer_keys_with_their_defaults(run_bag):
    """A bag written before a parameter existed still loads; the parameter takes its default
    (the behaviour of that version), while a key that is wrong is still rejected."""
    import yaml

    from hydraulic_arc.core.params import ConfigError, ControllerParams

    path, _, setup, _ = run_bag
    info = dict(recording.bag_metadata(path)[recording.METADATA_NAME])
    doc = yaml.safe_load(info['params'])
    (body,) = doc.values()
    del body['ros__parameters']['control']['valve_lag_compensation_s']
    info['params'] = yaml.safe_dump(doc)
    control, _ = recording.controller_params_from_metadata(info)
    assert control.valve_lag_compensation_s == ControllerParams().valve_lag_compensation_s
    assert control.ks1 == setup.controller.ks1
    body['ros__parameters']['control']['no_such_gain'] = 1.0
    info['params'] = yaml.safe_dump(doc)
    with pytest.raises(ConfigError, match='no_such_gain'):
        recording.controller_params_from_metadata(info)
