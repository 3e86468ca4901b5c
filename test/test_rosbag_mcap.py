"""Tests for hydraulic_arc.bags.rosbag_mcap: MCAP bags as rosbag2 (Jazzy) writes them."""

import pathlib
import sys
import warnings

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import pytest
import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402

NS = 1_000_000_000


def _sample_messages():
    """Return (topic, type, dict) for every type the package writes."""
    t = 12 * NS + 345
    return [
        ('angle', 'sensor_msgs/msg/JointState', rb.joint_state(t, ['theta'], [0.25])),
        ('velocity', 'sensor_msgs/msg/JointState',
         rb.joint_state(t, ['theta'], velocity=[-1.5])),
        ('load_pressure', 'sensor_msgs/msg/FluidPressure', rb.fluid_pressure(t, -2.5e6)),
        ('valve_command', 'std_msgs/msg/Float64', rb.float64(3.75)),
        ('/clock', 'rosgraph_msgs/msg/Clock', rb.clock(t)),
        ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', rb.diagnostic_array(
            t, [rb.diagnostic_status('controller_node: loop', rb.WARN, 'late', 'rig1',
                                     {'overruns': 3, 'period_us': 200.0})])),
        ('controller_state', 'sensor_msgs/msg/JointState',
         rb.named_vector(t, {'y_d': 0.1, 'e': -1e-4, 'J_hat': 20.0})),
    ]


def _write_sample(path, **kwargs):
    with rb.BagWriter(path, namespace='/axis1', **kwargs) as bag:
        for i in range(3):
            for topic, msg_type, msg in _sample_messages():
                bag.write(topic, msg_type, msg, log_time_ns=(100 + i) * NS)
    return bag


def test_round_trip_field_by_field(tmp_path):
    path = tmp_path / 'run.mcap'
    _write_sample(path)
    got = list(rb.read_bag(path))
    assert len(got) == 21
    assert [t for t, _, _ in got[:7]] == [
        '/axis1/angle', '/axis1/velocity', '/axis1/load_pressure', '/axis1/valve_command',
        '/clock', '/diagnostics', '/axis1/controller_state']
    assert [ns for _, ns, _ in got] == sorted(ns for _, ns, _ in got)
    by_topic = {t: m for t, _, m in got}
    angle = by_topic['/axis1/angle']
    assert angle.header.stamp.sec == 12 and angle.header.stamp.nanosec == 345
    assert list(angle.name) == ['theta'] and list(angle.position) == [0.25]
    assert list(by_topic['/axis1/velocity'].velocity) == [-1.5]
    assert by_topic['/axis1/load_pressure'].fluid_pressure == -2.5e6
    assert by_topic['/axis1/valve_command'].data == 3.75
    assert by_topic['/clock'].clock.sec == 12
    status = by_topic['/diagnostics'].status[0]
    assert (status.level, status.name, status.message, status.hardware_id) == (
        1, 'controller_node: loop', 'late', 'rig1')
    assert [(kv.key, kv.value) for kv in status.values] == [('overruns', '3'),
                                                            ('period_us', '200.0')]
    state = by_topic['/axis1/controller_state']
    assert list(state.name) == ['y_d', 'e', 'J_hat']
    assert list(state.position) == [0.1, -1e-4, 20.0]


