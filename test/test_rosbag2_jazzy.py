"""The bag metadata against the rules of Jazzy's rosbag2 decoder (no rosbag2 install needed).

``_decode_bag_metadata`` below is a line-by-line transcription of what rosbag2 (branch
``jazzy``) does when it opens a bag, so that a bag it would refuse fails here:

* ``rosbag2_storage_mcap/src/mcap_storage.cpp``, ``MCAPStorage::read_metadata``: the MCAP
  Metadata record ``rosbag2``, key ``serialized_metadata``, is ``YAML::Load``-ed and handed to
  ``convert<BagMetadata>::decode`` as it is (no wrapper key); the channel metadata
  ``offered_qos_profiles`` is a YAML *string* decoded by ``to_rclcpp_qos_vector``;
* ``rosbag2_storage/src/rosbag2_storage/metadata_io.cpp``: ``metadata.yaml`` is the same node
  under ``rosbag2_bagfile_information``;
* ``rosbag2_storage/include/rosbag2_storage/yaml.hpp``: which key is read with which
  ``as<T>()``, per metadata version; ``rosbag2_storage/src/rosbag2_storage/qos.cpp``: the QoS
  map, ``sec``/``nsec`` durations, policies as rmw strings in version 9.

yaml-cpp's ``as<T>()`` throws on a missing key (``invalid node; first invalid key``) and on
a node of the wrong kind (``bad conversion``): the transcription raises ``Rejected`` there.
Nodes come from ``yaml.compose`` so that the kind (scalar, sequence, map) is what is checked,
not Python's reading of it.
"""

import pathlib
import re
import sys

from mcap.reader import make_reader
import pytest
import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from hydraulic_arc.bags import rosbag_mcap as rb  # noqa: E402

NS = 1_000_000_000


class Rejected(Exception):
    """What yaml-cpp throws inside rosbag2's decoder."""


def _key(node, key):
    """``node[key]`` then ``as<...>``: a missing key is yaml-cpp's InvalidNode."""
    if not isinstance(node, yaml.MappingNode):
        raise Rejected(f'bad conversion: {key!r} looked up in a {node.id}')
    for k, v in node.value:
        if isinstance(k, yaml.ScalarNode) and k.value == key:
            return v
    raise Rejected(f'invalid node; first invalid key: "{key}"')


def _has(node, key):
    return isinstance(node, yaml.MappingNode) and any(k.value == key for k, _ in node.value)


def _str(node):
    """``as<std::string>``: any scalar, nothing else."""
    if not isinstance(node, yaml.ScalarNode):
        raise Rejected(f'bad conversion: string wanted, got a {node.id}')
    return node.value


def _int(node, unsigned):
    """``as<int>`` / ``as<uint64_t>``: a decimal scalar."""
    text = _str(node)
    if not re.fullmatch(r'[0-9]+' if unsigned else r'-?[0-9]+', text):
        raise Rejected(f'bad conversion: integer wanted, got {text!r}')
    return int(text)


def _bool(node):
    """``as<bool>``: yaml-cpp's true/false spellings."""
    text = _str(node).lower()
    if text not in ('true', 'false', 'yes', 'no', 'on', 'off', 'y', 'n'):
        raise Rejected(f'bad conversion: bool wanted, got {text!r}')
    return text in ('true', 'yes', 'on', 'y')


def _seq(node):
    if not isinstance(node, yaml.SequenceNode):
        raise Rejected(f'bad conversion: sequence wanted, got a {node.id}')
    return node.value


def _rmw_time(node):
    """``convert<rmw_time_t>::decode``: sec and nsec as uint64."""
    return _int(_key(node, 'sec'), True) * NS + _int(_key(node, 'nsec'), True)


_POLICIES = {
    'history': ('system_default', 'keep_last', 'keep_all', 'unknown'),
    'reliability': ('system_default', 'reliable', 'best_effort', 'unknown', 'best_available'),
    'durability': ('system_default', 'transient_local', 'volatile', 'unknown',
                   'best_available'),
    'liveliness': ('system_default', 'automatic', 'manual_by_topic', 'unknown',
                   'best_available'),
}


def _qos(node):
    """``convert<rclcpp::QoS>::decode``; version 9: policies are rmw strings."""
    policies = {}
    for name, allowed in _POLICIES.items():
        value = _str(_key(node, name))
        # rmw_*_policy_from_str maps an unknown word to UNKNOWN; rclcpp then refuses to
        # create the publisher on play, so a word outside the list is a defect too.
        if value not in allowed:
            raise Rejected(f'{name} {value!r} is no rmw policy name')
        policies[name] = value
    if policies['history'] == 'keep_last':
        policies['depth'] = _int(_key(node, 'depth'), False)
    for name in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        policies[name] = _rmw_time(_key(node, name))
    policies['avoid'] = _bool(_key(node, 'avoid_ros_namespace_conventions'))
    return policies


