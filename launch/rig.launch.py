"""Launch the controller on a rig: controller_node and recorder_node, driver topics remapped.

    ros2 launch hydraulic_arc rig.launch.py sample_period_s:=0.001 \
        joint_states:=/axis_driver/joint_states pressure:=/axis_driver/load_pressure \
        command:=/axis_driver/valve_command output_dir:=$HOME/bags

Arguments:

- ``namespace`` (``axis``): one namespace per axis; the nodes are ``/<namespace>/...``;
- ``joint_states``: the driver's JointState with position and velocity: ``angle`` and
  ``velocity`` are both remapped to it (the recorder records it once);
- ``pressure`` (load pressure P_L), or ``pressure_a`` and ``pressure_b`` (chamber
  pressures; given both, they replace ``pressure``);
- ``command``: where the valve command goes;
- ``sample_period_s`` (required): the driver's sample period, the controller's T_s. For
  0.001 and 0.002 the shipped gains for that period (``config/controller_1ms.yaml``,
  ``controller_2ms.yaml``) are read after ``params_file`` unless ``gains_file`` says
  otherwise;
- ``params_file`` (``config/controller.yaml``) and ``gains_file`` (``auto``: the shipped
  file for the period; ``none``; or a path), read in that order, then the arguments here;
- ``sensor_qos`` (``reliable``, or ``best_effort``), ``scenario`` (what ``~/start_scenario``
  runs; activation holds the measured angle: no motion until commanded),
  ``max_stamp_skew_s``;
- ``output_dir`` (``.``) and ``record`` (``true``): every run is recorded there;
  ``max_bag_size`` (bytes) and ``max_bag_duration`` (s) split it as rosbag2 does (0: one
  file), ``snapshot_duration_s`` > 0 keeps only the last seconds in memory until
  ``~/snapshot``, ``trace_on_fault`` (``true``) writes a trace bag around each latched
  fault (recorder_node's parameters of the same names);
- ``thread_priority`` (SCHED_FIFO priority of the control thread, e.g. ``80``),
  ``lock_memory`` (``true``: mlockall) and ``cpu_affinity`` (cores, e.g. ``[3]`` or ``3``),
  named as ros2_control's controller_manager names them; empty: the params file's value
  (off by default). docs/realtime.md says what a rig needs for them.

The controller starts unconfigured: bring it up with ``ros2 lifecycle set
/axis/controller_node configure`` and ``... activate`` once the driver runs (the README,
"Rig bring-up").
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

#: Overlays of tuned gains for other sample periods (hydraulic_arc.core.setup_config).
PERIOD_GAINS = {0.001: 'controller_1ms.yaml', 0.002: 'controller_2ms.yaml'}
#: controller_node parameter that selects the pressure input: load_pressure or the two
#: chamber pressures (set to 'chambers' when pressure_a and pressure_b are given).
PRESSURE_INPUT_PARAMETER = 'pressure_source'
#: valve_message choices of controller_node and the message type each puts on valve_command.
VALVE_TYPES = {'float64': 'std_msgs/msg/Float64',
               'float64_multi_array': 'std_msgs/msg/Float64MultiArray'}
#: controller_node parameter that selects reliable or best-effort sensor subscriptions.
SENSOR_QOS_PARAMETER = 'sensor_qos'

ARGUMENTS = (
    ('namespace', 'axis', 'namespace of the axis (one per axis)'),
    ('joint_states', 'joint_states', "driver JointState with position and velocity (both "
     "'angle' and 'velocity' are remapped to it)"),
    ('pressure', 'load_pressure', 'driver FluidPressure with the load pressure P_L (Pa)'),
    ('pressure_a', '', 'driver FluidPressure of chamber A (Pa); with pressure_b, replaces '
     'pressure'),
    ('pressure_b', '', 'driver FluidPressure of chamber B (Pa)'),
    ('command', 'valve_command', 'where the valve command goes'),
    ('params_file', '', 'controller params file; empty: config/controller.yaml'),
    ('gains_file', 'auto', "auto: the shipped gains for sample_period_s; none; or a path"),
    ('sample_period_s', None, "the driver's sample period (s): the controller's T_s"),
    ('sensor_qos', 'reliable', 'reliable, or best_effort for a driver that publishes best '
     'effort (SensorDataQoS): the controller and the recorder subscribe so'),
    ('scenario', '', "the scenario that ~/start_scenario runs (empty: the params file's); "
     'activation itself holds the measured angle (reference_mode hold)'),
    ('max_stamp_skew_s', '0.0', '> 0 when the driver does not stamp the pressures with the '
     'joint state stamp'),
    ('valve_message', 'float64', 'float64 (std_msgs/Float64), or float64_multi_array for '
     "ros2_control's forward_command_controller: the controller sends it, the recorder "
     'records it so'),
    ('output_dir', '.', 'folder for the bag of the run (must exist)'),
    ('record', 'true', 'record the run with recorder_node'),
    ('thread_priority', '', "SCHED_FIFO priority (1-99) of the controller's control thread "
     "and its middleware threads; empty: the params file's (0: off)"),
    ('recorder_priority', '0', 'SCHED_FIFO priority (1-99) of recorder_node, below the '
     "controller's and the driver's (0: the normal scheduler)"),
    ('max_bag_size', '0', 'split the recording into files of this many bytes (at least 1024; '
     '0: no split by size); a split recording is a rosbag2 folder'),
    ('max_bag_duration', '0', 'split the recording into files of this many seconds (0: no '
     'split by duration)'),
    ('snapshot_duration_s', '0.0', '> 0: keep the last this many seconds in memory and write '
     'them only on ~/snapshot (no recording otherwise)'),
    ('trace_on_fault', 'true', 'write a trace bag around each latched fault beside the bags'),
    ('lock_memory', '', "true: the controller locks its memory (mlockall); empty: the params "
     "file's (false)"),
    ('cpu_affinity', '', "cores for the controller's threads, e.g. [3] or 2,3; empty: "
     "the params file's (any core)"),
)


def realtime_overrides(context) -> dict:
    """Return the controller's real-time parameters given as arguments (none: the file's)."""
    value = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    out = {}
    if value('thread_priority'):
        try:
            out['thread_priority'] = int(value('thread_priority'))
        except ValueError:
            raise RuntimeError(f"thread_priority: not an integer: {value('thread_priority')!r}")
    if value('lock_memory'):
        flag = value('lock_memory').lower()
        if flag not in ('true', 'false', '1', '0', 'yes', 'no'):
            raise RuntimeError(f'lock_memory: not true or false: {flag!r}')
        out['lock_memory'] = flag in ('true', '1', 'yes')
    if value('cpu_affinity'):
        text = value('cpu_affinity').strip().strip('[]')
        try:
            out['cpu_affinity'] = [int(core) for core in text.split(',') if core.strip()]
        except ValueError:
            raise RuntimeError(f"cpu_affinity: not a list of cores: {value('cpu_affinity')!r}")
    return out


def recorder_priority(text: str) -> int:
    """Return the recorder's thread_priority from its argument (one-line error if bad)."""
    try:
        priority = int(text or 0)
    except ValueError:
        raise RuntimeError(f'recorder_priority: not an integer: {text!r}')
    if not 0 <= priority <= 99:
        raise RuntimeError(f'recorder_priority: {priority} is not in 0..99')
    return priority


