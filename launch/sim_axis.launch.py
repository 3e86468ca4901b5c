"""Launch the simulated axis: actuator_sim_node and controller_node (what ``demo`` starts).

    ros2 launch hydraulic_arc sim_axis.launch.py scenario:=sine_dist controller:=arcv \
        gains:=controller.yaml mode:=realtime

Both nodes start by themselves here (``autostart``): the controller configures and
activates itself, the simulator starts stepping once the topics are matched. For a
lock-step run that equals ``simulate``, use ``python -m hydraulic_arc demo`` instead: it
activates the controller before it starts the simulator.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import LifecycleNode, Node


def generate_launch_description() -> LaunchDescription:
    """Return the simulator and the controller, sharing one namespace."""
    config = os.path.join(get_package_share_directory('hydraulic_arc'), 'config')
    scenario = LaunchConfiguration('scenario')
    mode = LaunchConfiguration('mode')
    namespace = LaunchConfiguration('namespace')
    lockstep = PythonExpression(["'", mode, "' == 'lockstep'"])
    return LaunchDescription([
        DeclareLaunchArgument('scenario', default_value='sine_dist'),
        DeclareLaunchArgument('controller', default_value='arcv'),
        DeclareLaunchArgument('gains', default_value='controller.yaml',
                              description='controller.yaml or controller_paper_gains.yaml'),
        DeclareLaunchArgument('mode', default_value='realtime',
                              description='lockstep or realtime'),
        DeclareLaunchArgument('period', default_value='0.002',
                              description='sample period (s) of both nodes'),
        DeclareLaunchArgument('namespace', default_value='axis'),
        Node(package='hydraulic_arc', executable='actuator_sim_node',
             name='actuator_sim_node', namespace=namespace, output='screen',
             parameters=[os.path.join(config, 'actuator_sim.yaml'),
                         {'mode': mode, 'scenario': scenario, 'autostart': True,
                          'sample_period_s': LaunchConfiguration('period')}]),
        LifecycleNode(package='hydraulic_arc', executable='controller_node',
                      name='controller_node', namespace=namespace, output='screen',
                      parameters=[PythonExpression(["'", config, "/' + '",
                                                    LaunchConfiguration('gains'), "'"]),
                                  {'control.controller': LaunchConfiguration('controller'),
                                   'control.sample_period_s': LaunchConfiguration('period'),
                                   'control.accel_filter_hz': 100.0,
                                   'scenario': scenario, 'autostart': True,
                                   'use_sim_time': lockstep}]),
    ])
