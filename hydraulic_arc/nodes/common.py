"""Helpers the nodes share: parameters from dataclass metadata, QoS, time, spin.

Nothing here holds control logic; it converts between the pure core (float seconds,
frozen dataclasses) and ROS (nanosecond stamps, parameter descriptors, messages).

The hot topics (sensors, valve command, controller state, /clock) go over the wire as
pre-serialised CDR, which :mod:`hydraulic_arc.bags.wire` owns: :func:`raw_publisher` and
:func:`raw_subscription` carry its bytes. A normal subscriber sees exactly the message a
normal publisher would have sent; what it saves is rclpy's conversion of a Python message
to C and back, about half of a publish and most of a take.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import threading
import time
from typing import Any, Callable, Iterable, Mapping, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from hydraulic_arc.core.errors import ConfigError, HydraulicArcError
from hydraulic_arc.core.params import CONFIG_DIR, INTS, STRINGS, ScenarioParams
from hydraulic_arc.core.setup_config import load_scenario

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
          STRINGS: ParameterType.PARAMETER_STRING_ARRAY,
          INTS: ParameterType.PARAMETER_INTEGER_ARRAY}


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


_NO_PUB_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
_NO_SUB_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)


def declare_prefixed(node: Node, prefix: str) -> dict:
    """Declare every parameter given to ``node`` under ``prefix`` and return them unprefixed.

    For parameters whose names the package cannot know (``hardware_params.*`` of a rig's own
    interface class): each one given on the command line or in a params file is declared
    with its value, so that ``ros2 param list`` shows it. rclpy has no public view of the
    overrides before a parameter is declared, so the node's ``_parameter_overrides`` (the
    dict rclpy's own ``declare_parameter`` reads) is read.
    """
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    values = {}
    for name in sorted(overrides):
        if name.startswith(prefix) and len(name) > len(prefix):
            if not node.has_parameter(name):
                node.declare_parameter(name, overrides[name].value,
                                       ParameterDescriptor(read_only=True))
            values[name[len(prefix):]] = node.get_parameter(name).value
    return values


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
    # An empty integer[] default would be typed a byte[] by rclpy, and then [0] refused:
    # the list is typed as given (``-p x:=[]`` gives None) and checked by the dataclass.
    desc = ParameterDescriptor(name=name, type=_TYPES[f.type], description=text,
                               read_only=bool(meta.get('read_only', False)),
                               dynamic_typing=f.type == INTS)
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
    the ranges and read-only flags of the descriptors. A value given at start-up
    (``-p control.k1:=-5.0``, ``:=.nan``, ``:=abc``) that rclpy rejects becomes a
    :class:`ConfigError`, the one-line error of :func:`run_nodes`, not a traceback.
    """
    for f in dataclasses.fields(cls):
        name = prefix + f.name
        default = list(f.default) if f.type in (STRINGS, INTS) else f.default
        try:
            node.declare_parameter(name, default, descriptor(f, name))
        except ParameterException as exc:
            given = getattr(node, '_parameter_overrides', {}).get(name)
            value = given.value if given is not None else '?'
            raise ConfigError(f"{node.get_name()}: parameter '{name}' = {value!r} rejected: "
                              f"{' '.join(str(exc).split())}") from None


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


# -- the graph and the lifecycle -----------------------------------------------------------
def refuse_duplicate_name(node: Node, look_s: float) -> None:
    """Raise ConfigError when another node of this full name is on the domain.

    :param look_s: how long to look (discovery needs a moment); one discovered later still
        shows through the graph (for the controller: its command publisher).
    """
    me = (node.get_name(), node.get_namespace())
    deadline = time.monotonic() + look_s
    while time.monotonic() < deadline:
        if node.get_node_names_and_namespaces().count(me) > 1:
            raise ConfigError(f'another node named {node.get_fully_qualified_name()} '
                              'is running on this domain; refusing to start a second '
                              'node of that name')
        time.sleep(0.05)


def other_publishers(node: Node, topic: str) -> list[str]:
    """Name the publishers on ``topic`` other than this node's own (one of them)."""
    me = (node.get_name(), node.get_namespace().rstrip('/'))
    others, mine = [], False
    for info in node.get_publishers_info_by_topic(topic):
        if (info.node_name, info.node_namespace.rstrip('/')) == me and not mine:
            mine = True
            continue
        others.append(endpoint_owner(info))
    return others


