"""Helpers the nodes share: parameters from dataclass metadata, QoS, time, wire, spin.

Nothing here holds control logic; it converts between the pure core (float seconds,
frozen dataclasses) and ROS (nanosecond stamps, parameter descriptors, messages).

The hot topics (sensors, valve command, controller state, /clock) go over the wire as
pre-serialised CDR: :class:`CdrMessage` fills the bytes of
:mod:`hydraulic_arc.bags.recording`'s templates (checked byte for byte against the generic
encoder when built), and the ``parse_*`` functions read the few numbers a node needs out of
a raw subscription's bytes. A normal subscriber sees exactly the message a normal
publisher would have sent; what it saves is rclpy's conversion of a Python message to C
and back, about half of a publish and most of a take.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import signal
import struct
import threading
from typing import Any, Callable, Iterable, Mapping, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64

from hydraulic_arc.core.params import CONFIG_DIR, STRINGS, ConfigError, ScenarioParams
from hydraulic_arc.core.setup_config import load_scenarios

#: Sensors and valve command: reliable, so that a lock-step loop never loses a sample.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
#: Sensors of a driver that publishes best effort (rclpy's SensorDataQoS, deeper).
BEST_EFFORT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
#: controller_state: deep enough that a logger can fall a little behind without a loss.
STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE)
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE)

_DOUBLE_MAX = 1.7976931348623157e308
_INT_MAX = 2 ** 63 - 1
_TYPES = {'float': ParameterType.PARAMETER_DOUBLE, 'int': ParameterType.PARAMETER_INTEGER,
          'bool': ParameterType.PARAMETER_BOOL, 'str': ParameterType.PARAMETER_STRING,
          STRINGS: ParameterType.PARAMETER_STRING_ARRAY}


# -- time ---------------------------------------------------------------------------------
def stamp_to_ns(stamp: Time) -> int:
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(ns: int) -> Time:
    """Return integer nanoseconds as a builtin_interfaces/Time."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def period_ns(period_s: float) -> int:
    """Return a sample period in whole nanoseconds (0.2 ms is exactly 200000 ns)."""
    return int(round(period_s * 1e9))


# -- wire: pre-serialised CDR out, a few numbers in -----------------------------------------
_STAMP = struct.Struct('<iI')
_U32 = struct.Struct('<I')
_F64 = struct.Struct('<d')
_CDR_LE = 1       # second byte of the encapsulation header: CDR, little endian
_NO_PUB_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
_NO_SUB_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)


class CdrMessage:
    """One pre-serialised message of a fixed layout: constant bytes once, numbers per call.

    Built from a :class:`hydraulic_arc.bags.recording.CdrTemplate` (whose bytes are checked
    against the generic encoder at construction). ``pack`` writes the stamp and the values
    of one float64 field into the template and returns the CDR bytes for
    ``Publisher.publish`` (rclpy sends ``bytes`` with ``publish_raw``, unchanged).

    :param template: the message layout, e.g. ``recording.joint_state_template(['axis'], 1)``.
    :param field: the float64 field (or fixed-length array) that ``pack`` fills; None for a
        message of a stamp only (rosgraph_msgs/Clock).
    """

    def __init__(self, template: Any, field: str | None = None) -> None:
        fields = template.dtype.fields
        self._buf = bytearray(template.template)
        self._stamp_at = fields['sec'][1] if 'sec' in fields else -1
        dtype, self._at = fields[field][:2] if field else (None, 0)
        self.count = (dtype.shape[0] if dtype.shape else 1) if field else 0
        self._values = struct.Struct(f'<{self.count}d')

    def pack(self, stamp_ns: int, *values: float) -> bytes:
        """Return the message with this stamp (ignored without a header) and values."""
        if self._stamp_at >= 0:
            _STAMP.pack_into(self._buf, self._stamp_at, *divmod(stamp_ns, 1_000_000_000))
        self._values.pack_into(self._buf, self._at, *values)
        return bytes(self._buf)

    def pack_doubles(self, stamp_ns: int, doubles: bytes) -> bytes:
        """Return the message with this stamp and the field's values as raw float64 bytes.

        :raises ValueError: when ``doubles`` does not hold exactly the field's count.
        """
        if len(doubles) != 8 * self.count:
            raise ValueError(f'{len(doubles)} bytes for {self.count} float64 values')
        if self._stamp_at >= 0:
            _STAMP.pack_into(self._buf, self._stamp_at, *divmod(stamp_ns, 1_000_000_000))
        self._buf[self._at:self._at + 8 * self.count] = doubles
        return bytes(self._buf)


