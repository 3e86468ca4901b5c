"""Launch the in-process loop: the UDP drive and controller_node with its hardware interface.

    ros2 launch hydraulic_arc hardware.launch.py sample_period_s:=0.0002 \
        trace_dir:=$HOME/traces thread_priority:=71 device_priority:=70

controller_node runs read → step → write in a control thread of its own, through
``hydraulic_arc.hardware.udp:UdpAxis``; no sensor or command topic is in the loop. With
``device:=true`` (the default) the emulated drive (``udp_device``: the simulated axis on its
own clock, with its own watchdog) is started beside it, as a real drive would be powered;
on a rig set ``device:=false`` and ``device_host``/``device_port`` to the drive, or
``hardware`` to the rig's own interface class and its ``hardware_params`` in
``params_file``.

Arguments:

- ``namespace`` (``axis``);
- ``sample_period_s`` (required): the loop's period, the controller's T_s (0.0002 is the
  paper's); the shipped gains for 1 and 2 ms are read after ``params_file`` (``gains_file``
  ``auto``), as in rig.launch.py;
- ``hardware`` (``hydraulic_arc.hardware.udp:UdpAxis``), ``device`` (``true``),
  ``device_host`` (``127.0.0.1``), ``device_port`` (``47100``), ``device_priority``
  (SCHED_FIFO of the emulated drive, ``0``: normal), ``device_watchdog_s`` (``0.02``);
- ``params_file``, ``gains_file``, ``scenario``;
- ``sensor_timeout_s`` (``0.02``): a drive's samples are judged in cycles, not in the
  quarter second the topic mode allows DDS;
- ``trace_dir`` (``.``; empty: no trace): the full-rate trace of every cycle;
  ``monitor_period_s`` (``0.02``): the decimated topics for live views (50 Hz);
- ``thread_priority``, ``lock_memory``, ``cpu_affinity``: the control thread's, as in
  rig.launch.py.

The controller starts unconfigured: ``ros2 lifecycle set /axis/controller_node configure``
and ``... activate`` bring the loop up.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

PERIOD_GAINS = {0.001: 'controller_1ms.yaml', 0.002: 'controller_2ms.yaml'}
UDP_INTERFACE = 'hydraulic_arc.hardware.udp:UdpAxis'

ARGUMENTS = (
    ('namespace', 'axis', 'namespace of the axis (one per axis)'),
    ('sample_period_s', None, "the loop's period (s): the controller's T_s"),
    ('hardware', UDP_INTERFACE, "the hardware interface 'package.module:Class'"),
    ('device', 'true', 'start the emulated UDP drive (false: a real drive answers)'),
    ('device_host', '127.0.0.1', "the UDP drive's address"),
    ('device_port', '47100', "the UDP drive's port"),
    ('device_priority', '0', 'SCHED_FIFO priority of the emulated drive (0: normal)'),
    ('device_watchdog_s', '0.02', "the emulated drive zeroes its valve after this long "
     'without a command'),
    ('params_file', '', 'controller params file; empty: config/controller.yaml'),
    ('gains_file', 'auto', 'auto: the shipped gains for sample_period_s; none; or a path'),
    ('scenario', '', "the scenario that ~/start_scenario runs (empty: the params file's)"),
    ('sensor_timeout_s', '0.02', 'no new sample for this long latches sensor_timeout'),
    ('trace_dir', '.', 'folder of the full-rate trace bags (empty: no trace)'),
    ('monitor_period_s', '0.02', 'period of the decimated controller_state and joint_states'),
    ('thread_priority', '', "SCHED_FIFO priority (1-99) of the control thread; empty: the "
     "params file's (0: off)"),
    ('lock_memory', '', "true: mlockall; empty: the params file's (false)"),
    ('cpu_affinity', '', "cores of the control thread, e.g. [3]; empty: any"),
)


def _value(context, name: str) -> str:
    return LaunchConfiguration(name).perform(context)


def _number(context, name: str, kind=float):
    text = _value(context, name)
    try:
        return kind(text)
    except ValueError:
        raise RuntimeError(f'{name}: not {"an integer" if kind is int else "a number"}: '
                           f'{text!r}') from None


def _flag(context, name: str) -> bool:
    text = _value(context, name).lower()
    if text not in ('true', 'false', '1', '0', 'yes', 'no'):
        raise RuntimeError(f'{name}: not true or false: {text!r}')
    return text in ('true', '1', 'yes')


def nodes(context) -> list:
    """Return the emulated drive (device:=true) and the controller (not activated)."""
    config = os.path.join(get_package_share_directory('hydraulic_arc'), 'config')
    period = _number(context, 'sample_period_s')
    hardware = _value(context, 'hardware')
    if ':' not in hardware:
        raise RuntimeError(f"hardware: give it as 'package.module:Class', got {hardware!r}")
    port = _number(context, 'device_port', int)
    if not 0 < port < 65536:
        raise RuntimeError(f'device_port: {port} is not in 1..65535')
    overrides = {'control.sample_period_s': period, 'autostart': False,
                 'reference_mode': 'hold',          # no motion until commanded
                 'hardware': hardware, 'trace_dir': _value(context, 'trace_dir'),
                 'monitor_period_s': _number(context, 'monitor_period_s'),
                 'safety.sensor_timeout_s': _number(context, 'sensor_timeout_s')}
    if hardware == UDP_INTERFACE:
        overrides.update({'hardware_params.device_host': _value(context, 'device_host'),
                          'hardware_params.device_port': port})
    if _value(context, 'scenario'):
        overrides['scenario'] = _value(context, 'scenario')
    if _value(context, 'thread_priority'):
        overrides['thread_priority'] = _number(context, 'thread_priority', int)
    if _value(context, 'lock_memory'):
        overrides['lock_memory'] = _flag(context, 'lock_memory')
    if _value(context, 'cpu_affinity'):
        text = _value(context, 'cpu_affinity').strip().strip('[]')
        try:
            overrides['cpu_affinity'] = [int(c) for c in text.split(',') if c.strip()]
        except ValueError:
            raise RuntimeError(f'cpu_affinity: not a list of cores: {text!r}') from None
    params_file = _value(context, 'params_file') or os.path.join(config, 'controller.yaml')
    gains = _value(context, 'gains_file')
    files = [params_file]
    if gains == 'auto':
        files += [os.path.join(config, name) for p, name in PERIOD_GAINS.items()
                  if abs(period - p) <= 1e-9]
    elif gains and gains != 'none':
        files.append(gains)
    namespace = _value(context, 'namespace')
    actions = []
    if _flag(context, 'device'):
        actions.append(Node(
            package='hydraulic_arc', executable='udp_device', name='udp_device',
            namespace=namespace, output='screen',
            arguments=['--host', _value(context, 'device_host'), '--port', str(port),
                       '--rate', repr(1.0 / period),
                       '--watchdog-s', repr(_number(context, 'device_watchdog_s')),
                       '--rt-priority', str(_number(context, 'device_priority', int))]))
    actions.append(LifecycleNode(
        package='hydraulic_arc', executable='controller_node', name='controller_node',
        namespace=namespace, output='screen', parameters=[*files, overrides]))
    return actions


def generate_launch_description() -> LaunchDescription:
    """Return the arguments and the nodes (built once the arguments are known)."""
    declared = []
    for name, default, description in ARGUMENTS:
        kwargs = {} if default is None else {'default_value': default}
        declared.append(DeclareLaunchArgument(name, description=description, **kwargs))
    return LaunchDescription(declared + [OpaqueFunction(function=nodes)])
