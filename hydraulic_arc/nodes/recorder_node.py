"""Record the axis topics into one MCAP bag per run: ``ros2 run hydraulic_arc recorder_node``.

Raw subscriptions (``raw=True``): the bag stores the CDR bytes exactly as DDS delivered
them, through :meth:`hydraulic_arc.bags.rosbag_mcap.BagWriter.write_raw`, with each topic's
offered QoS and type hash in its channel metadata as rosbag2 does. QoS: reliable,
keep-last ``queue_depth`` (10000 = 2 s at 5 kHz per topic). The data path does not go
through the executor: a thread of its own (:class:`TakeThread`) waits on the data
subscriptions, takes all that is queued on every one of them, writes it, and sleeps
``batch_period_s`` before it waits again (~8 messages per wake-up at 1 kHz instead of one);
the log time of each message is still its DDS receive time. The executor keeps the timers,
the parameter query and /diagnostics. (rclpy's executor rebuilds its wait set for every
message: at 1 kHz that alone would take most of a core.)

Nothing lost: SIGINT and SIGTERM close the file (summary and index). After a SIGKILL the
file lacks its summary; every completed chunk is still readable
(:func:`hydraulic_arc.bags.rosbag_mcap.read_bag` warns and reads up to the damage), so at most
the open chunk is lost. The open chunk is ended (written) before every /diagnostics status,
once a second, so the counts published there are always in the file and a SIGKILL loses at
most the last second, or one chunk (``chunk_size``, uncompressed) if that fills sooner.
Messages are written in the order they are taken, topic by topic in batches (not sample by
sample), so one chunk can hold ~700 messages of one topic: the bound is in time, not
samples. An unwritable folder or a full disk is a one-line error at start (exit status 1);
a write that fails later stops the recorder with what was written kept.

Split, snapshot, traces (docs/recording.md): ``max_bag_size``/``max_bag_duration`` or
``~/split_bagfile`` split the recording into a rosbag2 folder as rosbag2 does
(:mod:`hydraulic_arc.bags.split`); ``snapshot_duration_s`` > 0 writes nothing until
``~/snapshot`` writes the newest seconds; ``trace_on_fault`` writes a trace bag around each
newly latched fault (:mod:`hydraulic_arc.bags.trace`). Both cut from a ring buffer
(:mod:`hydraulic_arc.bags.ring`) that the data thread appends to once per round and that
only the trace writer's thread or the snapshot service turns into files.

Per topic the node counts messages and, on the stamped sensor topics, samples missing
between consecutive header stamps at the configured ``sample_period_s`` (the controller's:
the launch files pass the same value); both go into a log line at close and on /diagnostics.
A gap there is a sample missing from the stream, not necessarily one the recorder lost: a
driver that falls behind and publishes one sample for several periods (wall stamps) leaves
the same gap. What the recorder lost is the driver's published count minus the bag's
(``python -m hydraulic_arc rigcheck`` reports both; docs/rig-load.md).

What the controller consumes, as it consumed it: ``topics`` names the controller's inputs
(relative names) and the recorder is given the controller's remappings, so it subscribes to
what the controller subscribes to. A driver topic remapped to two inputs (``angle`` and
``velocity`` both to ``joint_states``) is recorded once; the bag's ``hydraulic_arc`` record
maps each input to the topic recorded for it (``inputs``, YAML), which ``analyze`` applies.

Provenance (docs/recording.md): the ``hydraulic_arc`` record is written at start (source,
namespace, inputs) and again, complete, once the controller node ``controller_node`` (a
relative name) has answered a parameter query: controller, scenario, sample period,
version, ``params`` (every ``control.*`` and ``safety.*`` value) and ``node_params`` (every
parameter of the controller). Readers take the last record of the name. Changes made at run
time arrive on ``/parameter_events``, which is recorded.
"""

from __future__ import annotations

import dataclasses
import datetime
import importlib
import pathlib
import shutil
import threading
import time
from contextlib import ExitStack
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.srv import GetParameters, ListParameters
import rclpy
from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger
import yaml

from hydraulic_arc import __version__
from hydraulic_arc.bags import recording
from hydraulic_arc.bags import rosbag_mcap as rb
from hydraulic_arc.bags.recording import RECORDER_TOPICS as DEFAULT_TOPICS
from hydraulic_arc.bags.ring import Record, RingBuffer
from hydraulic_arc.bags.split import SplitBagWriter, check_split_options
from hydraulic_arc.bags.trace import FaultWatch, TraceWriter, free_path
from hydraulic_arc.bags.wire import header_stamp_ns
from hydraulic_arc.core.params import ConfigError, Params, RealtimeOptions, spec
from hydraulic_arc.nodes.common import dataclass_from_node, declare_dataclass, warn_undeclared
from hydraulic_arc.nodes.realtime import apply_realtime

