"""The in-process control loop: a hardware interface as ros2_control has one, without DDS.

``controller_node`` with ``hardware:=package.module:Class`` loads a class that talks to the
valve and the sensors itself (:mod:`~hydraulic_arc.hardware.interface`) and runs
read → the axis step → write in a thread of its own, clocked by absolute deadlines
(:mod:`~hydraulic_arc.hardware.loop`). Two interfaces ship: the simulated axis
(:mod:`~hydraulic_arc.hardware.sim`) and a UDP drive (:mod:`~hydraulic_arc.hardware.udp`,
with its device emulator :mod:`~hydraulic_arc.hardware.udp_device`). Every cycle goes to a
full-rate trace bag written by a process of its own (:mod:`~hydraulic_arc.hardware.trace`).

This tier imports the core and the bag writer, never rclpy.
"""
