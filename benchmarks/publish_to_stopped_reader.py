"""Does a publish with the controller's command QoS block while its subscriber is stopped?

The check behind docs/reliability.md ("Soak results", seed 6): a reliable publisher with
``controller_node.command_qos`` publishes a Float64 every 2 ms for 2 s while a subscriber in
another process runs, 2 s while that process is stopped (SIGSTOP), 1 s after SIGCONT, and
prints the longest ``publish()`` of each phase. Run on localhost DDS:

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=66 python benchmarks/publish_to_stopped_reader.py
"""

import os
import signal
import subprocess
import sys
import time

import rclpy
from rclpy.node import Node
from std_msgs.msg import Float64

from hydraulic_arc.nodes.controller_node import ControllerNodeOptions, command_qos

SUBSCRIBER = """
import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64
rclpy.init()
node = Node('stopped_reader')
node.create_subscription(Float64, 'stopped_reader_topic', lambda m: None,
                         QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
executor = EventsExecutor()
executor.add_node(node)
executor.spin()
"""


def main() -> None:
    rclpy.init()
    node = Node('stopped_reader_publisher')
    pub = node.create_publisher(Float64, 'stopped_reader_topic',
                                command_qos(ControllerNodeOptions()))
    reader = subprocess.Popen([sys.executable, '-c', SUBSCRIBER])
    try:
        while pub.get_subscription_count() == 0:
            time.sleep(0.05)
        time.sleep(1.0)
        for phase, seconds in (('running', 2.0), ('stopped', 2.0), ('resumed', 1.0)):
            if phase == 'stopped':
                os.kill(reader.pid, signal.SIGSTOP)
            elif phase == 'resumed':
                os.kill(reader.pid, signal.SIGCONT)
            end, longest, count = time.monotonic() + seconds, 0.0, 0
            while time.monotonic() < end:
                start = time.perf_counter()
                pub.publish(Float64(data=1.0))
                longest = max(longest, time.perf_counter() - start)
                count += 1
                time.sleep(0.002)
            print(f'{phase}: {count} publishes, longest {longest * 1e3:.3f} ms', flush=True)
    finally:
        reader.kill()
        node.destroy_node()
        rclpy.shutdown()


if __name__ == '__main__':
    main()
