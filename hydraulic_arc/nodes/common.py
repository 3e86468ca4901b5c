"""Helpers the nodes share: parameters from dataclass metadata, QoS, time, start-up, spin.

Nothing here holds control logic; it converts between the pure core (float seconds,
frozen dataclasses) and ROS (nanosecond stamps, parameter descriptors, messages).
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import signal
from typing import Any, Callable, Iterable, Mapping

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from hydraulic_arc.params import CONFIG_DIR, ConfigError, ScenarioParams
from hydraulic_arc.setup_config import load_scenarios

#: Sensors and valve command: reliable, so that a lock-step loop never loses a sample.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE,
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
          'bool': ParameterType.PARAMETER_BOOL, 'str': ParameterType.PARAMETER_STRING}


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


# -- parameters ----------------------------------------------------------------------------
def descriptor(f: dataclasses.Field, name: str) -> ParameterDescriptor:
    """Return the ROS parameter descriptor of a ``hydraulic_arc.params.spec`` field."""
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
        node.declare_parameter(name, f.default, descriptor(f, name))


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
def _sigterm_as_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def init(args: list[str] | None) -> None:
    """Initialise rclpy so that Ctrl-C and SIGTERM leave the context usable in ``finally``.

    rclpy's own handlers shut the context down at once, after which a node can no longer
    publish its 0 V. Here both signals raise KeyboardInterrupt in the spinning thread
    instead (the nodes' timers wake the executor within a fraction of a second).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGTERM, _sigterm_as_interrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)


def make_executor():
    """Return the single-threaded executor.

    rclpy's experimental EventsExecutor was tried: with it, steady-clock timers did not
    fire and SIGTERM did not end the spin, so the watchdog and the 0 V on exit would be
    lost. ``HYDRAULIC_ARC_EXECUTOR=events`` still selects it, for measurements.
    """
    if os.environ.get('HYDRAULIC_ARC_EXECUTOR', 'single') == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def run(node_factory: Callable[[], Node], args: list[str] | None,
        on_exit: Callable[[Node], None] | None = None) -> int:
    """Create a node, spin it until Ctrl-C/SIGTERM, run ``on_exit`` (0 V) and clean up.

    :return: the process exit status, 0 on a clean stop, 1 on a configuration error.
    """
    init(args)
    node = None
    status = 0
    try:
        node = node_factory()
        executor = make_executor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as exc:
        print(f'error: {exc}', flush=True)
        status = 1
    finally:
        if node is not None:
            if on_exit is not None and rclpy.ok():
                on_exit(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return status
