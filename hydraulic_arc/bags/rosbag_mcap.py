"""One bag format for the project: MCAP, profile ``ros2``, as rosbag2 (Jazzy) writes it.

Everything the package records (offline simulations, the live recorder node) goes through
:class:`BagWriter`, so a bag from a laptop and a bag from the rig open the same way in
``ros2 bag``, Foxglove and PlotJuggler, and :func:`read_bag` (decoded) and
:func:`read_bag_raw` (CDR bytes as recorded) read both.

What "as rosbag2 writes it" means here (rosbag2_storage_mcap, Jazzy):

* header profile ``ros2``; schema encoding ``ros2msg``; message encoding ``cdr``;
* schema name ``pkg/msg/Type``; schema data is the ``.msg`` file text, comments and all,
  followed by each dependency (sorted by name, depth first, each once) as
  ``\\n`` + 80 ``=`` + ``\\nMSG: pkg/Type\\n`` + its ``.msg`` text;
* channel topic is the fully-resolved name (``/angle``); channel metadata has
  ``offered_qos_profiles`` (the YAML of metadata version 9) and ``topic_type_hash``
  (``RIHS01_...``);
* a Metadata record named ``rosbag2`` whose ``serialized_metadata`` is the ``BagMetadata``
  YAML node itself (``version: 9`` first, no ``rosbag2_bagfile_information:`` wrapper, which
  only ``metadata.yaml`` has), ``ros_distro: jazzy``, file paths relative (the file name), and
  ``offered_qos_profiles`` a sequence of QoS maps (the channel metadata keeps the text form).

The ``.msg`` texts and schema strings are :mod:`hydraulic_arc.bags.msgdefs`'s (installed ROS
where there is one, else vendored copies), so the module needs neither rclpy nor a ROS
install. CDR itself (encoding, parsing, checks) is :mod:`hydraulic_arc.bags.wire`'s; its bytes
equal ``rclpy.serialization.serialize_message`` (tested). Both import ``msgdefs``, neither
imports the other's importer: this module imports ``wire``, ``wire`` never imports it.
"""

from __future__ import annotations

import heapq
import os
import pathlib
import warnings
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer
from mcap_ros2 import __version__ as _MCAP_ROS2_VERSION
from mcap_ros2.decoder import DecoderFactory
import yaml

from hydraulic_arc.bags.msgdefs import (  # noqa: F401 - re-exported: callers use them from here
    _VENDORED_MSG, MESSAGE_ENCODING, SCHEMA_ENCODING, VENDORED_MSG_DIR, _installed_file,
    message_definition, normalize_type, to_plain, type_hash)
from hydraulic_arc.bags.wire import encode  # noqa: F401 - the bag writers' name for it
from hydraulic_arc.core.errors import BagError

PROFILE = 'ros2'
ROS_DISTRO = 'jazzy'
# rosbag2 Jazzy writes bag metadata version 9 (QoS policies as strings).
METADATA_VERSION = 9
LIBRARY = f'hydraulic_arc rosbag_mcap; mcap-ros2-support {_MCAP_ROS2_VERSION}'
DEFAULT_CHUNK_SIZE = 1024 * 1024

# Types the package writes, with their topic (relative names; the writer resolves them).
TOPIC_TYPES: Dict[str, str] = {
    'angle': 'sensor_msgs/msg/JointState',
    'velocity': 'sensor_msgs/msg/JointState',
    'load_pressure': 'sensor_msgs/msg/FluidPressure',
    'valve_command': 'std_msgs/msg/Float64',
    'controller_state': 'sensor_msgs/msg/JointState',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
}


class TruncatedBagWarning(UserWarning):
    """A bag had no readable summary (e.g. its writer was killed); read up to the damage."""




# rmw's RMW_DURATION_INFINITE, {9223372036 s, 854775807 ns}, as rosbag2 writes it.
_INFINITE_NS = 9223372036854775807


def _policy_name(value: Any) -> str:
    """Return an rmw policy string (``keep_last``) for an rclpy enum, a string or None."""
    if value is None:
        return 'unknown'
    name = getattr(value, 'name', value)
    return str(name).lower()


def _duration_ns(value: Any) -> int:
    """Return nanoseconds for an rclpy Duration, an int of ns, or None (infinite)."""
    if value is None:
        return _INFINITE_NS
    return int(getattr(value, 'nanoseconds', value))


