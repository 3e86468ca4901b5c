"""Launch the controller on a rig: controller_node and recorder_node, driver topics remapped.

    ros2 launch hydraulic_arc rig.launch.py joint_states:=/axis_driver/joint_states \
        pressure:=/axis_driver/load_pressure command:=/axis_driver/valve_command

A driver that publishes one sensor_msgs/JointState with both position and velocity is
served by remapping ``angle`` and ``velocity`` to that same topic. The controller starts
unconfigured: bring it up with ``ros2 lifecycle set /axis/controller_node configure`` and
``... activate`` once the driver runs (the README, "ROS 2 nodes", "Rig bring-up").
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node


def generate_launch_description() -> LaunchDescription:
    """Return the controller (lifecycle, not activated) and the recorder."""
    config = os.path.join(get_package_share_directory('hydraulic_arc'), 'config')
    namespace = LaunchConfiguration('namespace')
    joint_states = LaunchConfiguration('joint_states')
    remaps = [('angle', joint_states), ('velocity', joint_states),
              ('load_pressure', LaunchConfiguration('pressure')),
              ('valve_command', LaunchConfiguration('command'))]
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='axis'),
        DeclareLaunchArgument('joint_states', default_value='joint_states',
                              description='driver JointState with position and velocity'),
        DeclareLaunchArgument('pressure', default_value='load_pressure'),
        DeclareLaunchArgument('command', default_value='valve_command'),
        DeclareLaunchArgument('scenario', default_value='sine'),
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(config, 'controller.yaml')),
        DeclareLaunchArgument('max_stamp_skew_s', default_value='0.0',
                              description='> 0 when the driver does not stamp the pressure '
                              'with the joint state stamp'),
        LifecycleNode(package='hydraulic_arc', executable='controller_node',
                      name='controller_node', namespace=namespace, output='screen',
                      parameters=[LaunchConfiguration('params_file'),
                                  {'scenario': LaunchConfiguration('scenario'),
                                   'max_stamp_skew_s': LaunchConfiguration('max_stamp_skew_s'),
                                   'autostart': False}],
                      remappings=remaps),
        Node(package='hydraulic_arc', executable='recorder_node', name='recorder_node',
             namespace=namespace, output='screen', remappings=remaps),
    ])