def test_independent_decoder_and_rosbag2_layout(tmp_path):
    path = tmp_path / 'run.mcap'
    _write_sample(path, compression='lz4', chunk_size=256)
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == 'ros2'
        assert len(summary.chunk_indexes) > 1
        for schema in summary.schemas.values():
            assert schema.encoding == 'ros2msg'
            assert schema.name.count('/msg/') == 1
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert channel.topic.startswith('/')
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
            qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
            assert qos[0]['reliability'] == 'reliable'
            assert qos[0]['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
        decoded = list(reader.iter_decoded_messages())
        assert len(decoded) == 21
        meta = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
    info = yaml.safe_load(meta[0].metadata['serialized_metadata'])
    assert info['ros_distro'] == 'jazzy' and info['version'] == 9
    assert info['message_count'] == 21
    assert rb.bag_topics(path)['/axis1/angle'] == ('sensor_msgs/msg/JointState', 3)


def test_schema_text_matches_rosbag2_concatenation():
    text = rb.message_definition('diagnostic_msgs/msg/DiagnosticArray', use_installed=False)
    sep = '\n' + '=' * 80 + '\nMSG: '
    parts = text.split(sep)
    assert [p.split('\n', 1)[0] for p in parts[1:]] == [
        'diagnostic_msgs/DiagnosticStatus', 'diagnostic_msgs/KeyValue', 'std_msgs/Header',
        'builtin_interfaces/Time']
    assert parts[0] == rb._VENDORED_MSG['diagnostic_msgs/msg/DiagnosticArray']
    # Float64 has no dependencies: the schema is the .msg file text, comments included.
    assert rb.message_definition('std_msgs/Float64', False).startswith('# This was')


def test_folder_bag_with_metadata_yaml(tmp_path):
    folder = tmp_path / 'bag1'
    _write_sample(folder, compression='none')
    assert (folder / 'bag1_0.mcap').is_file()
    info = yaml.safe_load((folder / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == ['bag1_0.mcap']
    assert info['storage_identifier'] == 'mcap'
    assert len(list(rb.read_bag(folder))) == 21
    assert rb.bag_topics(folder)['/clock'] == ('rosgraph_msgs/msg/Clock', 3)
    with pytest.raises(rb.BagError, match='already exists'):
        rb.BagWriter(folder)


def test_write_raw_stores_bytes_as_received(tmp_path):
    path = tmp_path / 'raw.mcap'
    data = rb.encode('std_msgs/msg/Float64', rb.float64(-2.0))
    with rb.BagWriter(path) as bag:
        bag.write_raw('valve_command', 'std_msgs/msg/Float64', data, 5, qos_yaml='[]')
    with open(path, 'rb') as f:
        (_, channel, message), = make_reader(f).iter_messages()
    assert message.data == data and channel.metadata['offered_qos_profiles'] == '[]'
    assert [m.data for _, _, m in rb.read_bag(path)] == [-2.0]


def test_interleaved_counts_metadata_and_raw_reading(tmp_path):
    path = tmp_path / 'bulk.mcap'
    floats = [rb.encode('std_msgs/msg/Float64', rb.float64(v)) for v in (1.0, 2.0, 3.0)]
    clocks = [rb.encode('rosgraph_msgs/msg/Clock', rb.clock(t)) for t in (10, 20, 30)]
    with rb.BagWriter(path, chunk_size=64) as bag:
        bag.add_metadata('run', {'controller': 'arcv', 'k': 3})
        bag.write_interleaved([('/clock', 'rosgraph_msgs/msg/Clock'),
                               ('u', 'std_msgs/msg/Float64')], [clocks, floats], [10, 20, 30])
        bag.write_raw('u', 'std_msgs/msg/Float64', floats[0], 25)
        assert bag.counts == {'/clock': 3, '/u': 4} and bag.message_count == 7
    with pytest.raises(rb.BagError, match='closed'):
        bag.add_metadata('late', {})
    with open(path, 'rb') as f:
        reader = make_reader(f)
        assert {m.name: m.metadata for m in reader.iter_metadata()}['run'] == {
            'controller': 'arcv', 'k': '3'}
        # Per-topic sequence numbers continue from write_interleaved to write_raw (t = 25).
        assert [m.sequence for _, _, m in reader.iter_messages(topics=['/u'])] == [0, 1, 3, 2]
    got = [(c.topic, m.log_time, m.data) for _, c, m in rb.read_bag_raw(path)]
    assert [t for _, t, _ in got] == [10, 10, 20, 20, 25, 30, 30]
    assert [d for topic, _, d in got if topic == '/u'] == [floats[0], floats[1], floats[0],
                                                           floats[2]]
    only = [c.topic for _, c, _ in rb.read_bag_raw(path, lambda t: t == '/clock')]
    assert only == ['/clock'] * 3


def test_truncated_bag_reads_complete_chunks_with_warning(tmp_path):
    path = tmp_path / 'run.mcap'
    with rb.BagWriter(path, chunk_size=512) as bag:
        for i in range(400):
            bag.write('valve_command', 'std_msgs/msg/Float64', rb.float64(i), i * 1000)
    data = path.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:len(data) // 2])
    with pytest.warns(rb.TruncatedBagWarning, match='not closed'):
        got = [m.data for _, _, m in rb.read_bag(cut)]
    assert 0 < len(got) < 400
    assert got == [float(i) for i in range(len(got))]
    with pytest.warns(rb.TruncatedBagWarning):
        assert rb.bag_topics(cut)['/valve_command'][1] == len(got)
    with pytest.warns(rb.TruncatedBagWarning):
        raw = [m.data for _, _, m in rb.read_bag_raw(cut, log_time_order=False)]
    assert raw == [rb.encode('std_msgs/msg/Float64', rb.float64(v)) for v in got]


def test_unwritable_path_raises_one_line_error(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    # A regular file as the parent folder fails even for root.
    with pytest.raises(rb.BagError) as err:
        rb.BagWriter(blocker / 'run.mcap')
    assert '\n' not in str(err.value) and 'cannot create bag' in str(err.value)
    with pytest.raises(rb.BagError):
        rb.BagWriter(blocker / 'folder')
    with pytest.raises(rb.BagError, match='compression'):
        rb.BagWriter(tmp_path / 'x.mcap', compression='gzip')


def test_errors_are_clear(tmp_path):
    with pytest.raises(rb.BagError, match='no bag'):
        list(rb.read_bag(tmp_path / 'missing'))
    bad = tmp_path / 'bad.mcap'
    bad.write_bytes(b'not an mcap file at all')
    with pytest.raises(rb.BagError, match='not an MCAP'):
        list(rb.read_bag(bad))
    with rb.BagWriter(tmp_path / 'y.mcap') as bag:
        bag.write('a', 'std_msgs/msg/Float64', rb.float64(1.0), 1)
        with pytest.raises(rb.BagError, match='is std_msgs/msg/Float64'):
            bag.write('a', 'rosgraph_msgs/msg/Clock', rb.clock(1), 2)
    with pytest.raises(rb.BagError, match='closed'):
        bag.write('a', 'std_msgs/msg/Float64', rb.float64(1.0), 3)


def test_qos_yaml_matches_rosbag2_dump():
    text = rb.qos_profiles_yaml()
    assert text.startswith('- history: keep_last\n  depth: 10\n  reliability: reliable\n')
    assert text.endswith('  avoid_ros_namespace_conventions: false')


def test_resolve_topic():
    assert rb.resolve_topic('angle') == '/angle'
    assert rb.resolve_topic('angle', '/axis1/') == '/axis1/angle'
    assert rb.resolve_topic('/clock', '/axis1') == '/clock'


# ---------------------------------------------------------------------------------------------
# Against rclpy, where the ROS wheels (or a Jazzy install) are present.

def _rclpy_messages():
    """Return (type, rclpy message) with the field values of _sample_messages()."""
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64, Header

    head = Header(stamp=Time(sec=12, nanosec=345), frame_id='')
    return [
        JointState(header=head, name=['theta'], position=[0.25]),
        JointState(header=head, name=['theta'], velocity=[-1.5]),
        FluidPressure(header=head, fluid_pressure=-2.5e6, variance=0.0),
        Float64(data=3.75),
        Clock(clock=Time(sec=12, nanosec=345)),
        DiagnosticArray(header=head, status=[DiagnosticStatus(
            level=b'\x01', name='controller_node: loop', message='late', hardware_id='rig1',
            values=[KeyValue(key='overruns', value='3'),
                    KeyValue(key='period_us', value='200.0')])]),
        JointState(header=head, name=['y_d', 'e', 'J_hat'], position=[0.1, -1e-4, 20.0]),
    ]


def test_cdr_matches_rclpy_serialize_message():
    pytest.importorskip('rclpy')
    from rclpy.serialization import deserialize_message, serialize_message

    for (_, msg_type, as_dict), ros_msg in zip(_sample_messages(), _rclpy_messages()):
        ours = rb.encode(msg_type, as_dict)
        assert rb.encode(msg_type, ros_msg) == ours
        theirs = serialize_message(ros_msg)
        # rmw_fastrtps' serialize leaves alignment padding uninitialised and sizes the
        # buffer by an upper estimate; every other byte must match, padding is zero in ours.
        assert len(theirs) >= len(ours)
        assert all(a == b or a == 0 for a, b in zip(ours, theirs)), msg_type
        assert deserialize_message(ours, type(ros_msg)) == ros_msg


def test_cdr_identical_to_raw_subscription_bytes():
    pytest.importorskip('rclpy')
    from ros_helpers import lease_domains, raw_round_trip

    samples = list(zip(_sample_messages(), _rclpy_messages()))
    # No traffic leaves loopback; a domain of its own per run.
    got = raw_round_trip([ros_msg for _, ros_msg in samples], lease_domains(1)[0],
                         'rosbag_mcap_test')
    assert None not in got
    for ((_, msg_type, as_dict), _), data in zip(samples, got):
        assert data == rb.encode(msg_type, as_dict), msg_type


def test_vendored_definitions_match_installed():
    pytest.importorskip('rclpy')
    for full_type in rb._VENDORED_MSG:
        installed = rb._installed_file(full_type, '.msg')
        if installed is None:
            pytest.skip('rclpy present but no share/ .msg files found')
        assert installed == rb._VENDORED_MSG[full_type], full_type


def test_no_rclpy_import_at_module_level():
    source = pathlib.Path(rb.__file__).read_text()
    assert 'import rclpy' not in source
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        rb.message_definition('sensor_msgs/msg/JointState', use_installed=False)