def qos_profiles_yaml(profiles: Optional[Sequence[Any]] = None) -> str:
    """
    Serialize offered QoS profiles as rosbag2 Jazzy stores them in ``offered_qos_profiles``.

    The text is what yaml-cpp's ``YAML::Dump`` writes for metadata version 9: a block list,
    policies as rmw strings, durations as ``sec``/``nsec``, no trailing newline.

    :param profiles: rclpy ``QoSProfile`` objects (e.g. from ``get_publishers_info_by_topic``)
        or dicts with the same keys; ``None`` means one profile: keep_last 10, reliable,
        volatile, infinite durations, automatic liveliness (what the package's nodes offer).
    :return: The YAML text; ``'[]'`` for an empty list.
    """
    if profiles is None:
        profiles = [{'history': 'keep_last', 'depth': 10, 'reliability': 'reliable',
                     'durability': 'volatile', 'liveliness': 'automatic'}]
    if len(profiles) == 0:
        return '[]'

    def get(profile: Any, key: str) -> Any:
        if isinstance(profile, dict):
            return profile.get(key)
        return getattr(profile, key, None)

    blocks = []
    for profile in profiles:
        lines = [f'- history: {_policy_name(get(profile, "history"))}',
                 f'  depth: {int(get(profile, "depth") or 0)}',
                 f'  reliability: {_policy_name(get(profile, "reliability"))}',
                 f'  durability: {_policy_name(get(profile, "durability"))}']
        for key in ('deadline', 'lifespan', 'liveliness', 'liveliness_lease_duration'):
            if key == 'liveliness':
                lines.append(f'  liveliness: {_policy_name(get(profile, key))}')
                continue
            sec, nsec = divmod(_duration_ns(get(profile, key)), 1_000_000_000)
            lines += [f'  {key}:', f'    sec: {sec}', f'    nsec: {nsec}']
        avoid = bool(get(profile, 'avoid_ros_namespace_conventions'))
        lines.append(f'  avoid_ros_namespace_conventions: {"true" if avoid else "false"}')
        blocks.append('\n'.join(lines))
    return '\n'.join(blocks)


def qos_profiles_list(qos_yaml: str) -> List[Dict[str, Any]]:
    """
    Return channel-metadata QoS text as the sequence of maps that metadata version 9 holds.

    rosbag2 Jazzy keeps ``offered_qos_profiles`` as YAML *text* in the MCAP channel metadata
    (``serialize_rclcpp_qos_vector``) but as a YAML *sequence* in the bag metadata
    (``convert<std::vector<rclcpp::QoS>>::encode``); its decoder rejects a string there.

    :param qos_yaml: Text from :func:`qos_profiles_yaml` (``''`` reads as no profiles).
    :return: One dict per profile.
    :raises BagError: if the text is not a YAML sequence of maps.
    """
    try:
        profiles = yaml.safe_load(qos_yaml) if qos_yaml else []
    except yaml.YAMLError as err:
        raise BagError(f'offered_qos_profiles is not YAML: {err}') from None
    profiles = [] if profiles is None else profiles
    if not isinstance(profiles, list) or not all(isinstance(p, dict) for p in profiles):
        raise BagError(f'offered_qos_profiles is not a sequence of QoS maps: {qos_yaml!r}')
    return profiles


def resolve_topic(topic: str, namespace: str = '/') -> str:
    """
    Return the fully-resolved topic name that rosbag2 stores (leading ``/``).

    :param topic: A relative (``angle``) or absolute (``/clock``) topic name.
    :param namespace: The namespace relative names resolve in, e.g. ``/axis1``.
    :return: The absolute name, e.g. ``/axis1/angle``.
    :raises BagError: if the name is empty or uses ``~`` (private names need a node).
    """
    if not topic or topic.startswith('~'):
        raise BagError(f'cannot resolve topic name {topic!r} without a node')
    if topic.startswith('/'):
        return topic
    namespace = '/' + namespace.strip('/')
    return namespace.rstrip('/') + '/' + topic


# ---------------------------------------------------------------------------------------------
# Messages as plain dicts (the shape mcap_ros2 encodes and rclpy messages convert to).

def time_msg(stamp_ns: int) -> Dict[str, int]:
    """
    Return a builtin_interfaces/msg/Time dict.

    :param stamp_ns: Time in integer nanoseconds.
    :return: ``{'sec': ..., 'nanosec': ...}``, nanosec in [0, 1e9) as ROS requires.
    """
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {'sec': sec, 'nanosec': nanosec}


def header(stamp_ns: int, frame_id: str = '') -> Dict[str, Any]:
    """
    Return a std_msgs/msg/Header dict.

    :param stamp_ns: Stamp in integer nanoseconds.
    :param frame_id: Frame name.
    :return: The header dict.
    """
    return {'stamp': time_msg(stamp_ns), 'frame_id': str(frame_id)}