def _qos_vector(node):
    """``convert<std::vector<rclcpp::QoS>>::decode``: a sequence, else false (bad conversion)."""
    return [_qos(item) for item in _seq(node)]


def _nanoseconds(node):
    return _int(_key(node, 'nanoseconds'), True)


def _time_point(node):
    return _int(_key(node, 'nanoseconds_since_epoch'), True)


def _decode_bag_metadata(node):
    """``convert<rosbag2_storage::BagMetadata>::decode`` (yaml.hpp, jazzy), in its order."""
    out = {'version': _int(_key(node, 'version'), False)}
    version = out['version']
    out['storage_identifier'] = _str(_key(node, 'storage_identifier'))
    out['duration'] = _nanoseconds(_key(node, 'duration'))
    out['starting_time'] = _time_point(_key(node, 'starting_time'))
    out['message_count'] = _int(_key(node, 'message_count'), True)
    topics = []
    for info in _seq(_key(node, 'topics_with_message_count')):
        meta = _key(info, 'topic_metadata')
        topic = {'name': _str(_key(meta, 'name')), 'type': _str(_key(meta, 'type')),
                 'serialization_format': _str(_key(meta, 'serialization_format'))}
        if version >= 9:
            topic['qos'] = _qos_vector(_key(meta, 'offered_qos_profiles'))
        elif version >= 4:
            topic['qos'] = _qos_vector(yaml.compose(_str(_key(meta, 'offered_qos_profiles'))))
        if version >= 7:
            topic['hash'] = _str(_key(meta, 'type_description_hash'))
        topic['message_count'] = _int(_key(info, 'message_count'), True)
        topics.append(topic)
    out['topics'] = topics
    out['relative_file_paths'] = [_str(p) for p in _seq(_key(node, 'relative_file_paths'))]
    if version >= 3:
        out['compression_format'] = _str(_key(node, 'compression_format'))
        out['compression_mode'] = _str(_key(node, 'compression_mode'))
    if version >= 5:
        out['files'] = [{'path': _str(_key(f, 'path')),
                         'starting_time': _time_point(_key(f, 'starting_time')),
                         'duration': _nanoseconds(_key(f, 'duration')),
                         'message_count': _int(_key(f, 'message_count'), True)}
                        for f in _seq(_key(node, 'files'))]
    if version >= 6:
        custom = _key(node, 'custom_data')
        if isinstance(custom, yaml.MappingNode):
            out['custom_data'] = {_str(k): _str(v) for k, v in custom.value}
        elif not (isinstance(custom, yaml.ScalarNode) and custom.tag.endswith(':null')):
            raise Rejected('bad conversion: custom_data is no map')
    if version >= 8:
        out['ros_distro'] = _str(_key(node, 'ros_distro'))
    return out


def _write(path):
    """Write a bag with two topics, one with the default QoS and one with two profiles."""
    two = rb.qos_profiles_yaml([
        {'history': 'keep_last', 'depth': 5, 'reliability': 'best_effort',
         'durability': 'transient_local', 'liveliness': 'automatic', 'deadline': 2 * NS + 7},
        {'history': 'keep_all', 'reliability': 'reliable', 'durability': 'volatile',
         'liveliness': 'manual_by_topic', 'lifespan': 500}])
    with rb.BagWriter(path, namespace='/axis1') as bag:
        for i in range(4):
            bag.write('valve_command', 'std_msgs/msg/Float64', rb.float64(i), (10 + i) * NS)
            data = rb.encode('sensor_msgs/msg/FluidPressure', rb.fluid_pressure(i, 1e5))
            bag.write_raw('load_pressure', 'sensor_msgs/msg/FluidPressure', data,
                          (10 + i) * NS + 1, qos_yaml=two)
    return two


def _record(mcap_path):
    with open(mcap_path, 'rb') as stream:
        reader = make_reader(stream)
        records = [m for m in reader.iter_metadata() if m.name == 'rosbag2']
        channels = {c.topic: c.metadata for c in reader.get_summary().channels.values()}
    assert len(records) == 1, 'rosbag2 writes one rosbag2 record per file'
    return records[0].metadata, channels


def _check_decoded(info, file_name):
    """Return nothing; assert what Jazzy's decoder gets from our metadata."""
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['message_count'] == 8
    assert info['starting_time'] == 10 * NS and info['duration'] == 3 * NS + 1
    # rosbag2's get_relative_file_path: the file name, relative to the bag folder.
    assert info['relative_file_paths'] == [file_name]
    assert info['files'] == [{'path': file_name, 'starting_time': 10 * NS,
                              'duration': 3 * NS + 1, 'message_count': 8}]
    topics = {t['name']: t for t in info['topics']}
    assert topics['/axis1/valve_command']['message_count'] == 4
    default, = topics['/axis1/valve_command']['qos']
    assert default == {'history': 'keep_last', 'depth': 10, 'reliability': 'reliable',
                       'durability': 'volatile', 'liveliness': 'automatic',
                       'deadline': 9223372036854775807, 'lifespan': 9223372036854775807,
                       'liveliness_lease_duration': 9223372036854775807, 'avoid': False}
    first, second = topics['/axis1/load_pressure']['qos']
    assert (first['depth'], first['reliability'], first['deadline']) == (5, 'best_effort',
                                                                          2 * NS + 7)
    assert (second['history'], second['liveliness'], second['lifespan']) == (
        'keep_all', 'manual_by_topic', 500)
    assert topics['/axis1/load_pressure']['hash'] == rb.type_hash('sensor_msgs/FluidPressure')


