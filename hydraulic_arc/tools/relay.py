"""The rclpy floor of the per-sample path: a relay that does no work, beside controller_node.

This is the part of the floor that ``bench`` runs (``controller_cpu_us_per_sample``), so it
ships with the package; ``benchmarks/relay_floor.py`` in the source tree adds the studies
around it (the measurement on its own, the node's Python path without DDS).

What the controller costs per sample is only meaningful next to what rclpy itself costs to
take the same messages in and put the same messages out. :func:`measure_relay_floor` runs,
in rounds, one after the other on the same machine:

1. a driver process (:func:`driver_main`) and a **relay** process (:func:`relay_main`):
   the relay has the controller's hot subscriptions (raw ``sensor_msgs/JointState`` on
   ``angle``, raw ``sensor_msgs/FluidPressure`` on ``load_pressure``, the controller's QoS)
   and publishers (``valve_command`` std_msgs/Float64 with the controller's deadline and
   liveliness QoS, ``controller_state`` sensor_msgs/JointState of the same 21 entries), in
   the same executor (:func:`hydraulic_arc.nodes.common.make_executor`); on each pressure
   message (the one that completes a sample) it publishes pre-serialised constant bytes;
2. the same driver and ``controller_node`` (``velocity_source: angle_message``,
   ``autostart``, hold mode: the law runs on every sample).

The driver publishes both messages per sample at ``rate_hz``, stamped with the wall clock
at exact multiples of the period (as a fieldbus driver stamps its cycles), and subscribes
to both outputs (a rig driver takes the command), so both runs carry the same traffic.
CPU time of the measured process is the sum over its threads (``/proc/<pid>/task/*/
schedstat``, ns; rclpy's DDS threads included) over the measured samples, taken after a
warm-up. The machine's load and speed affect both runs alike only when they run back to
back: compare the ratio, not the microseconds, and the median of a few rounds.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import statistics
import subprocess
import sys
import threading
import time
from typing import Any

from hydraulic_arc.core.axis import STATE_NAMES
from hydraulic_arc.core.errors import HydraulicArcError
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import period_gains_file
from hydraulic_arc.tools.localhost_dds import localhost_env
from hydraulic_arc.tools.rigcheck import fifo_permitted

#: Warm-up before the measured samples (s): discovery, the kernel load, the first faults.
WARMUP_S = 2.0
#: Rounds of the relay and the controller (ABBA order); the figures are their medians.
ROUNDS = 3
#: The window opens only once the node under test has answered this many samples ...
READY_ANSWERS = 200
#: ... and the driver gives up when that has not happened this long after the warm-up (s).
WARMUP_LIMIT_S = 90.0


def process_cpu_ns(pid: int) -> int:
    """Return the CPU time of every thread of ``pid`` so far (ns, from schedstat).

    Falls back to ``/proc/<pid>/stat`` utime + stime (clock ticks) where schedstat is
    missing (a kernel without CONFIG_SCHEDSTATS).
    """
    total = 0
    try:
        for task in pathlib.Path(f'/proc/{pid}/task').iterdir():
            try:
                total += int((task / 'schedstat').read_text().split()[0])
            except (OSError, ValueError, IndexError):
                continue
        if total:
            return total
    except OSError:
        pass
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    ticks = int(fields[11]) + int(fields[12])
    return ticks * 1_000_000_000 // os.sysconf('SC_CLK_TCK')


# -- the relay ----------------------------------------------------------------------------
def relay_main(args: list[str] | None = None, look: bool = False) -> int:
    """Run the relay node: the controller's hot subscriptions and publishers, no work.

    :param look: also make controller_node's look for a backlog (``relay --look``): the
        callback that would complete a sample (a FluidPressure's: the driver sends it
        second; the relay does not join) takes what waits on both subscriptions, round
        robin until both are empty, and answers once, as controller_node's completing
        callback does. What that costs beyond the relay is the look's share of the
        controller's cost.
    """
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from hydraulic_arc.bags import recording
    from hydraulic_arc.bags.wire import CdrMessage
    from hydraulic_arc.nodes.common import (CONTROL_QOS, STATE_QOS, raw_publisher,
                                            raw_subscription, run)
    from hydraulic_arc.nodes.controller_node import (ControllerNodeOptions, command_qos,
                                                     take_backlog)
    from hydraulic_arc.nodes.realtime import keep_off_shared_memory

    # The controller's transport (controller_node.main): UDP, never shared memory. On
    # shared memory the relay's floor would be lower than the same work on the
    # controller's transport costs, and the ratio would count the transport as our work.
    keep_off_shared_memory()

    class RelayNode(Node):
        def __init__(self) -> None:
            super().__init__('relay_floor')
            command = CdrMessage(recording.float64_template(), 'data').pack(0, 0.0)
            state = CdrMessage(recording.joint_state_template(
                STATE_NAMES, n_position=len(STATE_NAMES)), 'position')
            state_bytes = state.pack(0, *([0.0] * len(STATE_NAMES)))
            command_pub = self.create_publisher(
                Float64, 'valve_command', command_qos(ControllerNodeOptions()),
                event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
            state_pub = raw_publisher(self, JointState, 'controller_state', STATE_QOS)

            drains: list = []      # what the look takes from (relay --look); dropped

            def on_joint(data: bytes) -> None:
                pass

            def on_pressure(data: bytes) -> None:
                command_pub.publish(command)
                state_pub.publish(state_bytes)

            def on_pressure_look(data: bytes) -> None:
                # The controller's own look (controller_node.take_backlog), in the callback
                # of the message that completes the sample.
                take_backlog(drains)
                command_pub.publish(command)
                state_pub.publish(state_bytes)

            for msg_type, topic, callback in (
                    (JointState, 'angle', on_joint),
                    (FluidPressure, 'load_pressure', on_pressure_look if look else on_pressure)):
                sub = raw_subscription(self, msg_type, topic, callback, CONTROL_QOS)
                drains.append((sub.handle, sub.handle.take_message, sub.msg_type,
                               lambda data, now: None))

    return run(RelayNode, args)


# -- the driver ---------------------------------------------------------------------------
def driver_main(rate_hz: float, samples: int, warmup_s: float) -> int:
    """Publish JointState + FluidPressure at ``rate_hz``; report the window on stdout.

    Prints ``start`` when the measured window begins (after ``warmup_s``), ``end`` when its
    last sample went out, then one JSON line: samples published in the window, outputs
    received for them, and how many ``controller_state`` rows carried a fault.
    """
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from hydraulic_arc.bags.wire import (CdrMessage, WireError, fluid_pressure_template,
                                         joint_state_template, read_joint_state)
    from hydraulic_arc.nodes.common import (CONTROL_QOS, STATE_QOS, raw_publisher,
                                            raw_subscription)

    rclpy.init()
    node = Node('relay_floor_driver')
    joint_pub = raw_publisher(node, JointState, 'angle', CONTROL_QOS)
    pressure_pub = raw_publisher(node, FluidPressure, 'load_pressure', CONTROL_QOS)
    counts = {'commands': 0, 'states': 0, 'faulted_states': 0, 'answered': 0}
    window = threading.Event()

    def on_command(data: bytes) -> None:
        counts['answered'] += 1
        if window.is_set():
            counts['commands'] += 1

    def on_state(data: bytes) -> None:
        if not window.is_set():
            return
        counts['states'] += 1
        try:
            fault = read_joint_state(data).arrays[0][-1]
        except (WireError, IndexError):
            fault = -1.0
        counts['faulted_states'] += fault != 0.0

    raw_subscription(node, Float64, 'valve_command', on_command, CONTROL_QOS)
    raw_subscription(node, JointState, 'controller_state', on_state, STATE_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)

    spinner = threading.Thread(target=spin)
    spinner.start()
    period_ns = int(round(1e9 / rate_hz))
    joint = CdrMessage(joint_state_template(['vane'], n_position=1, n_velocity=1), None)
    pressure = CdrMessage(fluid_pressure_template(), None)     # the values stay 0.0
    # Stamps at exact multiples of the period; the window opens once warmup_s has passed
    # and the node under test answers (its start-up may take seconds: the kernel cache).
    start_ns = (time.time_ns() + 100_000_000) // period_ns * period_ns
    give_up = time.monotonic() + warmup_s + WARMUP_LIMIT_S
    k, first = 0, None
    while True:
        stamp = start_ns + k * period_ns
        wait = (stamp - time.time_ns()) * 1e-9
        if wait > 0:
            time.sleep(wait)
        if first is None:
            if k >= warmup_s * rate_hz and counts['answered'] >= READY_ANSWERS:
                first = k
                window.set()
                print('start', flush=True)
            elif time.monotonic() > give_up:
                print(json.dumps({'error': 'the node under test never answered'}), flush=True)
                break
        elif k - first >= samples:
            break
        joint_pub.publish(joint.pack(stamp))
        pressure_pub.publish(pressure.pack(stamp))
        k += 1
    try:
        if first is not None:
            print('end', flush=True)
            time.sleep(0.2)          # the answers to the last samples
            window.clear()
            print(json.dumps({'published': samples, **counts}), flush=True)
    finally:
        stop.set()
        spinner.join()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# -- the measurement ----------------------------------------------------------------------
def _module(target: list[str]) -> str:
    """Name a target command by its module (the word after ``-m``)."""
    return target[target.index('-m') + 1] if '-m' in target else target[0]


def _measured_run(target: list[str], rate_hz: float, samples: int, warmup_s: float,
                  env: dict[str, str], timeout_s: float,
                  target_env: dict[str, str] | None = None,
                  driver_prefix: tuple[str, ...] = ()) -> dict[str, Any]:
    """Start ``target``, then the driver; return the target's CPU over the window.

    :param target_env: the target's environment where it differs from the driver's
        ``env`` (another tree on ``PYTHONPATH``: benchmarks/against_commits.py).
    :param driver_prefix: what the driver's command starts with (``chrt -f P``).
    """
    proc = subprocess.Popen(target, env=env if target_env is None else target_env,
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    driver = None
    try:
        time.sleep(1.0)          # the node's start-up, before the driver's stamps begin
        if proc.poll() is not None:
            raise HydraulicArcError(f'{_module(target)} exited at start-up: '
                                    f'{proc.stderr.read().strip()[-300:]}')
        driver = subprocess.Popen(
            [*driver_prefix, sys.executable, '-m', 'hydraulic_arc.tools.relay', 'driver',
             str(rate_hz), str(samples), str(warmup_s)], env=env, stdout=subprocess.PIPE,
            text=True)
        deadline = time.monotonic() + timeout_s
        marks: dict[str, tuple[int, float]] = {}
        report = None
        for line in driver.stdout:
            word = line.strip()
            if word in ('start', 'end'):
                marks[word] = (process_cpu_ns(proc.pid), time.monotonic())
            elif word.startswith('{'):
                report = json.loads(word)
                break
            if time.monotonic() > deadline:
                break
        driver.wait(timeout=10.0)
        if report is None or len(marks) < 2:
            raise HydraulicArcError(f'the relay_floor driver did not finish ({_module(target)})')
        cpu_ns = marks['end'][0] - marks['start'][0]
        wall_s = marks['end'][1] - marks['start'][1]
        return {'cpu_us_per_sample': cpu_ns / 1e3 / report['published'],
                'cpu_share_of_core': cpu_ns / 1e9 / wall_s, 'wall_s': wall_s,
                'answered_fraction': report['states'] / report['published'], **report}
    finally:
        for p in (driver, proc):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10.0)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()


def _controller_arguments(period_s: float, config_dir: pathlib.Path = CONFIG_DIR) -> list[str]:
    """The controller's ROS arguments: controller.yaml, the period's overlay, hold, autostart.

    :param config_dir: where the YAML files are (another tree's ``config/``:
        benchmarks/against_commits.py).
    """
    args = ['--params-file', str(config_dir / 'controller.yaml')]
    overlay = period_gains_file(period_s)
    if overlay is not None:
        args += ['--params-file', str(config_dir / overlay)]
    return args + ['-p', f'control.sample_period_s:={period_s!r}', '-p', 'autostart:=true',
                   '-p', 'velocity_source:=angle_message']


def measure_relay_floor(rate_hz: float = 1000.0, samples: int = 5000,
                        warmup_s: float = WARMUP_S, domain: int = 164,
                        timeout_s: float = 120.0, rounds: int = ROUNDS,
                        rt_priority: int = 0) -> dict[str, Any]:
    """Measure the per-sample CPU of the rclpy relay floor and of controller_node, side by side.

    Each round runs driver + relay, then driver + controller_node (``config/controller.yaml``,
    and ``controller_1ms.yaml`` / ``controller_2ms.yaml`` at 1 kHz / 500 Hz; ``velocity_source:
    angle_message``, ``autostart``, hold: the law runs on every sample), in the other order
    every second round, on localhost DDS (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
    ``ROS_DOMAIN_ID`` = ``domain``). A shared or virtual machine's speed drifts from one
    ten-second run to the next: one pair says little, the median of the rounds' ratios says
    what the code costs. (Measured at once instead, each
    pair on its own domain, the four processes crowd two cores and the controller answers
    fewer samples, which flatters its figure per sample.)

    :param rate_hz: sample rate of the driver (wall-clock stamps).
    :param samples: measured samples per run, after ``warmup_s`` of warm-up.
    :param rounds: rounds of the pair; the figures are the medians over the rounds.
    :param rt_priority: > 0: scheduled as ``rigcheck --rt-priority`` runs a rig: the driver
        at SCHED_FIFO ``rt_priority`` (``chrt -f``), the relay (``chrt -f``, every thread)
        and the controller (its ``thread_priority`` parameter, which reaches the threads
        that deliver samples) at ``rt_priority`` + 1. At normal priority a 2-core machine
        can leave the controller skipping samples, and the run does not count (``valid``).
    :return: ``relay_cpu_us_per_sample``, ``controller_cpu_us_per_sample`` (µs of CPU of the
        whole process per published sample, every thread; medians over the rounds),
        ``ratio`` (the median of the rounds' controller / relay), ``ratios`` (each round's),
        ``controller_faulted_states`` (rows with a fault bit, all rounds: must be 0 for a
        fair figure), ``valid`` (no fault, and the drivers received at least 95 % of the
        answers in every run: on a machine too loaded for the driver to keep up the figures
        do not count), ``rate_hz``, ``samples``, ``rounds``, ``rt_priority``, and ``relay`` /
        ``controller``
        (each run's details, a list per round: ``cpu_share_of_core``, ``commands`` and
        ``states`` received, ``answered_fraction``, ``wall_s``).
    :raises HydraulicArcError: when a process does not start or the driver does not finish,
        or SCHED_FIFO at ``rt_priority`` is not permitted here.
    """
    if rounds < 1:
        raise HydraulicArcError(f'relay floor: rounds must be at least 1, not {rounds}')
    if not 0 <= rt_priority <= 98:
        raise HydraulicArcError(f'relay floor: rt_priority must lie in 0..98, not {rt_priority}')
    driver_prefix: tuple[str, ...] = ()
    target_prefix: list[str] = []
    if rt_priority:
        if not fifo_permitted(rt_priority + 1):
            raise HydraulicArcError(
                f'relay floor: SCHED_FIFO priority {rt_priority + 1} is not permitted here '
                '(needs CAP_SYS_NICE or an rtprio limit: docs/realtime.md)')
        driver_prefix = ('chrt', '-f', str(rt_priority))
        target_prefix = ['chrt', '-f', str(rt_priority + 1)]
    relay = [*target_prefix, sys.executable, '-m', 'hydraulic_arc.tools.relay', 'relay']
    controller = [sys.executable, '-m', 'hydraulic_arc.nodes.controller_node',
                  '--ros-args', *_controller_arguments(1.0 / rate_hz),
                  *(['-p', f'thread_priority:={rt_priority + 1}'] if rt_priority else [])]
    env = localhost_env(domain)
    floors, ours = [], []
    for i in range(rounds):
        # ABBA: relay first in even rounds, the controller first in odd ones, so that a
        # machine getting faster or slower over the rounds favours neither.
        order = (('relay', relay), ('controller', controller))
        for name, target in (order if i % 2 == 0 else order[::-1]):
            run = _measured_run(target, rate_hz, samples, warmup_s, env, timeout_s,
                                driver_prefix=driver_prefix)
            (floors if name == 'relay' else ours).append(run)
    ratios = [c['cpu_us_per_sample'] / f['cpu_us_per_sample'] for c, f in zip(ours, floors)]
    faulted = sum(c['faulted_states'] for c in ours)
    return {'rate_hz': rate_hz, 'samples': samples, 'rounds': rounds, 'rt_priority': rt_priority,
            'relay_cpu_us_per_sample': statistics.median(f['cpu_us_per_sample']
                                                         for f in floors),
            'controller_cpu_us_per_sample': statistics.median(c['cpu_us_per_sample']
                                                              for c in ours),
            'ratio': statistics.median(ratios), 'ratios': ratios,
            'controller_faulted_states': faulted,
            'valid': faulted == 0 and all(r['answered_fraction'] >= 0.95
                                          for r in floors + ours),
            'relay': floors, 'controller': ours}


def main(argv: list[str] | None = None) -> int:
    """The child roles of :func:`measure_relay_floor`: ``relay [--look]``,
    ``driver RATE SAMPLES WARMUP``."""
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == 'relay':
        return relay_main([a for a in argv[1:] if a != '--look'], look='--look' in argv)
    if argv and argv[0] == 'driver':
        return driver_main(float(argv[1]), int(argv[2]), float(argv[3]))
    print('usage: python -m hydraulic_arc.tools.relay relay [--look]'
          ' | driver RATE SAMPLES WARMUP', file=sys.stderr)
    return 2


if __name__ == '__main__':
    raise SystemExit(main())
