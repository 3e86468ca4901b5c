"""The ROS 2 nodes: thin wiring of the pure core (``hydraulic_arc``) to topics.

``controller_node`` (lifecycle), ``actuator_sim_node`` and ``recorder_node``; each module
has a ``main()`` that ``ros2 run hydraulic_arc NAME`` and ``python -m`` start. Only this
sub-package and ``hydraulic_arc.tools.demo`` import rclpy.
"""