def _floats(values: Iterable[Any]) -> List[float]:
    """Return a list of Python floats (numpy arrays and scalars included)."""
    return [float(v) for v in values]


def joint_state(stamp_ns: int, name: Sequence[str] = (), position: Iterable[float] = (),
                velocity: Iterable[float] = (), effort: Iterable[float] = (),
                frame_id: str = '') -> Dict[str, Any]:
    """
    Return a sensor_msgs/msg/JointState dict.

    :param stamp_ns: ``header.stamp`` in integer nanoseconds (the sample time).
    :param name: Joint (or signal) names.
    :param position: Positions (rad); ``angle`` uses ``position[0]``.
    :param velocity: Velocities (rad/s); ``velocity`` uses ``velocity[0]``.
    :param effort: Efforts (N·m).
    :param frame_id: ``header.frame_id``.
    :return: The message dict.
    """
    return {'header': header(stamp_ns, frame_id), 'name': [str(n) for n in name],
            'position': _floats(position), 'velocity': _floats(velocity),
            'effort': _floats(effort)}


def named_vector(stamp_ns: int, values: Dict[str, float]) -> Dict[str, Any]:
    """
    Return a JointState used as a stamped named vector (the ``controller_state`` topic).

    :param stamp_ns: Sample time in integer nanoseconds.
    :param values: Signal name to value, in the order to publish.
    :return: A JointState dict with ``name[]`` = signal names and ``position[]`` = values.
    """
    return joint_state(stamp_ns, name=list(values), position=list(values.values()))


def fluid_pressure(stamp_ns: int, pa: float, variance: float = 0.0,
                   frame_id: str = '') -> Dict[str, Any]:
    """
    Return a sensor_msgs/msg/FluidPressure dict.

    :param stamp_ns: Sample time in integer nanoseconds.
    :param pa: Pressure in Pa; signed for the load pressure P_L = P1 − P2.
    :param variance: Variance (Pa²), 0 for unknown.
    :param frame_id: ``header.frame_id``.
    :return: The message dict.
    """
    return {'header': header(stamp_ns, frame_id), 'fluid_pressure': float(pa),
            'variance': float(variance)}


def float64(value: float) -> Dict[str, float]:
    """
    Return a std_msgs/msg/Float64 dict.

    :param value: The value (e.g. valve command in V).
    :return: ``{'data': value}``.
    """
    return {'data': float(value)}


def clock(stamp_ns: int) -> Dict[str, Any]:
    """
    Return a rosgraph_msgs/msg/Clock dict.

    :param stamp_ns: Clock time in integer nanoseconds.
    :return: ``{'clock': Time}``.
    """
    return {'clock': time_msg(stamp_ns)}


# diagnostic_msgs/msg/DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3


def diagnostic_status(name: str, level: int, message: str, hardware_id: str = '',
                      values: Any = ()) -> Dict[str, Any]:
    """
    Return a diagnostic_msgs/msg/DiagnosticStatus dict.

    :param name: Component name, e.g. ``controller_node: loop``.
    :param level: ``OK``, ``WARN``, ``ERROR`` or ``STALE``.
    :param message: Human-readable summary.
    :param hardware_id: Hardware identifier.
    :param values: A mapping or (key, value) pairs; values are converted to strings.
    :return: The status dict.
    """
    pairs = values.items() if isinstance(values, dict) else values
    return {'level': int(level), 'name': str(name), 'message': str(message),
            'hardware_id': str(hardware_id),
            'values': [{'key': str(k), 'value': str(v)} for k, v in pairs]}


def diagnostic_array(stamp_ns: int, statuses: Iterable[Dict[str, Any]]) -> Dict[str, Any]:
    """
    Return a diagnostic_msgs/msg/DiagnosticArray dict.

    :param stamp_ns: Stamp in integer nanoseconds.
    :param statuses: Status dicts from :func:`diagnostic_status`.
    :return: The array dict.
    """
    return {'header': header(stamp_ns), 'status': list(statuses)}


# ---------------------------------------------------------------------------------------------
# Writing

_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE, '': CompressionType.NONE}