def recorder_recording(context) -> dict:
    """Return the recorder's split, snapshot and trace parameters (one-line error if bad)."""
    value = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    out = {}
    for name, kind in (('max_bag_size', int), ('max_bag_duration', int),
                       ('snapshot_duration_s', float)):
        try:
            out[name] = kind(value(name))
        except ValueError:
            raise RuntimeError(f'{name}: not {"an integer" if kind is int else "a number"}: '
                               f'{value(name)!r}') from None
    flag = value('trace_on_fault').lower()
    if flag not in ('true', 'false', '1', '0', 'yes', 'no'):
        raise RuntimeError(f'trace_on_fault: not true or false: {value("trace_on_fault")!r}')
    out['trace_on_fault'] = flag in ('true', '1', 'yes')
    return out


def recorder_topics(valve_type: str) -> list:
    """Return recorder_node's default topics with valve_command of the type that is sent."""
    from hydraulic_arc.bags.recording import RECORDER_TOPICS

    return [f'valve_command:{valve_type}' if topic == 'valve_command' else topic
            for topic in RECORDER_TOPICS]


def config_dir() -> str:
    """Return the installed config folder of the package."""
    return os.path.join(get_package_share_directory('hydraulic_arc'), 'config')


def gains_files(gains_file: str, sample_period_s: float, config: str) -> list:
    """Return the params files read after params_file for this gains_file and period."""
    if gains_file == 'none' or not gains_file:
        return []
    if gains_file != 'auto':
        return [gains_file]
    for period, name in PERIOD_GAINS.items():
        if abs(sample_period_s - period) <= 1e-9:
            return [os.path.join(config, name)]
    return []


