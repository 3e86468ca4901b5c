"""Test helper: controller_node in this process, its sensor callbacks called directly.

Usage: python drain_probe.py. The node's subscriptions are swapped for queues that count
their takes (``_drains``: what ``_on_sensor`` takes a backlog from), so what one sample and
one backlog cost in takes, and which sample is answered, can be read off exactly. Prints
one JSON line:

- ``steady``: for 100 fresh samples (stamped 50 µs before their callbacks, 1 ms apart),
  the takes made by the JointState callbacks and by the FluidPressure callbacks, and the
  answers;
- ``backlog``: after 10 ms without a callback (the process stalled), the 10 samples of
  those 10 ms wait; the executor hands over the oldest JointState first, then the oldest
  FluidPressure: the takes and answers of each of the two callbacks, the samples skipped,
  and the answered sample's stamp against the newest one's;
- ``arrival``: then a JointState stamped 10 s before the newest sample, which completes no
  sample and latches ``stamp_implausible`` on arrival: the commands (volts) and
  ``valve_enable`` values that its own callback published;
- ``faulted`` and ``reason``, before that message.
"""

import json
import sys
import time

sys.path.insert(0, __file__.rsplit('/', 2)[0])

import rclpy  # noqa: E402

from hydraulic_arc.bags.wire import (CdrMessage, fluid_pressure_template,  # noqa: E402
                                     joint_state_template, parse_float64)
from hydraulic_arc.nodes import controller_node  # noqa: E402
from hydraulic_arc.tools.relay import _controller_arguments  # noqa: E402

PERIOD_NS = 1_000_000


class Queue:
    """Stands in for a subscription's handle in ``_drains``: ``with handle`` and its takes."""

    def __init__(self, msg_type) -> None:
        self.msg_type = msg_type
        self.waiting: list[bytes] = []
        self.takes = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def take_message(self, msg_type, raw: bool):
        self.takes += 1
        return (self.waiting.pop(0), None) if self.waiting else None


def main() -> int:
    controller_node._TRANSPORT_SET = controller_node.keep_off_shared_memory()
    rclpy.init(args=['--ros-args', *_controller_arguments(PERIOD_NS * 1e-9)])
    node = controller_node.ControllerNode()
    try:
        node.stop_watchdog()
        callbacks = {sub.topic_name.rsplit('/', 1)[-1]: sub.callback
                     for sub in node._sensor_subs}
        on_joint, on_pressure = callbacks['angle'], callbacks['load_pressure']
        queues = [Queue(msg_type) for _, _, msg_type, _ in node._drains]
        node._drains = [(queue, queue.take_message, msg_type, handler)
                        for queue, (_, _, msg_type, handler) in zip(queues, node._drains)]
        joint_queue, pressure_queue = queues     # the order of _subscribe: angle first
        joint = CdrMessage(joint_state_template(['vane'], n_position=1, n_velocity=1), None)
        pressure = CdrMessage(fluid_pressure_template(), None)
        axis = node.axis

        def takes() -> int:
            return sum(q.takes for q in queues)

        start_ns = (time.time_ns() // PERIOD_NS + 5) * PERIOD_NS
        steady = {'joint_takes': 0, 'pressure_takes': 0, 'answers': 0}
        k = 0
        for k in range(100):
            stamp = start_ns + k * PERIOD_NS
            while time.time_ns() < stamp + 50_000:
                pass
            answered, before = axis.samples, takes()
            on_joint(joint.pack(stamp))
            steady['joint_takes'] += takes() - before
            before = takes()
            on_pressure(pressure.pack(stamp))
            steady['pressure_takes'] += takes() - before
            steady['answers'] += axis.samples - answered
        # 10 ms without a callback; then the 10 samples stamped meanwhile wait.
        stamps = [start_ns + (k + 1 + i) * PERIOD_NS for i in range(10)]
        while time.time_ns() < stamps[-1] + 50_000:
            pass
        joint_queue.waiting = [joint.pack(s) for s in stamps[1:]]
        pressure_queue.waiting = [pressure.pack(s) for s in stamps[1:]]
        skipped, answered, before = axis.skipped, axis.samples, takes()
        on_joint(joint.pack(stamps[0]))
        backlog = {'joint_takes': takes() - before, 'joint_answers': axis.samples - answered}
        answered, before = axis.samples, takes()
        on_pressure(pressure.pack(stamps[0]))
        backlog.update(pressure_takes=takes() - before,
                       pressure_answers=axis.samples - answered,
                       skipped=axis.skipped - skipped,
                       answered_behind_newest_ns=stamps[-1] - axis.stamp_ns,
                       left_waiting=len(joint_queue.waiting) + len(pressure_queue.waiting))
        faulted, reason = axis.supervisor.faulted, axis.supervisor.reason
        # A message stamped far back: stamp_implausible on arrival, no sample to answer.
        sent, enables = [], []
        node._command_pub.publish = lambda message: sent.append(parse_float64(message))
        node._enable_pub.publish = lambda message: enables.append(message.data)
        on_joint(joint.pack(stamps[-1] - 10_000_000_000))
        arrival = {'commands': sent, 'enables': enables,
                   'latched': axis.supervisor.reason}
        print(json.dumps({'steady': steady, 'backlog': backlog, 'arrival': arrival,
                          'faulted': faulted, 'reason': reason}), flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