#: Inputs whose header stamp is checked for gaps.
STAMPED = ('angle', 'velocity', 'load_pressure', 'pressure_a', 'pressure_b',
           'controller_state')
#: Inputs that ``sensor_qos`` applies to (a driver's topics).
SENSORS = ('angle', 'velocity', 'load_pressure', 'pressure_a', 'pressure_b')


@dataclasses.dataclass(frozen=True)
class RecorderOptions(Params):
    """Parameters of recorder_node (all read-only: they fix the bag at start)."""

    output_dir: str = spec('.', '', 'Folder for the bag (must exist and be writable).',
                           read_only=True)
    file_name: str = spec('', '', 'Bag file name; empty: hydraulic_arc_YYYYmmdd_HHMMSS.mcap.',
                          read_only=True)
    chunk_size: int = spec(rb.DEFAULT_CHUNK_SIZE, 'B', 'MCAP chunk size (uncompressed); at '
                           'most one chunk is lost on SIGKILL.', 4096, 1 << 30, read_only=True)
    compression: str = spec('zstd', '', 'Chunk compression.', choices=('zstd', 'lz4', 'none'),
                            read_only=True)
    topics: tuple[str, ...] = spec(DEFAULT_TOPICS, '', 'Topics to record (relative names '
                                   'resolve in the node namespace and follow remappings); '
                                   'NAME:pkg/msg/Type for topics of other types. /clock is '
                                   'added when use_sim_time is true.', read_only=True)
    queue_depth: int = spec(10000, '', 'Subscription queue depth per topic (keep last).',
                            1, 1000000, read_only=True)
    sample_period_s: float = spec(0.0002, 's', 'Sample period of the stamped topics, for gap '
                                  'counting (the controller\'s control.sample_period_s).',
                                  1e-6, 1.0, read_only=True)
    min_free_mb: int = spec(64, 'MiB', 'Refuse to start with less free disk space than this.',
                            0, 1 << 30, read_only=True)
    sensor_qos: str = spec('reliable', '', 'Subscriptions to the sensor inputs: reliable, or '
                           'best_effort (matches a best-effort driver).',
                           choices=('reliable', 'best_effort'), read_only=True)
    controller_node: str = spec('controller_node', '', 'Node whose parameters are the bag\'s '
                                'provenance (relative: in this namespace); empty: none.',
                                read_only=True)
    batch_period_s: float = spec(0.002, 's', 'After each batch the data thread sleeps this '
                                 'long before it waits for the next message (fewer wake-ups; '
                                 'queue_depth must hold this much; each message keeps its '
                                 'DDS receive time); 0: it waits again at once.',
                                 0.0, 0.1, read_only=True)
    thread_priority: int = spec(0, '', 'SCHED_FIFO priority (1-99) of the recorder, every '
                                'thread (its data thread and the middleware\'s); below the '
                                'controller\'s and the driver\'s on a rig, above the rest, so '
                                'that a busy machine does not starve it into losing messages; '
                                '0: the normal scheduler. Needs CAP_SYS_NICE (docs/realtime.md).',
                                0, 99, read_only=True)
    max_bag_size: int = spec(0, 'B', 'Split the recording into a new file once the current '
                             'one holds this many bytes (rosbag2\'s rule: at a chunk '
                             'boundary; at least 1024, the MCAP storage\'s minimum); 0: no '
                             'split by size. A split recording is a rosbag2 folder.',
                             0, None, read_only=True)
    max_bag_duration: int = spec(0, 's', 'Split the recording into a new file once a message '
                                 'comes more than this long after the current file\'s first '
                                 '(rosbag2\'s rule); 0: no split by duration.',
                                 0, None, read_only=True)
    snapshot_duration_s: float = spec(0.0, 's', 'Snapshot mode when > 0: keep the last this '
                                      'many seconds of every topic in memory and write no bag '
                                      'until ~/snapshot is called; 0: record to the bag.',
                                      0.0, 3600.0, read_only=True)
    buffer_max_bytes: int = spec(256 * 2 ** 20, 'B', 'Most memory the ring buffer of snapshot '
                                 'mode and fault traces holds (each message counts its CDR '
                                 'bytes + 192); the oldest messages go first when it is '
                                 'full.', 1 << 20, None, read_only=True)
    trace_on_fault: bool = spec(False, '', 'On each newly latched fault in controller_state, '
                                'write a trace bag of trace_before_s before and trace_after_s '
                                'after it beside the run\'s bags (rig.launch.py: true).',
                                read_only=True)
    trace_before_s: float = spec(5.0, 's', 'Log time a fault trace holds before the first '
                                 'fault.', 0.0, 600.0, read_only=True)
    trace_after_s: float = spec(1.0, 's', 'Log time a fault trace holds after the last fault '
                                'it covers.', 0.0, 600.0, read_only=True)

    def validate(self) -> None:
        try:
            check_split_options(self.max_bag_size, self.max_bag_duration)
        except rb.BagError as err:
            raise ConfigError(str(err)) from None
        if self.snapshot_duration_s > 0 and (self.max_bag_size or self.max_bag_duration):
            raise ConfigError('snapshot_duration_s > 0 writes no recording to split: give '
                              'max_bag_size and max_bag_duration 0 with it')

    @property
    def ring_duration_s(self) -> float:
        """Return the log time the ring buffer keeps (s); 0: no ring buffer."""
        keep = self.snapshot_duration_s
        if self.trace_on_fault:
            # + 1 s: a trace is cut once its last second has arrived, a little later.
            keep = max(keep, self.trace_before_s + self.trace_after_s + 1.0)
        return keep