def remappings(context) -> list:
    """Return the controller's remappings, which the recorder shares."""
    value = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    remaps = [('angle', value('joint_states')), ('velocity', value('joint_states')),
              ('valve_command', value('command'))]
    if value('pressure_a') and value('pressure_b'):
        remaps += [('pressure_a', value('pressure_a')), ('pressure_b', value('pressure_b'))]
    else:
        remaps.append(('load_pressure', value('pressure')))
    return remaps


def nodes(context) -> list:
    """Return the controller (lifecycle, not activated) and the recorder."""
    value = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    config = config_dir()
    try:
        period = float(value('sample_period_s'))
    except ValueError:
        raise RuntimeError(f"sample_period_s: not a number: {value('sample_period_s')!r}")
    chambers = bool(value('pressure_a') and value('pressure_b'))
    params_file = value('params_file') or os.path.join(config, 'controller.yaml')
    overrides = {'control.sample_period_s': period, 'autostart': False,
                 'reference_mode': 'hold',      # no motion until commanded
                 'max_stamp_skew_s': float(value('max_stamp_skew_s'))}
    if chambers:
        overrides[PRESSURE_INPUT_PARAMETER] = 'chambers'
    if value('sensor_qos') != 'reliable':
        overrides[SENSOR_QOS_PARAMETER] = value('sensor_qos')
    if value('scenario'):
        overrides['scenario'] = value('scenario')
    valve_type = VALVE_TYPES.get(value('valve_message'))
    if valve_type is None:
        raise RuntimeError(f"valve_message: {value('valve_message')!r} is not one of "
                           f"{', '.join(VALVE_TYPES)}")
    overrides['valve_message'] = value('valve_message')
    overrides.update(realtime_overrides(context))
    remaps = remappings(context)
    namespace = value('namespace')
    actions = [LifecycleNode(
        package='hydraulic_arc', executable='controller_node', name='controller_node',
        namespace=namespace, output='screen',
        parameters=[params_file, *gains_files(value('gains_file'), period, config), overrides],
        remappings=remaps)]
    if value('record').lower() in ('true', '1', 'yes'):
        actions.append(Node(
            package='hydraulic_arc', executable='recorder_node', name='recorder_node',
            namespace=namespace, output='screen', remappings=remaps,
            parameters=[{'output_dir': value('output_dir'), 'sample_period_s': period,
                         'sensor_qos': value('sensor_qos'),
                         'thread_priority': recorder_priority(value('recorder_priority')),
                         'topics': recorder_topics(valve_type),
                         **recorder_recording(context)}]))
    return actions


def generate_launch_description() -> LaunchDescription:
    """Return the arguments and the nodes (built once the arguments are known)."""
    declared = []
    for name, default, description in ARGUMENTS:
        # No default: required (ros2 launch refuses to start without it).
        kwargs = {} if default is None else {'default_value': default}
        declared.append(DeclareLaunchArgument(name, description=description, **kwargs))
    return LaunchDescription(declared + [OpaqueFunction(function=nodes)])