class _DirectFile:
    """A write-only file with no user-space buffer.

    The mcap Writer hands over whole chunks; writing each straight to the OS means that
    after a SIGKILL the file holds every completed chunk, which :func:`read_bag` recovers.
    """

    def __init__(self, path: pathlib.Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def check_output(path: 'os.PathLike[str] | str') -> None:
    """
    Check now that :class:`BagWriter` can create ``path``, so a long run does not fail at its end.

    :param path: ``*.mcap`` file or a bag folder to create.
    :raises BagError: if the folder it goes in is missing or not writable, a bag folder
        already exists, or an ``.mcap`` path is a folder.
    """
    path = pathlib.Path(path)
    parent = path.parent
    if not parent.is_dir():
        raise BagError(f'cannot create bag {path}: folder {parent} does not exist')
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BagError(f'cannot create bag {path}: folder {parent} is not writable')
    if path.suffix == '.mcap' and path.is_dir():
        raise BagError(f'cannot create bag {path}: it is a folder')
    if path.suffix != '.mcap' and path.exists():
        raise BagError(f'cannot create bag folder {path}: it already exists')


class BagWriter:
    """
    Write an MCAP bag as rosbag2 (Jazzy) does; use as a context manager.

    ``path`` ending in ``.mcap`` writes that one file. Any other path is a rosbag2 bag folder
    (created; it must not exist yet) holding ``<name>_0.mcap`` and, on close,
    ``metadata.yaml``, so ``ros2 bag info/play`` take it on a rig.

    Schemas and channels are registered on the first message of each type and topic.
    """

    def __init__(self, path: 'os.PathLike[str] | str', chunk_size: int = DEFAULT_CHUNK_SIZE,
                 compression: str = 'zstd', namespace: str = '/',
                 use_installed_definitions: bool = True) -> None:
        """
        Create the bag file now, so that a bad path fails here and not at the first write.

        :param path: ``*.mcap`` file, or a bag folder to create.
        :param chunk_size: Target uncompressed chunk size in bytes; smaller chunks lose less
            data when the writer is killed.
        :param compression: ``'zstd'``, ``'lz4'`` or ``'none'``.
        :param namespace: Namespace that relative topic names resolve in.
        :param use_installed_definitions: see :func:`message_definition`.
        :raises BagError: if the file cannot be created or an argument is invalid.
        """
        if compression not in _COMPRESSION:
            raise BagError(f'unknown compression {compression!r} (use zstd, lz4 or none)')
        if int(chunk_size) <= 0:
            raise BagError(f'chunk_size must be positive, got {chunk_size}')
        self.path = pathlib.Path(path)
        self.namespace = namespace
        self._use_installed = use_installed_definitions
        self._folder: Optional[pathlib.Path] = None
        try:
            if self.path.suffix == '.mcap':
                self.file_path = self.path
            else:
                if self.path.exists():
                    raise BagError(f'cannot create bag folder {self.path}: it already exists')
                self.path.mkdir(parents=False)
                self._folder = self.path
                self.file_path = self.path / f'{self.path.name}_0.mcap'
            self._file = _DirectFile(self.file_path)
        except OSError as err:
            raise BagError(f'cannot create bag {self.path}: {err.strerror or err}') from None
        self._writer = Writer(self._file, chunk_size=int(chunk_size),
                              compression=_COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: Dict[str, int] = {}
        self._channels: Dict[str, Tuple[int, str]] = {}
        #: (topic as given, type as given) → (channel id, resolved topic): write_raw's
        #: per-message lookup without resolving and normalising names again.
        self._known: Dict[Tuple[str, str], Tuple[int, str]] = {}
        self._topic_meta: Dict[str, Dict[str, Any]] = {}
        self._counts: Dict[str, int] = {}
        self._start_ns: Optional[int] = None
        self._end_ns: Optional[int] = None
        self._closed = False

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc: Any) -> None:
        # Close even on an exception: what was written stays readable.
        self.close()

    @property
    def message_count(self) -> int:
        """Return the number of messages written so far."""
        return sum(self._counts.values())

    @property
    def counts(self) -> Dict[str, int]:
        """Return the number of messages written so far per resolved topic (a copy)."""
        return dict(self._counts)

    @property
    def file_size(self) -> int:
        """Return the bytes in the file so far: what rosbag2's ``get_bagfile_size`` reads.

        The mcap writer hands the file whole chunks, so this grows at chunk boundaries (and
        at :meth:`flush`), as the data sink of rosbag2_storage_mcap does.
        """
        return self._file.tell()

    def _io_error(self, err: OSError) -> BagError:
        return BagError(f'cannot write to bag {self.path}: {err.strerror or err}')

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'bag {self.path} is closed')

    def _note_times(self, low: int, high: int) -> None:
        """Widen the bag's time span (for the rosbag2 metadata) to [low, high] ns."""
        self._start_ns = low if self._start_ns is None else min(self._start_ns, low)
        self._end_ns = high if self._end_ns is None else max(self._end_ns, high)

    def _channel(self, topic: str, msg_type: str, qos_yaml: Optional[str],
                 topic_type_hash: Optional[str]) -> Tuple[int, str]:
        """Return (channel id, resolved topic), registering schema and channel on first use."""
        name = resolve_topic(topic, self.namespace)
        full_type = normalize_type(msg_type)
        known = self._channels.get(name)
        if known is not None:
            if known[1] != full_type:
                raise BagError(f'topic {name} is {known[1]}, cannot write {full_type} to it')
            return known[0], name
        schema_id = self._schemas.get(full_type)
        if schema_id is None:
            text = message_definition(full_type, self._use_installed)
            schema_id = self._writer.register_schema(full_type, SCHEMA_ENCODING,
                                                     text.encode('utf-8'))
            self._schemas[full_type] = schema_id
        qos = qos_profiles_yaml() if qos_yaml is None else qos_yaml
        profiles = qos_profiles_list(qos)  # checked now, not when close() needs it
        type_hash_text = type_hash(full_type) if topic_type_hash is None else topic_type_hash
        channel_id = self._writer.register_channel(
            name, MESSAGE_ENCODING, schema_id,
            {'offered_qos_profiles': qos, 'topic_type_hash': type_hash_text})
        self._channels[name] = (channel_id, full_type)
        self._topic_meta[name] = {'type': full_type, 'qos': profiles, 'hash': type_hash_text}
        self._counts[name] = 0
        return channel_id, name

    def write(self, topic: str, msg_type: str, msg: Any, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """
        Encode a message to CDR and write it.

        :param topic: Topic name, relative (resolved in ``namespace``) or absolute.
        :param msg_type: ``pkg/msg/Type``.
        :param msg: A dict from the helpers above, or an rclpy message.
        :param log_time_ns: Receive / log time in integer nanoseconds.
        :param publish_time_ns: Publish time; defaults to ``log_time_ns``.
        :raises BagError: if the writer is closed or the message does not fit its type.
        """
        data = encode(msg_type, msg, self._use_installed)
        self.write_raw(topic, msg_type, data, log_time_ns, publish_time_ns)

    def write_raw(self, topic: str, msg_type: str, cdr_bytes: bytes, log_time_ns: int,
                  publish_time_ns: Optional[int] = None, qos_yaml: Optional[str] = None,
                  topic_type_hash: Optional[str] = None) -> None:
        """
        Write already-serialized CDR bytes as received (the live recorder's path).

        :param topic: Topic name, relative or absolute.
        :param msg_type: ``pkg/msg/Type``.
        :param cdr_bytes: The serialized message (e.g. from a ``raw=True`` subscription).
        :param log_time_ns: Receive time in integer nanoseconds.
        :param publish_time_ns: Publish time; defaults to ``log_time_ns``.
        :param qos_yaml: ``offered_qos_profiles`` for the channel, used on the topic's first
            message (see :func:`qos_profiles_yaml`); default: the package's publisher QoS.
        :param topic_type_hash: ``topic_type_hash`` for the channel; default: the type's hash.
        :raises BagError: if the writer is closed or the topic's type changes.
        """
        self._check_open()
        log_time = int(log_time_ns)
        if log_time < 0:
            raise BagError(f'negative log time {log_time} on {topic}')
        known = self._known.get((topic, msg_type))
        if known is None:   # first message of this (topic, type): checked and registered
            known = self._known[(topic, msg_type)] = self._channel(topic, msg_type, qos_yaml,
                                                                   topic_type_hash)
        channel_id, name = known
        sequence = self._counts[name]
        publish_time = log_time if publish_time_ns is None else int(publish_time_ns)
        try:
            self._writer.add_message(channel_id, log_time, bytes(cdr_bytes), publish_time,
                                     sequence)
        except OSError as err:
            raise self._io_error(err) from None
        self._counts[name] = sequence + 1
        self._note_times(log_time, log_time)

    def write_interleaved(self, topics: Sequence[Tuple[str, str]],
                          messages: Sequence[Sequence[bytes]], log_times: Sequence[int],
                          extra: Optional[Dict[int, Sequence[Tuple[str, str, bytes]]]] = None
                          ) -> None:
        """
        Write sample k of every stream at ``log_times[k]``, stream by stream, k by k.

        The bulk path of offline bags: the same records as :meth:`write_raw` with the
        default QoS and type hash, with the per-message checks done once per stream.

        :param topics: (topic, ``pkg/msg/Type``) per stream.
        :param messages: per stream, one CDR message per sample.
        :param log_times: (n,) log (= publish) times in integer nanoseconds.
        :param extra: sample index → (topic, type, CDR) written after that sample's
            messages (e.g. ``/diagnostics``), through :meth:`write_raw`.
        :raises BagError: if the writer is closed, the streams differ in length, a time is
            negative or the file cannot be written.
        """
        n = len(log_times)
        if any(len(m) != n for m in messages):
            raise BagError('write_interleaved: every stream needs one message per sample')
        if n == 0:
            return
        self._check_open()
        times = [int(t) for t in log_times]
        if min(times) < 0:
            raise BagError('negative log time')
        channels = []
        for topic, msg_type in topics:
            channel_id, name = self._channel(topic, msg_type, None, None)
            channels.append((channel_id, name, self._counts[name]))
        add = self._writer.add_message
        extra = extra or {}
        streams = [(cid, msgs, base) for (cid, _, base), msgs in zip(channels, messages)]
        k = -1
        try:
            for k in range(n):
                t = times[k]
                for cid, msgs, base in streams:
                    add(cid, t, msgs[k], t, base + k)
                if k in extra:
                    for topic, msg_type, data in extra[k]:
                        self.write_raw(topic, msg_type, data, t)
        except OSError as err:
            raise self._io_error(err) from None
        finally:
            done = k + 1
            for _, name, base in channels:
                self._counts[name] = base + done
        if done:
            self._note_times(min(times[:done]), max(times[:done]))

    def flush(self) -> None:
        """
        Write the open chunk to the file now (if it holds a message): what was written so far
        then survives a killed writer. Each call ends a chunk, so calling it often costs
        compression.

        :raises BagError: if the writer is closed or the file cannot be written.
        """
        self._check_open()
        flush = getattr(self._writer, 'flush', None)    # mcap >= 1.6
        try:
            if flush is not None:
                flush()
            else:   # older mcap: the same step, its (name-mangled) private method
                self._writer._Writer__finalize_chunk()
        except OSError as err:
            raise self._io_error(err) from None

    def add_metadata(self, name: str, data: Dict[str, Any]) -> None:
        """
        Write an MCAP Metadata record (outside the chunks, so it survives a killed writer).

        :param name: Record name, e.g. ``hydraulic_arc``; ``rosbag2`` is written on close.
        :param data: Keys and values, converted to strings.
        :raises BagError: if the writer is closed or the file cannot be written.
        """
        self._check_open()
        try:
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        except OSError as err:
            raise self._io_error(err) from None

    def metadata(self) -> Dict[str, Any]:
        """
        Return the bag's rosbag2 metadata, as Jazzy's ``convert<BagMetadata>::encode`` builds it.

        ``offered_qos_profiles`` is a sequence of QoS maps here (version 9; the channel
        metadata keeps the YAML text), and the file paths are relative to the bag folder:
        the file's name, also for a lone ``.mcap`` file (rosbag2's ``get_relative_file_path``).

        :return: The metadata dict, version 9, ``ros_distro: jazzy``; ``metadata.yaml`` holds
            it under ``rosbag2_bagfile_information``, the MCAP record ``rosbag2`` holds it bare.
        """
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        topics = [{'topic_metadata': {'name': name, 'type': meta['type'],
                                      'serialization_format': MESSAGE_ENCODING,
                                      'offered_qos_profiles': meta['qos'],
                                      'type_description_hash': meta['hash']},
                   'message_count': self._counts[name]}
                  for name, meta in self._topic_meta.items()]
        relative = self.file_path.name
        return {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': topics,
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [relative],
            'files': [{'path': relative,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.message_count}],
            'custom_data': {},
            'ros_distro': ROS_DISTRO,
        }

    def close(self, info: Optional[Dict[str, Any]] = None) -> None:
        """
        Write the ``rosbag2`` metadata record, summary and index, and close the file.

        :param info: the rosbag2 metadata to store in the record; None: this file's own
            (:meth:`metadata`). A split recording passes the whole bag's, as rosbag2's
            ``update_metadata`` does on each split.
        """
        if self._closed:
            return
        self._closed = True
        info = self.metadata() if info is None else info
        try:
            # MCAPStorage::update_metadata: the record holds the BagMetadata node itself;
            # Jazzy's reader decodes it directly, so a wrapper key would be rejected.
            self._writer.add_metadata(
                'rosbag2', {'serialized_metadata': yaml.safe_dump(info, sort_keys=False)})
            self._writer.finish()
        finally:
            self._file.close()
        if self._folder is not None:
            write_metadata_yaml(self._folder, info)


def write_metadata_yaml(folder: pathlib.Path, info: dict) -> None:
    """Write a rosbag2 folder's ``metadata.yaml`` (``MetadataIo::write_metadata``: the
    information wrapped in ``rosbag2_bagfile_information``).

    :raises BagError: one line, where the folder cannot be written.
    """
    text = yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False)
    try:
        (folder / 'metadata.yaml').write_text(text, encoding='utf-8')
    except OSError as err:
        raise BagError(f'cannot write {folder}/metadata.yaml: {err.strerror or err}') from None


