"""The rclpy floor of the per-sample path, measured on its own, and the node's Python path.

``python -m benchmarks.relay_floor`` (from the repository root, or ``python
benchmarks/relay_floor.py`` with the package installed):

- ``measure [RATE [ROUNDS]] [--rt-priority P]``: the relay floor and controller_node side by
  side, in rounds (:func:`hydraulic_arc.tools.relay.measure_relay_floor`, what ``bench``
  reports as ``controller_cpu_us_per_sample``); prints the figures as JSON;
- ``python-path [SAMPLES] [--no-publish] [--sleep]``: controller_node in this process, its
  sensor callbacks called directly, without an executor or DDS (:func:`python_path_main`);
- ``relay [--look]``, ``driver RATE SAMPLES WARMUP``: the two roles of the measurement
  (:mod:`hydraulic_arc.tools.relay`), for running them by hand.

Starts DDS on localhost only (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import time
from typing import Any

from hydraulic_arc.core.errors import HydraulicArcError
from hydraulic_arc.tools import relay
from hydraulic_arc.tools.localhost_dds import localhost_env

#: The root of the source tree that holds this folder.
ROOT = pathlib.Path(__file__).resolve().parents[1]


# -- the Python path alone ------------------------------------------------------------------
def python_path_main(samples: int, rate_hz: float = 1000.0, publish: bool = True,
                     sleep: bool = False) -> int:
    """Run controller_node in this process and call its sensor callbacks directly.

    No executor and no driver: each sample's JointState and FluidPressure bytes (stamped
    with the wall clock, 50 µs before they are handed over) go to the subscriptions'
    callbacks as the executor would hand them over, and the thread's CPU time over the
    calls is what the node's Python path costs per sample, its two publish calls included
    (to no subscriber). Prints one JSON line: ``python_us_per_sample`` (the mean),
    ``python_us_min`` and ``python_us_p5`` (the fastest sample and the 5th percentile: on a
    machine whose speed drifts from one second to the next, these compare two trees run at
    once far better than the mean), ``python_us_p50``,
    ``samples``, ``answered`` (states the node counted), ``sleep``, ``faulted`` and its
    ``reason``.

    :param publish: False: the two publish calls return at once, so only the node's own
        Python is measured (``python-path N --no-publish``).
    :param sleep: sleep between the samples, as the running node waits in its executor,
        instead of spinning on the clock (``python-path N --sleep``): the node's Python
        then runs cold, its code and data fetched again after each wait, as it does under a
        driver (docs/per-sample-path.md, "The cold path").
    """
    import rclpy

    from hydraulic_arc.bags.wire import CdrMessage, fluid_pressure_template, joint_state_template
    from hydraulic_arc.nodes import controller_node

    controller_node._TRANSPORT_SET = controller_node.keep_off_shared_memory()
    period_ns = int(round(1e9 / rate_hz))
    rclpy.init(args=['--ros-args', *relay._controller_arguments(period_ns * 1e-9)])
    node = controller_node.ControllerNode()
    try:
        node.stop_watchdog()             # its 100 Hz ticks are not the path measured here
        if not publish:
            node._command_pub.publish = node._state_pub.publish = lambda message: None
        callbacks = {sub.topic_name.rsplit('/', 1)[-1]: sub.callback
                     for sub in node._sensor_subs}
        on_joint, on_pressure = callbacks['angle'], callbacks['load_pressure']
        joint = CdrMessage(joint_state_template(['vane'], n_position=1, n_velocity=1), None)
        pressure = CdrMessage(fluid_pressure_template(), None)
        start_ns = (time.time_ns() // period_ns + 5) * period_ns
        warmup = 500
        cpu_ns = []
        answered_before = 0
        for k in range(warmup + samples):
            stamp = start_ns + k * period_ns
            if sleep:
                time.sleep(max(stamp + 50_000 - time.time_ns(), 0) * 1e-9)
            while time.time_ns() < stamp + 50_000:
                pass
            if k == warmup:
                answered_before = node.axis.samples   # the warm-up's answers, however many
            joint_bytes, pressure_bytes = joint.pack(stamp), pressure.pack(stamp)
            begin = time.thread_time_ns()
            on_joint(joint_bytes)
            on_pressure(pressure_bytes)
            if k >= warmup:
                cpu_ns.append(time.thread_time_ns() - begin)
        ordered = sorted(cpu_ns)
        print(json.dumps({'python_us_per_sample': sum(cpu_ns) / 1e3 / samples,
                          'python_us_min': ordered[0] / 1e3,
                          'python_us_p5': ordered[len(ordered) // 20] / 1e3,
                          'python_us_p50': ordered[len(ordered) // 2] / 1e3, 'samples': samples,
                          'answered': node.axis.samples - answered_before,
                          'sleep': sleep, 'faulted': node.axis.supervisor.faulted,
                          'reason': node.axis.supervisor.reason}), flush=True)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def measure_python_path(samples: int = 3000, domain: int = 164,
                        publish: bool = True, sleep: bool = False) -> dict[str, Any]:
    """Run :func:`python_path_main` in a child process; return its figures."""
    # From the root of this tree, so that the child runs this tree's code.
    done = subprocess.run([sys.executable, '-m', 'benchmarks.relay_floor',
                           'python-path', str(samples), *([] if publish else ['--no-publish']),
                           *(['--sleep'] if sleep else [])],
                          cwd=ROOT, env=localhost_env(domain),
                          capture_output=True, text=True, timeout=120.0)
    for line in done.stdout.splitlines():
        if line.startswith('{'):
            return json.loads(line)
    raise HydraulicArcError(f'the python-path run gave no figures: {done.stderr.strip()[-300:]}')


def main(argv: list[str] | None = None) -> int:
    """``relay [--look]``, ``driver RATE SAMPLES WARMUP``,
    ``measure [RATE [ROUNDS]] [--rt-priority P]``,
    ``python-path [N] [--no-publish] [--sleep]``."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == 'relay':
        return relay.relay_main([a for a in argv[1:] if a != '--look'], look='--look' in argv)
    if argv and argv[0] == 'driver':
        return relay.driver_main(float(argv[1]), int(argv[2]), float(argv[3]))
    if argv and argv[0] == 'python-path':
        flags = ('--no-publish', '--sleep')
        numbers = [a for a in argv[1:] if a not in flags]
        return python_path_main(int(numbers[0]) if numbers else 3000,
                                publish='--no-publish' not in argv, sleep='--sleep' in argv)
    if argv and argv[0] == 'measure':
        words = argv[1:]
        rt_priority = 0
        if '--rt-priority' in words:
            at = words.index('--rt-priority')
            if at + 1 >= len(words) or not words[at + 1].isdigit():
                print('relay_floor measure: --rt-priority needs a priority (1..98)',
                      file=sys.stderr)
                return 2
            rt_priority = int(words[at + 1])
            del words[at:at + 2]
        rate = float(words[0]) if words else 1000.0
        rounds = int(words[1]) if len(words) > 1 else relay.ROUNDS
        try:
            figures = relay.measure_relay_floor(rate, rounds=rounds, rt_priority=rt_priority)
        except HydraulicArcError as exc:
            print(exc, file=sys.stderr)
            return 2
        print(json.dumps(figures, indent=1))
        return 0
    print('usage: python -m benchmarks.relay_floor relay [--look]'
          ' | driver RATE SAMPLES WARMUP | measure [RATE [ROUNDS]] [--rt-priority P]'
          ' | python-path [SAMPLES] [--no-publish] [--sleep]')
    return 2


if __name__ == '__main__':
    raise SystemExit(main())
