"""Launch the simulated axis: actuator_sim_node, controller_node and recorder_node.

    ros2 launch hydraulic_arc sim_axis.launch.py scenario:=sine_dist controller:=arcv \
        gains:=controller.yaml mode:=realtime sample_period_s:=0.002 output_dir:=/tmp

The simulator and the controller start by themselves here (``autostart``): the controller
configures and activates itself and tracks the scenario, the simulator starts stepping once
the topics are matched. Every run is recorded (``record``, on by default) into
``output_dir``. ``sample_period_s`` is the period of all three nodes (``period``, its old
name, still works); at 0.001 and 0.002 the shipped gains for that period
(``config/controller_1ms.yaml``, ``controller_2ms.yaml``) are read after ``gains``. For a
lock-step run that equals ``simulate``, use ``python -m hydraulic_arc demo`` instead: it
activates the controller before it starts the simulator.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

#: Overlays of tuned gains for other sample periods (hydraulic_arc.core.setup_config).
PERIOD_GAINS = {0.001: 'controller_1ms.yaml', 0.002: 'controller_2ms.yaml'}

ARGUMENTS = (
    ('scenario', 'sine_dist', 'scenario of config/scenarios.yaml'),
    ('controller', 'arcv', 'arcv, dcarc or pid'),
    ('gains', 'controller.yaml', 'controller.yaml or controller_paper_gains.yaml'),
    ('mode', 'realtime', 'lockstep or realtime'),
    ('period', '0.002', 'old name of sample_period_s'),
    ('sample_period_s', LaunchConfiguration('period'), 'sample period (s) of the nodes'),
    ('namespace', 'axis', 'namespace of the axis'),
    ('record', 'true', 'record the run with recorder_node'),
    ('output_dir', '.', 'folder for the bag of the run (must exist)'),
)


def nodes(context) -> list:
    """Return the simulator, the controller and (with ``record``) the recorder."""
    value = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    config = os.path.join(get_package_share_directory('hydraulic_arc'), 'config')
    period = float(value('sample_period_s'))
    mode = value('mode')
    lockstep = mode == 'lockstep'
    namespace = value('namespace')
    gains = [os.path.join(config, value('gains'))]
    overlay = next((name for p, name in PERIOD_GAINS.items() if abs(period - p) <= 1e-9), None)
    if overlay is not None and value('gains') == 'controller.yaml':
        gains.append(os.path.join(config, overlay))
    control = {'control.controller': value('controller'), 'control.sample_period_s': period}
    if overlay is None and period > 1e-3:
        # The files' 300 Hz estimator filter of (39) must stay below Nyquist (0.5/T_s).
        control['control.accel_filter_hz'] = 0.2 / period
    actions = [
        Node(package='hydraulic_arc', executable='actuator_sim_node',
             name='actuator_sim_node', namespace=namespace, output='screen',
             parameters=[os.path.join(config, 'actuator_sim.yaml'),
                         {'mode': mode, 'scenario': value('scenario'), 'autostart': True,
                          'sample_period_s': period}]),
        LifecycleNode(package='hydraulic_arc', executable='controller_node',
                      name='controller_node', namespace=namespace, output='screen',
                      parameters=[*gains,
                                  {**control, 'scenario': value('scenario'),
                                   # the simulated axis tracks its scenario at activation
                                   'reference_mode': 'scenario',
                                   'autostart': True, 'use_sim_time': lockstep}]),
    ]
    if value('record').lower() in ('true', '1', 'yes'):
        actions.append(Node(
            package='hydraulic_arc', executable='recorder_node', name='recorder_node',
            namespace=namespace, output='screen',
            parameters=[{'output_dir': value('output_dir'), 'sample_period_s': period,
                         'use_sim_time': lockstep}]))
    return actions


def generate_launch_description() -> LaunchDescription:
    """Return the arguments and the nodes (built once the arguments are known)."""
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=description)
         for name, default, description in ARGUMENTS] + [OpaqueFunction(function=nodes)])