def test_mcap_record_is_the_bare_bag_metadata_node(tmp_path):
    path = tmp_path / 'run.mcap'
    _write(path)
    record, _ = _record(path)
    text = record['serialized_metadata']
    # update_metadata writes YAML::Dump(encode(metadata)): the node itself, version first.
    assert text.startswith('version: 9\nstorage_identifier: mcap\n')
    assert 'rosbag2_bagfile_information' not in text
    _check_decoded(_decode_bag_metadata(yaml.compose(text)), 'run.mcap')


def test_key_order_is_the_encoders(tmp_path):
    path = tmp_path / 'run.mcap'
    _write(path)
    info = yaml.safe_load(_record(path)[0]['serialized_metadata'])
    # yaml-cpp keeps insertion order: the order of the node["..."] = lines in encode().
    assert list(info) == ['version', 'storage_identifier', 'duration', 'starting_time',
                          'message_count', 'topics_with_message_count', 'compression_format',
                          'compression_mode', 'relative_file_paths', 'files', 'custom_data',
                          'ros_distro']
    topic = info['topics_with_message_count'][0]
    assert list(topic) == ['topic_metadata', 'message_count']
    assert list(topic['topic_metadata']) == ['name', 'type', 'serialization_format',
                                             'offered_qos_profiles', 'type_description_hash']
    assert list(topic['topic_metadata']['offered_qos_profiles'][0]) == [
        'history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
        'liveliness_lease_duration', 'avoid_ros_namespace_conventions']
    assert list(info['files'][0]) == ['path', 'starting_time', 'duration', 'message_count']


def test_metadata_yaml_wraps_the_same_node(tmp_path):
    folder = tmp_path / 'bag1'
    _write(folder)
    text = (folder / 'metadata.yaml').read_text()
    root = yaml.compose(text)
    # MetadataIo::read_metadata: yaml_file["rosbag2_bagfile_information"].as<BagMetadata>().
    _check_decoded(_decode_bag_metadata(_key(root, 'rosbag2_bagfile_information')),
                   'bag1_0.mcap')
    record, _ = _record(folder / 'bag1_0.mcap')
    assert yaml.safe_load(text) == {
        'rosbag2_bagfile_information': yaml.safe_load(record['serialized_metadata'])}


def test_channel_metadata_keeps_the_string_form(tmp_path):
    path = tmp_path / 'run.mcap'
    two = _write(path)
    _, channels = _record(path)
    # read_metadata: to_rclcpp_qos_vector(channel.metadata["offered_qos_profiles"], 9).
    assert channels['/axis1/load_pressure']['offered_qos_profiles'] == two
    got = _qos_vector(yaml.compose(channels['/axis1/load_pressure']['offered_qos_profiles']))
    assert [q['reliability'] for q in got] == ['best_effort', 'reliable']
    default = _qos_vector(yaml.compose(channels['/axis1/valve_command']['offered_qos_profiles']))
    assert default[0]['depth'] == 10


def test_transcription_rejects_what_jazzy_rejects(tmp_path):
    """The checks above can fail: a wrapped metadata map and QoS profiles as text are refused."""
    path = tmp_path / 'run.mcap'
    _write(path)
    info = yaml.safe_load(_record(path)[0]['serialized_metadata'])
    wrapped = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
    with pytest.raises(Rejected, match='first invalid key: "version"'):
        _decode_bag_metadata(yaml.compose(wrapped))
    for topic in info['topics_with_message_count']:
        meta = topic['topic_metadata']
        meta['offered_qos_profiles'] = yaml.safe_dump(meta['offered_qos_profiles'])
    with pytest.raises(Rejected, match='sequence wanted'):
        _decode_bag_metadata(yaml.compose(yaml.safe_dump(info)))


def test_bad_qos_text_fails_at_the_first_write(tmp_path):
    with rb.BagWriter(tmp_path / 'x.mcap') as bag:
        with pytest.raises(rb.BagError, match='sequence of QoS maps'):
            bag.write_raw('u', 'std_msgs/msg/Float64', b'\0\1\0\0' + bytes(8), 1,
                          qos_yaml='reliable')
        bag.write_raw('v', 'std_msgs/msg/Float64', b'\0\1\0\0' + bytes(8), 1, qos_yaml='')
    assert rb.bag_topics(tmp_path / 'x.mcap')['/v'] == ('std_msgs/msg/Float64', 1)