def endpoint_owner(info) -> str:
    """Name the node of a discovered endpoint, or say that discovery has not named it yet.

    DDS discovers an endpoint before the participant data that names its node; until then
    rclpy reports ``_NODE_NAMESPACE_UNKNOWN_/_NODE_NAME_UNKNOWN_``.
    """
    if info.node_name == '_NODE_NAME_UNKNOWN_':
        gid = ''.join(f'{b:02x}' for b in bytes(info.endpoint_gid)[:8])
        return f'a node not yet named by discovery (endpoint gid {gid}…)'
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


def guard_transitions(node, wrap: Callable, on_failure: Callable[[], None]) -> None:
    """Answer an invalid lifecycle transition ``success: false`` instead of dying.

    rclpy's LifecycleNode lets the RCLError of a transition that is not valid from the
    current state escape its ``change_state`` service callback, which ends the node's
    spin, and it offers no hook to check a request first: so the callback of that service
    (found through the public ``services`` list) is wrapped. A transition whose callback
    raises is answered ``success: false`` too, after ``on_failure`` (0 V for the controller).

    :param wrap: applied to the guard (the controller's lock).
    """
    for service in node.services:
        if service.srv_type is ChangeState and service.srv_name.endswith('/change_state'):
            break
    else:
        raise RuntimeError('rclpy LifecycleNode without a change_state service')
    change_state = service.callback

    def guarded(request: ChangeState.Request, response: ChangeState.Response):
        machine = node._state_machine    # rclpy has no public accessor of it
        label = request.transition.label
        ids = {t[0] for t in machine.available_transitions if not label or t[1] == label}
        wanted = request.transition.id
        if not ids or (not label and wanted not in ids):
            node.get_logger().warning(f'change_state {label or wanted} refused: not a '
                                      f"transition from '{machine.current_state[1]}'")
            response.success = False
            return response
        try:
            return change_state(request, response)
        except Exception as exc:  # noqa: BLE001 - the node must keep running
            node.get_logger().error(f'change_state {label or wanted} failed: {exc}')
            on_failure()
            response.success = False
            return response
    service.callback = wrap(guarded)


# -- configuration files ------------------------------------------------------------------
def load_named_scenario(name: str, scenarios_file: str = '',
                        duration_s: float = 0.0) -> ScenarioParams:
    """Return a scenario by name (:func:`hydraulic_arc.core.setup_config.load_scenario`).

    :raises ConfigError: for an unknown name or a bad file.
    """
    return load_scenario(name, CONFIG_DIR, duration_s, scenarios_file)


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
    steps/s (docs/nodes.md). Its own ``spin()`` never returns to Python, so signals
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
              args: list[str] | None,
              executor_factory: Callable[[], Any] = make_executor) -> int:
    """Create nodes, spin them in one executor until Ctrl-C/SIGTERM, run their exit hooks.

    The package's one spin/shutdown path: every node's ``main`` comes here.

    :param factories: (node factory, ``on_exit(node)`` or None) per node, created in order;
        the exit hooks (the controller's 0 V) run in the same order, while the context is
        still valid.
    :param executor_factory: returns the executor to spin (called after ``rclpy.init``);
        default :func:`make_executor`, e.g. ``SingleThreadedExecutor`` for a node that
        needs ``spin_once`` semantics.
    :return: the process exit status, 0 on a clean stop, 1 on a configuration error.
    """
    stop = threading.Event()
    init(args, stop)
    nodes: list[tuple[Node, Callable[[Node], None] | None]] = []
    status = 0
    try:
        executor = executor_factory()
        for factory, on_exit in factories:
            node = factory()
            warn_undeclared(node)
            nodes.append((node, on_exit))
            executor.add_node(node)
        spin(executor, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except HydraulicArcError as exc:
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
        on_exit: Callable[[Node], None] | None = None,
        executor_factory: Callable[[], Any] = make_executor) -> int:
    """Create one node, spin it until Ctrl-C/SIGTERM, run ``on_exit`` (0 V) and clean up.

    :return: the process exit status, 0 on a clean stop, 1 on a configuration error.
    """
    return run_nodes([(node_factory, on_exit)], args, executor_factory)