def _align(offset: int, size: int) -> int:
    # CDR aligns relative to the end of the 4-byte encapsulation header.
    return offset + (4 - offset) % size


def _stamp_of(data: bytes) -> int:
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def parse_joint_state(data: bytes, array: int) -> tuple[int, float] | None:
    """Return (stamp ns, first element) of a raw JointState's position (0) or velocity (1).

    The element is NaN when that array is empty (the controller's plausibility check then
    rejects the sample). Any name list and frame_id are read through; a big-endian message
    is deserialised the ordinary way.

    :return: None for bytes that are no JointState.
    """
    try:
        if data[1] != _CDR_LE:
            msg = deserialize_message(data, JointState)
            values = (msg.position, msg.velocity)[array]
            return (stamp_to_ns(msg.header.stamp), values[0] if len(values) else math.nan)
        offset = 16 + _U32.unpack_from(data, 12)[0]          # past header.frame_id
        offset = _align(offset, 4)
        names = _U32.unpack_from(data, offset)[0]
        offset += 4
        for _ in range(names):
            offset = _align(offset, 4)
            offset += 4 + _U32.unpack_from(data, offset)[0]
        for index in range(array + 1):
            offset = _align(offset, 4)
            count = _U32.unpack_from(data, offset)[0]
            offset = _align(offset + 4, 8) if count else offset + 4
            if index == array:
                value = _F64.unpack_from(data, offset)[0] if count else math.nan
                return _stamp_of(data), value
            offset += 8 * count
    except (struct.error, IndexError, TypeError, ValueError, RuntimeError):
        return None
    return None


def parse_fluid_pressure(data: bytes) -> tuple[int, float] | None:
    """Return (stamp ns, fluid_pressure) of a raw FluidPressure; None for bad bytes."""
    try:
        if data[1] != _CDR_LE:
            msg = deserialize_message(data, FluidPressure)
            return stamp_to_ns(msg.header.stamp), msg.fluid_pressure
        offset = _align(16 + _U32.unpack_from(data, 12)[0], 8)
        return _stamp_of(data), _F64.unpack_from(data, offset)[0]
    except (struct.error, IndexError, TypeError, ValueError, RuntimeError):
        return None


def parse_float64(data: bytes) -> float | None:
    """Return the ``data`` of a raw std_msgs/Float64; None for bad bytes."""
    try:
        if data[1] != _CDR_LE:
            return deserialize_message(data, Float64).data
        return _F64.unpack_from(data, 4)[0]
    except (struct.error, IndexError, TypeError, ValueError, RuntimeError):
        return None


def raw_publisher(node: Node, msg_type: type, topic: str, qos: QoSProfile):
    """Create a publisher for pre-serialised bytes (:class:`CdrMessage`) on a hot topic.

    rclpy's default QoS event handlers (an incompatible-QoS and an incompatible-type
    warning) are left out: each is one more entity the executor polls on every wake-up.
    """
    return node.create_publisher(msg_type, topic, qos, event_callbacks=_NO_PUB_EVENTS)


def raw_subscription(node: Node, msg_type: type, topic: str, callback: Callable[[bytes], None],
                     qos: QoSProfile, callback_group: Any = None):
    """Subscribe to a hot topic as CDR bytes, without the default QoS event handlers."""
    return node.create_subscription(msg_type, topic, callback, qos, raw=True,
                                    event_callbacks=_NO_SUB_EVENTS,
                                    callback_group=callback_group)


# -- parameters ----------------------------------------------------------------------------
def descriptor(f: dataclasses.Field, name: str) -> ParameterDescriptor:
    """Return the ROS parameter descriptor of a ``hydraulic_arc.core.params.spec`` field."""
    meta = f.metadata
    unit = meta.get('unit', '')
    text = meta.get('description', '') + (f' [{unit}]' if unit else '')
    desc = ParameterDescriptor(name=name, type=_TYPES[f.type], description=text,
                               read_only=bool(meta.get('read_only', False)))
    low, high = meta.get('low'), meta.get('high')
    if f.type == 'float' and (low is not None or high is not None):
        desc.floating_point_range = [FloatingPointRange(
            from_value=-_DOUBLE_MAX if low is None else float(low),
            to_value=_DOUBLE_MAX if high is None else float(high), step=0.0)]
    elif f.type == 'int' and (low is not None or high is not None):
        desc.integer_range = [IntegerRange(
            from_value=-_INT_MAX if low is None else int(low),
            to_value=_INT_MAX if high is None else int(high), step=1)]
    if meta.get('choices'):
        desc.additional_constraints = 'one of: ' + ', '.join(meta['choices'])
    return desc