# ---------------------------------------------------------------------------------------------
# Reading

def _split_order(path: pathlib.Path) -> Tuple[str, int, str]:
    """Sort key of a bag folder's files: ``NAME_<index>.mcap`` by index, others by name."""
    stem, _, index = path.stem.rpartition('_')
    if stem and index.isdigit():
        return stem, int(index), path.name
    return path.stem, -1, path.name


def bag_files(path: 'os.PathLike[str] | str') -> List[pathlib.Path]:
    """
    Return the MCAP files of a bag: the file itself, or those a bag folder lists.

    :param path: An ``.mcap`` file or a rosbag2 folder with ``metadata.yaml``.
    :return: The file paths, in the order ``metadata.yaml`` lists them.
    :raises BagError: if the path is neither.
    """
    path = pathlib.Path(path)
    if path.is_file():
        return [path]
    meta_file = path / 'metadata.yaml'
    if not path.is_dir():
        raise BagError(f'no bag at {path}')
    if not meta_file.is_file():
        # A split recording whose writer was killed has no metadata.yaml yet (rosbag2 writes
        # it on close): its files in split order, NAME_2 before NAME_10.
        found = sorted(path.glob('*.mcap'), key=_split_order)
        if found:
            return found
        raise BagError(f'{path} is a folder without metadata.yaml or .mcap files')
    try:
        info = yaml.safe_load(meta_file.read_text(encoding='utf-8'))
        info = info['rosbag2_bagfile_information']
    except (OSError, yaml.YAMLError, KeyError, TypeError) as err:
        raise BagError(f'cannot read {meta_file}: {err}') from None
    if info.get('storage_identifier', 'mcap') != 'mcap':
        raise BagError(f'{path} uses storage {info.get("storage_identifier")!r}, not mcap')
    files = [path / pathlib.Path(rel).name for rel in info.get('relative_file_paths', [])]
    missing = [str(f) for f in files if not f.is_file()]
    if missing or not files:
        raise BagError(f'{path}: metadata.yaml lists missing files {missing or "(none)"}')
    return files