class ControllerQuery:
    """Ask a node for every parameter it has, without blocking the executor.

    :param node: the asking node.
    :param name: the node asked (relative names resolve in the asking node's namespace).
    """

    def __init__(self, node: Node, name: str) -> None:
        ns = node.get_namespace().rstrip('/')
        self.fqn = name if name.startswith('/') else f'{ns}/{name}'
        self._node = node
        self._list = node.create_client(ListParameters, f'{self.fqn}/list_parameters')
        self._get = node.create_client(GetParameters, f'{self.fqn}/get_parameters')
        self._pending: Optional[Any] = None
        self._names: List[str] = []

    def poll(self) -> Optional[Dict[str, Any]]:
        """Advance the query; return name to value once the node has answered, else None."""
        if self._pending is None:
            if self._list.service_is_ready() and self._get.service_is_ready():
                self._pending = self._list.call_async(ListParameters.Request())
            return None
        if not self._pending.done():
            return None
        result = self._pending.result()
        self._pending = None
        if result is None:
            return None
        if isinstance(result, ListParameters.Response):
            self._names = sorted(result.result.names)
            self._pending = self._get.call_async(GetParameters.Request(names=self._names))
            return None
        return {name: parameter_value_to_python(value)
                for name, value in zip(self._names, result.values)}


class RecorderError(RuntimeError):
    """The recorder cannot start or continue; the message is one line."""


#: Most messages :func:`take_queued` takes in one go, so that timers still get their turn.
DRAIN_MAX = 1000
_take_works = True


def take_queued(sub: Any, limit: int = DRAIN_MAX) -> Iterator[Tuple[Any, Dict[str, Any]]]:
    """
    Yield up to ``limit`` messages already queued on a subscription, without the executor.

    Why: rclpy's executor delivers one message per wake-up and rebuilds its wait set each
    time; taking straight from the subscription costs a small fraction of that, which is
    what lets one recorder keep up with a 5 kHz lock-step run (docs/recording.md). It uses
    ``sub.handle.take_message(msg_type, raw)``, the call rclpy's own executor makes
    (``Executor._take_subscription``), which is rclpy-internal (rclpy 7.1, Jazzy). Where that
    attribute is missing or takes other arguments (another rclpy version), this yields
    nothing from then on: the executor then delivers every message through the public
    callback path, one per wake-up; slower, nothing lost.

    :param sub: an rclpy Subscription.
    :param limit: the most messages to take.
    :return: an iterator of (message, message info dict), the callback's arguments.
    """
    global _take_works
    if not _take_works:
        return
    try:
        handle, msg_type, raw = sub.handle, sub.msg_type, sub.raw
        take = handle.take_message
    except AttributeError:
        _take_works = False
        return
    with handle:
        for _ in range(limit):
            try:
                taken = take(msg_type, raw)
            except TypeError:
                _take_works = False
                return
            if taken is None:
                return
            yield taken[0], taken[1]


class PolledGroup(CallbackGroup):
    """
    Subscriptions the executor does not wait on while :attr:`polling`: :class:`TakeThread`
    takes their messages (:func:`take_queued`).

    ``CallbackGroup`` is rclpy's extension point for this: the executor leaves out of its
    wait set every entity whose group says it cannot execute. With :attr:`polling` False
    (take_queued does not work on this rclpy) the executor delivers every message, one per
    wake-up, as without the group.
    """

    def __init__(self) -> None:
        super().__init__()
        self.polling = True

    def can_execute(self, entity: Any) -> bool:
        return not self.polling

    def beginning_execution(self, entity: Any) -> bool:
        return not self.polling

    def ending_execution(self, entity: Any) -> None:
        pass


