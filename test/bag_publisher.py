"""Test helper: publish a bag's messages in order at full speed, like a lock-step run.

Usage: python bag_publisher.py BAG [--wait-subscribers N] [--subscriber-timeout S]
[--until-recorded S] [--linger S] [--paced]. Publishes each message's CDR bytes as recorded (no
pacing: the lock-step loop never waits on a clock); ``--paced`` publishes each message at its
log time after the first, as a driver at the bag's rate does (a sleep until each sample's time).

``--until-recorded S`` keeps the publisher (and so its reliable writers, which still hold
unacknowledged samples) alive until ``recorder_node`` reports on ``/diagnostics`` that it
has written at least as many messages per topic as were published, for at most S seconds.
Exit status: 0 done, 2 no subscribers came, 3 the recorder did not get everything in time.
"""

import argparse
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

sys.path.insert(0, __file__.rsplit('/', 2)[0])

from hydraulic_arc.tools import analysis  # noqa: E402
from hydraulic_arc.nodes.recorder_node import _message_class  # noqa: E402

#: Name of the recorder's DiagnosticStatus (``<node name>: bag``).
RECORDER_STATUS = 'recorder_node: bag'


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument('bag')
    parser.add_argument('--wait-subscribers', type=int, default=1)
    parser.add_argument('--subscriber-timeout', type=float, default=60.0)
    parser.add_argument('--until-recorded', type=float, default=0.0, metavar='S')
    parser.add_argument('--linger', type=float, default=1.0)
    parser.add_argument('--paced', action='store_true')
    args = parser.parse_args()
    raw = analysis.load_raw(args.bag)
    order = []
    for topic, item in raw.items():
        for log, data in zip(item.log_times_ns, item.data):
            order.append((log, topic, data))
    order.sort(key=lambda e: e[0])  # stable: keeps the per-sample topic order
    rclpy.init()
    node = rclpy.create_node('bag_publisher')
    try:
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        pubs = {t: node.create_publisher(_message_class(item.msg_type), t, qos)
                for t, item in raw.items()}
        deadline = time.monotonic() + args.subscriber_timeout
        while not all(p.get_subscription_count() >= args.wait_subscribers
                      for p in pubs.values()):
            if time.monotonic() > deadline:
                print(f'no subscribers after {args.subscriber_timeout} s', flush=True)
                return 2
            time.sleep(0.05)
        time.sleep(0.5)
        start = time.perf_counter()
        first = order[0][0] if order else 0
        for log, topic, data in order:
            if args.paced:
                delay = start + (log - first) * 1e-9 - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            pubs[topic].publish(data)
        wall = time.perf_counter() - start
        print(f'published {len(order)} messages in {wall:.3f} s '
              f'({len(order) / wall:.0f} msg/s)', flush=True)
        if args.until_recorded > 0:
            want = {t: len(item.data) for t, item in raw.items()}
            if not _wait_recorded(node, want, args.until_recorded):
                return 3
        time.sleep(args.linger)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _wait_recorded(node, want, timeout_s):
    """Spin until the recorder's /diagnostics counts reach ``want``; False on timeout."""
    seen = {}

    def on_diagnostics(msg):
        for status in msg.status:
            if status.name == RECORDER_STATUS:
                seen.update({kv.key[len('count '):]: int(kv.value) for kv in status.values
                             if kv.key.startswith('count ')})

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        rclpy.spin_once(node, timeout_sec=0.2)
        if all(seen.get(t, 0) >= n for t, n in want.items()):
            print(f'recorder has them all after {time.monotonic() - start:.1f} s: {seen}',
                  flush=True)
            return True
    print(f'recorder counts after {timeout_s} s: {seen}, want {want}', flush=True)
    return False


if __name__ == '__main__':
    raise SystemExit(main())