def _scan_damaged(stream: Any, path: pathlib.Path) -> Tuple[
        Dict[int, Schema], Dict[int, Channel], List[Message], Optional[str]]:
    """Read records in file order until the first damaged one (no summary needed)."""
    schemas: Dict[int, Schema] = {}
    channels: Dict[int, Channel] = {}
    messages: List[Message] = []
    damage = None

    def take(record: Any) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            messages.append(record)

    stream.seek(0)
    reader = StreamReader(stream, emit_chunks=True)
    try:
        for record in reader.records:
            if isinstance(record, Chunk):
                # A chunk counts only when whole: breakup raises on a cut one.
                for inner in breakup_chunk(record):
                    take(inner)
            else:
                take(record)
    except Exception as err:  # noqa: BLE001 - any parse failure marks the end of good data
        damage = f'{type(err).__name__} near byte {stream.tell()}'
    return schemas, channels, messages, damage


def _open_summary(stream: Any, path: pathlib.Path) -> Tuple[Any, Any]:
    """Return (reader, summary) of an open MCAP file; summary None when the file has none."""
    try:
        reader = make_reader(stream)
    except (McapError, ValueError) as err:
        raise BagError(f'{path} is not an MCAP file: {err}') from None
    try:
        summary = reader.get_summary()
    except Exception:  # noqa: BLE001 - a cut file has no footer, any error means that
        summary = None
    return reader, summary