class TakeThread:
    """
    The recorder's data path: a thread that waits on the data subscriptions and writes all
    that is queued on each of them, batch by batch, outside the executor.

    Each round: wait (the GIL released) until a message is queued on one of them or 100 ms
    pass, take everything queued on every subscription (:func:`take_queued`), write it under
    ``lock`` (the executor thread flushes and reads the bag under it too), then sleep
    ``batch_s``. The wait set is built once, not per message as rclpy's executor does; it
    uses rclpy's own ``WaitSet`` (``rclpy.impl.implementation_singleton``, the executor's
    call, rclpy-internal in Jazzy). A write error ends the thread with ``failed`` set (the
    executor then stops the node); :meth:`stop` takes what is still queued, then joins.

    :param context: the node's rclpy context.
    :param pairs: (subscription, ``record(data, info)``) per data topic.
    :param lock: held while writing.
    :param batch_s: sleep after each batch (s).
    :param fall_back: called once if take_queued does not work on this rclpy (the executor
        must deliver instead).
    :param after_round: called after each round's writes, outside ``lock`` (the ring
        buffer takes the round there).
    """

    def __init__(self, context: Any, pairs: Sequence[Tuple[Any, Callable[[bytes, Dict[str, Any]],
                                                                         None]]],
                 lock: threading.Lock, batch_s: float, fall_back: Callable[[], None],
                 after_round: Callable[[], None] = lambda: None) -> None:
        self._context = context
        self._after_round = after_round
        self._pairs = list(pairs)
        self._lock = lock
        self._batch_s = batch_s
        self._fall_back = fall_back
        self._stop = threading.Event()
        self.failed = False
        self.error = ''
        self.wakeups = 0
        self._thread = threading.Thread(target=self._run, name='recorder-take', daemon=True)

    def start(self) -> None:
        """Start taking."""
        self._thread.start()

    def _take_all(self) -> bool:
        """Write what is queued on every subscription; False when the thread must end.

        A round's messages are written in the order they were received (DDS receive time),
        not topic by topic: a split by duration then begins each file where rosbag2's rule
        says, and the bag reads in time order as rosbag2's does.
        """
        with self._lock:
            taken = [(info.get('received_timestamp') or 0, data, info, record)
                     for sub, record in self._pairs for data, info in take_queued(sub)]
            taken.sort(key=_received)
            for _, data, info, record in taken:
                record(data, info)
        self._after_round()
        if not _take_works:
            self._fall_back()
            return False
        return True

    def _run(self) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        try:
            with ExitStack() as held:
                held.enter_context(self._context.handle)
                handles = []
                for sub, _ in self._pairs:
                    held.enter_context(sub.handle)
                    handles.append(sub.handle)
                wait_set = _rclpy.WaitSet(len(handles), 0, 0, 0, 0, 0, self._context.handle)
                while not self._stop.is_set():
                    wait_set.clear_entities()
                    for handle in handles:
                        wait_set.add_subscription(handle)
                    wait_set.wait(100_000_000)
                    self.wakeups += 1
                    if not self._take_all():
                        return
                    if self._batch_s > 0.0:
                        self._stop.wait(self._batch_s)
                self._take_all()          # what came before the stop
        except RecorderError as err:
            self.failed, self.error = True, str(err)
        except Exception as exc:  # noqa: BLE001 - reported: recording must not stop silently
            if self._context.ok():    # (after a shutdown the handles go: nothing to report)
                self.failed, self.error = True, f'data thread: {type(exc).__name__}: {exc}'

    def stop(self) -> None:
        """Take what is still queued and end the thread."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)


def _received(entry: tuple) -> int:
    return entry[0]


def _message_class(msg_type: str) -> Any:
    pkg, _, name = rb.normalize_type(msg_type).split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


class RecorderNode(Node):
    """Subscribe raw to the axis topics and write them into one MCAP bag."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder_node', **kwargs)
        declare_dataclass(self, RecorderOptions)
        try:
            self.options = opts = dataclass_from_node(self, RecorderOptions)
        except ConfigError as err:
            raise RecorderError(str(err)) from None
        warn_undeclared(self)
        self.folder = folder = pathlib.Path(opts.output_dir).expanduser()
        split = bool(opts.max_bag_size or opts.max_bag_duration)
        name = opts.file_name or datetime.datetime.now().strftime(
            'hydraulic_arc_%Y%m%d_%H%M%S.mcap')
        if split and name.endswith('.mcap'):
            name = name[:-len('.mcap')]     # a split recording is a folder NAME/NAME_i.mcap
        self.path = folder / name
        if not folder.is_dir():
            raise RecorderError(f'output_dir {folder} is not a folder')
        free_mb = shutil.disk_usage(folder).free / 2 ** 20
        if free_mb < opts.min_free_mb:
            raise RecorderError(f'only {free_mb:.0f} MiB free in {folder} '
                                f'(min_free_mb {opts.min_free_mb})')
        self.snapshot_mode = opts.snapshot_duration_s > 0
        #: the recording (None in snapshot mode: nothing is written until ~/snapshot)
        self.bag: Any = None
        if not self.snapshot_mode:
            if self.path.exists():
                raise RecorderError(f'{self.path} exists: not overwriting it')
            try:
                if split or not name.endswith('.mcap'):
                    self.bag = SplitBagWriter(self.path, opts.max_bag_size,
                                              opts.max_bag_duration, opts.chunk_size,
                                              opts.compression, self.get_namespace())
                else:
                    self.bag = rb.BagWriter(self.path, chunk_size=opts.chunk_size,
                                            compression=opts.compression,
                                            namespace=self.get_namespace())
            except rb.BagError as err:
                raise RecorderError(str(err)) from None
        #: messages received per topic (what the bag holds when there is one)
        self._received: Dict[str, int] = {}
        #: (offered QoS YAML, type hash) per topic, for the bags cut from the ring buffer
        self._topic_info: Dict[str, Tuple[Optional[str], Optional[str]]] = {}
        self.ring: Optional[RingBuffer] = None
        self._round: List[Record] = []
        if opts.ring_duration_s > 0:
            self.ring = RingBuffer(opts.ring_duration_s, opts.buffer_max_bytes)
        self._fault_watch: Optional[FaultWatch] = None
        self.traces: Optional[TraceWriter] = None
        if opts.trace_on_fault:
            self._fault_watch = FaultWatch()
            self.traces = TraceWriter(self.ring, folder, opts.trace_before_s,
                                      opts.trace_after_s, self._write_ring_bag,
                                      self.get_logger().info, self._trace_failed)
        self.period_ns = int(round(opts.sample_period_s * 1e9))
        topics = list(opts.topics)
        self.use_sim_time = bool(self.get_parameter('use_sim_time').value)
        if self.use_sim_time and '/clock' not in topics:
            topics.append('/clock')
        self.topics: List[str] = []
        self.inputs: Dict[str, str] = {}
        self.dropped: Dict[str, int] = {}
        self._last_stamp: Dict[str, int] = {}
        self._qos_done: Dict[str, bool] = {}
        self.failure: Optional[str] = None
        self._subs = []
        self._lock = threading.Lock()
        self._poll_group = PolledGroup()
        self._polled: List[Tuple[Any, Any]] = []
        for entry in topics:
            topic, _, msg_type = entry.partition(':')
            if not msg_type:
                msg_type = rb.TOPIC_TYPES.get(topic) or rb.TOPIC_TYPES.get(
                    topic.rsplit('/', 1)[-1], '')
            if not msg_type:
                raise RecorderError(f'topic {topic}: unknown type, give it as '
                                    f'{topic}:pkg/msg/Type')
            resolved = self.resolve_topic_name(topic)
            if not topic.startswith('/'):
                self.inputs[topic] = resolved
            if resolved in self.topics:
                continue    # remapped onto a topic already recorded: once is enough
            self.topics.append(resolved)
            stamped = topic.rsplit('/', 1)[-1] in STAMPED
            if stamped:
                self.dropped[resolved] = 0
            best_effort = opts.sensor_qos == 'best_effort' and topic in SENSORS
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=opts.queue_depth,
                             reliability=(ReliabilityPolicy.BEST_EFFORT if best_effort
                                          else ReliabilityPolicy.RELIABLE),
                             durability=DurabilityPolicy.VOLATILE)
            callback = self._callback(resolved, rb.normalize_type(msg_type), stamped)
            sub = self.create_subscription(_message_class(msg_type), topic, callback, qos,
                                           raw=True, callback_group=self._poll_group)
            callback.holder['sub'] = sub
            self._subs.append(sub)
            self._polled.append((sub, callback.record))
            self._received[resolved] = 0
        self._record: Dict[str, str] = {
            'format': recording.METADATA_FORMAT, 'source': 'recorder_node',
            'version': __version__, 'package_version': __version__,
            'namespace': self.get_namespace(), 'topics': ' '.join(self.topics),
            'inputs': yaml.safe_dump(self.inputs, sort_keys=True),
            'sample_period_s': repr(float(opts.sample_period_s)),
            'started_at': datetime.datetime.now().astimezone().isoformat(),
            'simulated_plant': 'unknown'}
        if self.bag is not None:
            self.bag.add_metadata(recording.METADATA_NAME, self._record)
        self.provenance_done = not opts.controller_node
        self._query: Optional[ControllerQuery] = (
            None if self.provenance_done else ControllerQuery(self, opts.controller_node))
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        # Wakes the executor so that SIGINT/SIGTERM are handled within 0.2 s even when idle;
        # and asks the controller for its parameters until it has answered.
        self.create_timer(0.2, self._poll_provenance, clock=steady)
        if opts.thread_priority > 0:
            logger = self.get_logger()
            apply_realtime(RealtimeOptions(thread_priority=opts.thread_priority),
                           logger.warning, logger.info)
        self.create_service(Trigger, '~/split_bagfile', self._on_split)
        self.create_service(Trigger, '~/snapshot', self._on_snapshot)
        self.trace_error = ''
        self._take = TakeThread(self.context, self._polled, self._lock, opts.batch_period_s,
                                self._fall_back, self._end_round)
        if self.traces is not None:
            self.traces.start()
        self._take.start()
        logger = self.get_logger()
        if self.snapshot_mode:
            logger.info(f'snapshot mode: keeping {", ".join(self.topics)} in memory; '
                        f'~/snapshot writes the last {opts.snapshot_duration_s:g} s to '
                        f'{folder}')
        else:
            logger.info(f'recording {", ".join(self.topics)} to {self.path}'
                        + (f' (split at {opts.max_bag_size} B)' if opts.max_bag_size else '')
                        + (f' (split after {opts.max_bag_duration} s)'
                           if opts.max_bag_duration else ''))
        if self.ring is not None:
            logger.info(f'ring buffer: the last {opts.ring_duration_s:g} s of every recorded '
                        f'topic, at most {opts.buffer_max_bytes / 2 ** 20:.0f} MiB in memory '
                        '(buffer_max_bytes)'
                        + (f'; a trace of {opts.trace_before_s:g} s before and '
                           f'{opts.trace_after_s:g} s after each fault goes to {folder}'
                           if self.traces is not None else ''))

    def _fall_back(self) -> None:
        """take_queued does not work on this rclpy: the executor delivers every message."""
        self._poll_group.polling = False
        self.get_logger().warning('this rclpy has no take_message: the executor delivers '
                                  'each message (more CPU per message)')

    def _poll_provenance(self) -> None:
        if self._take.failed:       # a write failed in the data thread: stop the node
            raise RecorderError(self.failure or self._take.error)
        if self.provenance_done or self._query is None or self.failure is not None:
            return
        values = self._query.poll()
        if values is not None:
            self.write_provenance(values)

    def write_provenance(self, values: Dict[str, Any]) -> None:
        """Write the complete ``hydraulic_arc`` record from the controller's parameters."""
        control = {k[len('control.'):]: v for k, v in values.items()
                   if k.startswith('control.')}
        safety = {k[len('safety.'):]: v for k, v in values.items() if k.startswith('safety.')}
        record = dict(self._record)
        period = control.get('sample_period_s', self.options.sample_period_s)
        record.update(recording.provenance(
            'recorder_node', control.get('controller', 'unknown'),
            values.get('scenario', ''), period, control, safety,
            node_params=recording.params_file_yaml(recording.nest(values)),
            controller_node=self._query.fqn if self._query else ''))
        if abs(float(period) - self.options.sample_period_s) > 1e-12:
            self.get_logger().warning(
                f'the controller runs at {float(period):g} s, the recorder counts gaps at '
                f'{self.options.sample_period_s:g} s: pass the same sample_period_s to both')
        self._record = record       # the traces' and snapshots' provenance from now on
        try:
            with self._lock:
                if self.bag is not None:
                    self.bag.add_metadata(recording.METADATA_NAME, record)
        except rb.BagError as err:
            self.failure = str(err)
            return
        self.provenance_done = True
        self.get_logger().info(f'provenance of {record["controller_node"]} written: '
                               f'{record["controller"]}, scenario {record["scenario"] or "-"}')

    @property
    def counts(self) -> Dict[str, int]:
        """Return the messages written per recorded topic (the bag's counts; 0 for none).

        In snapshot mode: the messages received (none is written until ~/snapshot).
        """
        with self._lock:
            written = dict(self.bag.counts) if self.bag is not None else dict(self._received)
        return {topic: written.get(topic, 0) for topic in self.topics}

    def _callback(self, topic: str, msg_type: str, stamped: bool) -> Any:
        bag = self.bag
        period = self.period_ns
        holder: Dict[str, Any] = {}
        buffered = self.ring is not None
        round_ = self._round
        received = self._received
        watch = (self._fault_watch if topic.rsplit('/', 1)[-1] == 'controller_state'
                 else None)
        traces = self.traces

        def record(data: bytes, info: Dict[str, Any]) -> None:
            if self.use_sim_time:
                log_ns = self.get_clock().now().nanoseconds
            else:
                log_ns = int(info.get('received_timestamp') or time.time_ns())
            if topic not in self._qos_done:
                self._qos_done[topic] = True
                qos_yaml, type_hash = self._offered_qos(topic)
                self._topic_info[topic] = (qos_yaml, type_hash)
            else:
                qos_yaml = type_hash = None
            publish_ns = info.get('source_timestamp') or log_ns
            received[topic] += 1
            if bag is not None:
                try:
                    bag.write_raw(topic, msg_type, data, log_ns, publish_ns, qos_yaml,
                                  type_hash)
                except rb.BagError as err:
                    self.failure = str(err)
                    self.get_logger().error(f'{err}; stopping, what was written is kept')
                    raise RecorderError(self.failure) from None
            if buffered:
                round_.append(Record(topic, msg_type, data, log_ns, publish_ns))
            if watch is not None:
                new = watch.new_faults(data)
                if new:
                    traces.fault(new, log_ns)  # type: ignore[union-attr]
            stamp = header_stamp_ns(data) if stamped else None
            if stamp is not None:
                last = self._last_stamp.get(topic)
                if last is not None and period > 0 and stamp - last > period * 3 // 2:
                    self.dropped[topic] += int(round((stamp - last) / period)) - 1
                self._last_stamp[topic] = stamp

        def on_message(data: bytes, info: Dict[str, Any]) -> None:
            if self.failure is not None:
                return
            record(data, info)
            sub = holder.get('sub')
            if sub is not None:
                for taken, taken_info in take_queued(sub):
                    record(taken, taken_info)
            self._end_round()

        on_message.holder = holder  # type: ignore[attr-defined]
        on_message.record = record  # type: ignore[attr-defined]
        return on_message

    def _end_round(self) -> None:
        """Hand the messages of one round to the ring buffer (the data thread's call)."""
        if self.ring is not None and self._round:
            batch = self._round[:]
            self._round.clear()
            self.ring.append_batch(batch)

    def _write_ring_bag(self, path: pathlib.Path, records: Sequence[Record],
                        extra: Dict[str, str]) -> int:
        """Write buffered messages as a bag with the run's provenance; return their count."""
        record = dict(self._record)
        record.update(extra)
        with rb.BagWriter(path, chunk_size=self.options.chunk_size,
                          compression=self.options.compression,
                          namespace=self.get_namespace()) as bag:
            bag.add_metadata(recording.METADATA_NAME, record)
            for rec in records:
                qos_yaml, type_hash = self._topic_info.get(rec.topic, (None, None))
                bag.write_raw(rec.topic, rec.msg_type, rec.data, rec.log_ns, rec.publish_ns,
                              qos_yaml, type_hash)
        return len(records)

    def _trace_failed(self, line: str) -> None:
        """One line for a trace that could not be written; the ring buffer goes on."""
        self.trace_error = line
        self.get_logger().error(f'{line}; the ring buffer goes on')

    def _on_split(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        """``~/split_bagfile``: go on in the next file of a split recording."""
        if not isinstance(self.bag, SplitBagWriter):
            response.success = False
            response.message = ('snapshot mode: no recording to split' if self.bag is None
                                else f'{self.path} is one file; a split recording needs '
                                'max_bag_size, max_bag_duration or a file_name without .mcap')
            return response
        try:
            with self._lock:
                path = self.bag.split()
        except rb.BagError as err:
            response.success, response.message = False, str(err)
            return response
        response.success, response.message = True, str(path)
        self.get_logger().info(f'split: now writing {path}')
        return response

    def _on_snapshot(self, request: Trigger.Request, response: Trigger.Response
                     ) -> Trigger.Response:
        """``~/snapshot``: write the last snapshot_duration_s of the ring buffer as a bag."""
        if not self.snapshot_mode or self.ring is None:
            response.success = False
            response.message = 'not in snapshot mode (snapshot_duration_s is 0)'
            return response
        newest = self.ring.newest_ns
        if newest is None:
            response.success, response.message = False, 'nothing received yet'
            return response
        start = newest - int(round(self.options.snapshot_duration_s * 1e9))
        records = self.ring.window(start, newest)
        path = free_path(self.folder, datetime.datetime.now().strftime(
            'snapshot_%Y%m%d_%H%M%S.mcap'))
        try:
            count = self._write_ring_bag(path, records, {
                'snapshot_duration_s': repr(self.options.snapshot_duration_s),
                'snapshot_start_ns': str(start), 'snapshot_end_ns': str(newest)})
        except (rb.BagError, OSError) as err:
            line = f'snapshot not written to {path}: {getattr(err, "strerror", None) or err}'
            self.trace_error = line
            self.get_logger().error(f'{line}; the ring buffer goes on')
            response.success, response.message = False, line
            return response
        response.success, response.message = True, f'{path}: {count} messages'
        self.get_logger().info(f'snapshot {path}: {count} messages')
        return response

    def _offered_qos(self, topic: str) -> tuple:
        """Return (offered_qos_profiles YAML, type hash) of the topic's publishers."""
        try:
            infos = self.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - graph queries may fail during shutdown
            return None, None
        if not infos:
            return None, None
        type_hash = str(getattr(infos[0], 'topic_type_hash', '') or '') or None
        if type_hash is not None and not type_hash.startswith('RIHS'):
            type_hash = None
        return rb.qos_profiles_yaml([i.qos_profile for i in infos]), type_hash

    def summary_line(self) -> str:
        """Return the one-line count of messages and drops per topic."""
        parts = [f'{t} {n}' + (f' (dropped {self.dropped[t]})' if t in self.dropped else '')
                 for t, n in self.counts.items()]
        where = f'{self.folder} (snapshot mode)' if self.bag is None else str(self.path)
        return f'{where}: ' + ', '.join(parts)

    def _publish_diagnostics(self) -> None:
        # The counts published must be in the file: a tool that sees them and then kills the
        # recorder must find every message counted, not ahead of the file by the open chunk.
        # Ending the chunk once a second also bounds what a SIGKILL loses to the last second.
        failed_now = False
        if self.failure is None and self.bag is not None:
            try:
                with self._lock:
                    self.bag.flush()
            except rb.BagError as err:
                self.failure = str(err)
                failed_now = True
                self.get_logger().error(f'{err}; stopping, what was written is kept')
        drops = sum(self.dropped.values())
        level = DiagnosticStatus.ERROR if (self.failure or self.trace_error) else (
            DiagnosticStatus.WARN if drops else DiagnosticStatus.OK)
        message = self.failure or self.trace_error or (
            f'{drops} samples missing' if drops else
            'snapshot mode' if self.bag is None else 'recording')
        values = [KeyValue(key='file', value=str(self.path if self.bag is not None
                                                   else self.folder))]
        if isinstance(self.bag, SplitBagWriter):
            values.append(KeyValue(key='current file', value=str(self.bag.file_path)))
        if self.ring is not None:
            oldest, newest = self.ring.span()
            held = (newest - oldest) / 1e9 if oldest is not None else 0.0
            values += [KeyValue(key='buffer bytes', value=str(self.ring.nbytes)),
                       KeyValue(key='buffer messages', value=str(self.ring.messages)),
                       KeyValue(key='buffer s', value=f'{held:.3f}')]
        if self.traces is not None:
            values.append(KeyValue(key='traces', value=' '.join(
                p.name for p in self.traces.written)))
        values += [KeyValue(key=f'count {t}', value=str(n)) for t, n in self.counts.items()]
        values += [KeyValue(key=f'dropped {t}', value=str(n)) for t, n in self.dropped.items()]
        status = DiagnosticStatus(level=level, name=f'{self.get_name()}: bag',
                                  message=message, hardware_id='hydraulic_arc', values=values)
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(array)
        if failed_now:
            raise RecorderError(self.failure)

    def close(self) -> None:
        """Write what is still queued, close the bag (summary and index), log the counts.

        A fault trace still collecting its after-fault seconds is written with what the
        ring buffer holds.
        """
        self._take.stop()
        if self.traces is not None:
            self.traces.stop()
        if not self.provenance_done and self.failure is None:
            self.get_logger().warning(
                f'{self._query.fqn if self._query else "the controller"} never answered: '
                'the bag has no controller parameters')
        try:
            if self.bag is not None:
                self.bag.close()
        except (rb.BagError, OSError) as err:
            self.get_logger().error(f'closing {self.path}: {err}; chunks written are kept')
        total = sum(self.counts.values())
        # One call site per severity (rclpy refuses a line that logs at two severities).
        if total == 0:
            self.get_logger().warning(f'closed {self.summary_line()} — no message recorded')
        else:
            self.get_logger().info(f'closed {self.summary_line()}')


def main(args: Optional[List[str]] = None) -> int:
    """Run recorder_node until Ctrl-C or SIGTERM; close the bag in every case."""
    from rclpy.executors import SingleThreadedExecutor

    from hydraulic_arc.nodes.common import init

    init(args)  # SIGINT and SIGTERM raise KeyboardInterrupt; the context stays usable
    node = None
    status = 0
    try:
        node = RecorderNode()
        # rclpy's EventsExecutor does not deliver raw messages with message info here;
        # the single-threaded executor does (measured rate: docs/recording.md).
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RecorderError as err:
        print(f'recorder_node: error: {err}', flush=True)
        status = 1
    finally:
        if node is not None:
            node.close()
            if node.failure is not None:
                status = 1
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    raise SystemExit(main())