def declare_dataclass(node: Node, cls: type, prefix: str = '') -> None:
    """Declare one parameter per field of a parameter dataclass, defaults from the class.

    A params file (``--ros-args --params-file``) overrides the defaults; rclpy then enforces
    the ranges and read-only flags of the descriptors.
    """
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        default = list(f.default) if f.type == STRINGS else f.default
        node.declare_parameter(name, default, descriptor(f, name))


def dataclass_values(node: Node, cls: type, prefix: str = '',
                     changes: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Return the node's current values of a dataclass's parameters, ``changes`` applied.

    :param changes: parameter name (with prefix) to a new value, not yet set on the node.
    """
    changes = changes or {}
    values = {}
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        values[f.name] = changes[name] if name in changes else node.get_parameter(name).value
    return values


def dataclass_from_node(node: Node, cls: type, prefix: str = '',
                        changes: Mapping[str, Any] | None = None):
    """Build and validate a parameter dataclass from the node's parameters.

    :raises ConfigError: when the values are invalid together.
    """
    return cls.from_mapping(dataclass_values(node, cls, prefix, changes),
                            f'{node.get_name()}: {prefix.rstrip(".") or "parameters"}')


def undeclared_overrides(node: Node) -> list[str]:
    """Return the parameter overrides (params files, ``-p``) that match no declared parameter.

    rclpy keeps every override of the node's name (``/**`` or its own key in a params file)
    in ``Node._parameter_overrides`` and applies one only when a parameter of that name is
    declared; the others are ignored without a word. Nodes here are built with
    ``allow_undeclared_parameters=False`` and without
    ``automatically_declare_parameters_from_overrides``, so after the declarations every
    override that is not a parameter is a typo or an entry meant for another node.
    """
    overrides = getattr(node, '_parameter_overrides', None) or {}
    return sorted(name for name in overrides if not node.has_parameter(name))


def warn_undeclared(node: Node) -> list[str]:
    """Log one warning naming the overrides that match no declared parameter; return them."""
    names = undeclared_overrides(node)
    if names:
        node.get_logger().warning(
            f'{len(names)} params-file entr{"y" if len(names) == 1 else "ies"} match no '
            f'parameter of {node.get_fully_qualified_name()} and are ignored: '
            + ', '.join(names))
    return names


def changes_of(parameters: Iterable[Parameter], prefix: str) -> dict[str, Any]:
    """Return name to value of the parameters under ``prefix`` in a set-parameters call."""
    return {p.name: p.value for p in parameters if p.name.startswith(prefix)}


# -- configuration files ------------------------------------------------------------------
def config_dir() -> pathlib.Path:
    """Return the package's config folder: the source tree's, else the installed share."""
    if (CONFIG_DIR / 'scenarios.yaml').is_file():
        return CONFIG_DIR
    try:
        from ament_index_python.packages import get_package_share_directory
        return pathlib.Path(get_package_share_directory('hydraulic_arc')) / 'config'
    except Exception:  # noqa: BLE001 - no ament index: fall back to the source layout
        return CONFIG_DIR


def load_named_scenario(name: str, scenarios_file: str = '',
                        duration_s: float = 0.0) -> ScenarioParams:
    """Return a scenario by name, with its duration overridden when ``duration_s`` > 0.

    :raises ConfigError: for an unknown name or a bad file.
    """
    folder = pathlib.Path(scenarios_file).parent if scenarios_file else config_dir()
    if scenarios_file and pathlib.Path(scenarios_file).name != 'scenarios.yaml':
        raise ConfigError(f'{scenarios_file}: the scenarios file must be named scenarios.yaml')
    scenarios = load_scenarios(folder)
    if name not in scenarios:
        raise ConfigError(f"unknown scenario '{name}' (known: {', '.join(scenarios)})")
    scenario = scenarios[name]
    if duration_s > 0.0:
        scenario = scenario.replace(duration_s=float(duration_s))
    return scenario


# -- diagnostics --------------------------------------------------------------------------
def diagnostics(stamp: Time, name: str, level: int, message: str,
                values: Mapping[str, Any]) -> DiagnosticArray:
    """Return a DiagnosticArray with one status of this node."""
    status = DiagnosticStatus(level=bytes([level]), name=name, message=message,
                              hardware_id='hydraulic_arc')
    status.values = [KeyValue(key=k, value=_text(v)) for k, v in values.items()]
    array = DiagnosticArray()
    array.header.stamp = stamp
    array.status = [status]
    return array


def _text(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}' if math.isfinite(value) else str(value)
    return str(value)


# -- start-up and spin --------------------------------------------------------------------
#: Longest the spin loop stays in the executor before it looks at the stop request (s).
SPIN_SLICE_S = 0.1


def _sigterm_as_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def init(args: list[str] | None, stop: threading.Event | None = None) -> None:
    """Initialise rclpy so that Ctrl-C and SIGTERM leave the context usable for 0 V.

    rclpy's own handlers shut the context down at once, after which a node can no longer
    publish its 0 V. Here, without ``stop``, both signals raise KeyboardInterrupt in the
    spinning thread (what a ``SingleThreadedExecutor.spin()`` loop needs: recorder_node).
    With ``stop`` they only set it, so nothing is raised in the middle of a callback;
    :func:`spin` sees it within :data:`SPIN_SLICE_S` (the EventsExecutor's own ``spin()``
    would never return to Python to run a handler at all).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    if stop is None:
        signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        return

    def request_stop(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)


def make_executor(context: Any = None):
    """Return the executor the nodes spin: rclpy's EventsExecutor, or the default one.

    The EventsExecutor dispatches each DDS event straight to its callback, where the
    SingleThreadedExecutor rebuilds and scans a wait set of every entity (subscriptions,
    timers, the lifecycle and parameter services, QoS event handlers) on every wake-up:
    for a two-process lock-step loop that is the difference between ~1,000 and ~2,000+
    steps/s (the README, "ROS 2 nodes"). Its own ``spin()`` never returns to Python, so signals
    would not be seen: :func:`spin` runs it in slices instead.
    ``HYDRAULIC_ARC_EXECUTOR=single`` selects the SingleThreadedExecutor.
    """
    if os.environ.get('HYDRAULIC_ARC_EXECUTOR', 'events') == 'single':
        return SingleThreadedExecutor(context=context)
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin(executor: Any, stop: threading.Event) -> None:
    """Spin until ``stop`` is set (a signal) or the context is shut down."""
    never = Future()       # spin in slices: the executor returns to Python between them
    while not stop.is_set() and executor.context.ok():
        executor.spin_until_future_complete(never, timeout_sec=SPIN_SLICE_S)


def run_nodes(factories: Sequence[tuple[Callable[[], Node], Callable[[Node], None] | None]],
              args: list[str] | None) -> int:
    """Create nodes, spin them in one executor until Ctrl-C/SIGTERM, run their exit hooks.

    :param factories: (node factory, ``on_exit(node)`` or None) per node, created in order;
        the exit hooks (the controller's 0 V) run in the same order, while the context is
        still valid.
    :return: the process exit status, 0 on a clean stop, 1 on a configuration error.
    """
    stop = threading.Event()
    init(args, stop)
    nodes: list[tuple[Node, Callable[[Node], None] | None]] = []
    status = 0
    try:
        executor = make_executor()
        for factory, on_exit in factories:
            node = factory()
            warn_undeclared(node)
            nodes.append((node, on_exit))
            executor.add_node(node)
        spin(executor, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        print(f'error: {exc}', flush=True)
        status = 1
    finally:
        for node, on_exit in nodes:
            if on_exit is not None and rclpy.ok():
                on_exit(node)
        for node, _ in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def run(node_factory: Callable[[], Node], args: list[str] | None,
        on_exit: Callable[[Node], None] | None = None) -> int:
    """Create one node, spin it until Ctrl-C/SIGTERM, run ``on_exit`` (0 V) and clean up.

    :return: the process exit status, 0 on a clean stop, 1 on a configuration error.
    """
    return run_nodes([(node_factory, on_exit)], args)