#: What :func:`read_bag_raw` yields: the mcap records (schema may be None), undecoded.
RawRecord = Tuple[Optional[Schema], Channel, Message]


def _iter_raw_file(path: pathlib.Path, wanted: Optional[Callable[[str], bool]],
                   log_time_order: bool) -> Iterator[RawRecord]:
    """Yield (schema, channel, message) of one MCAP file; a cut file up to the damage."""
    with open(path, 'rb') as stream:
        reader, summary = _open_summary(stream, path)
        if summary is not None:
            topics = None if wanted is None else [
                c.topic for c in summary.channels.values() if wanted(c.topic)]
            yield from reader.iter_messages(topics=topics, log_time_order=log_time_order)
            return
        schemas, channels, messages, damage = _scan_damaged(stream, path)
    if damage is not None:
        warnings.warn(f'{path}: bag was not closed (no summary); read {len(messages)} '
                      f'messages from the complete chunks, stopped at {damage}',
                      TruncatedBagWarning, stacklevel=4)
    order: Iterable[int] = range(len(messages))
    if log_time_order:
        order = sorted(order, key=lambda i: (messages[i].log_time, i))
    for i in order:
        message = messages[i]
        channel = channels.get(message.channel_id)
        if channel is not None and (wanted is None or wanted(channel.topic)):
            yield schemas.get(channel.schema_id), channel, message


def read_bag_raw(path: 'os.PathLike[str] | str', wanted: Optional[Callable[[str], bool]] = None,
                 log_time_order: bool = True) -> Iterator[RawRecord]:
    """
    Yield every message of a bag undecoded, as the mcap records ``(schema, channel, message)``.

    A file without a summary (its writer was killed) is read record by record up to the
    damage, with a :class:`TruncatedBagWarning`, instead of failing.

    :param path: An ``.mcap`` file or a rosbag2 bag folder (``metadata.yaml``).
    :param wanted: Keep only the fully-resolved topics for which this returns True;
        ``None`` keeps all.
    :param log_time_order: Log-time order across the bag's files; ``False`` gives each
        file's messages in file order, file after file (faster).
    :return: An iterator of ``(Schema or None, Channel, Message)``: ``channel.topic``,
        ``channel.metadata`` (``offered_qos_profiles``, ``topic_type_hash``),
        ``message.log_time``, ``message.publish_time`` and ``message.data`` (CDR).
    :raises BagError: if the path is not a bag.
    """
    iterators = [_iter_raw_file(f, wanted, log_time_order) for f in bag_files(path)]
    if len(iterators) == 1 or not log_time_order:
        for iterator in iterators:
            yield from iterator
    else:
        yield from heapq.merge(*iterators, key=lambda item: item[2].log_time)


def read_bag(path: 'os.PathLike[str] | str',
             topics: Optional[Iterable[str]] = None) -> Iterator[Tuple[str, int, Any]]:
    """
    Yield every message of a bag in log-time order, decoded.

    A file without a summary (its writer was killed) is read record by record up to the
    damage, with a :class:`TruncatedBagWarning`, instead of failing.

    :param path: An ``.mcap`` file or a rosbag2 bag folder (``metadata.yaml``).
    :param topics: Only these fully-resolved topic names; ``None`` for all.
    :return: An iterator of (topic, log_time_ns, message); messages are mcap_ros2 objects
        with the ROS field names as attributes.
    :raises BagError: if the path is not a bag.
    """
    wanted = None if topics is None else set(topics).__contains__
    factory = DecoderFactory()
    decoders: Dict[Tuple[str, int], Callable[[bytes], Any]] = {}
    for schema, channel, message in read_bag_raw(path, wanted):
        key = (channel.message_encoding, channel.schema_id)
        decoder = decoders.get(key)
        if decoder is None:
            decoder = factory.decoder_for(channel.message_encoding, schema)
            if decoder is None:
                raise BagError(f'{path}: cannot decode {channel.topic} '
                               f'({channel.message_encoding})')
            decoders[key] = decoder
        yield channel.topic, message.log_time, decoder(message.data)


def bag_topics(path: 'os.PathLike[str] | str') -> Dict[str, Tuple[str, int]]:
    """
    Return each topic's type and message count.

    :param path: An ``.mcap`` file or a rosbag2 bag folder.
    :return: ``{topic: (type, count)}``; topics with no messages are included with 0.
    :raises BagError: if the path is not a bag.
    """
    result: Dict[str, Tuple[str, int]] = {}
    for file_path in bag_files(path):
        with open(file_path, 'rb') as stream:
            _, summary = _open_summary(stream, file_path)
            if summary is not None and summary.statistics is not None:
                counts = summary.statistics.channel_message_counts
                for channel_id, channel in summary.channels.items():
                    schema = summary.schemas.get(channel.schema_id)
                    name = schema.name if schema is not None else ''
                    old = result.get(channel.topic, (name, 0))[1]
                    result[channel.topic] = (name, old + counts.get(channel_id, 0))
                continue
            schemas, channels, messages, damage = _scan_damaged(stream, file_path)
        if damage is not None:
            warnings.warn(f'{file_path}: bag was not closed (no summary); counted '
                          f'{len(messages)} messages up to {damage}', TruncatedBagWarning,
                          stacklevel=2)
        per_channel: Dict[int, int] = {}
        for message in messages:
            per_channel[message.channel_id] = per_channel.get(message.channel_id, 0) + 1
        for channel_id, channel in channels.items():
            schema = schemas.get(channel.schema_id)
            name = schema.name if schema is not None else ''
            old = result.get(channel.topic, (name, 0))[1]
            result[channel.topic] = (name, old + per_channel.get(channel_id, 0))
    return result
