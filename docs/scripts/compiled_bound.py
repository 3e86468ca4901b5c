"""A bound, not the shipped path: what one compiled call per sample costs, hot and cold.

The controller's per-sample Python costs about 44 µs hot and about 107 µs cold (``relay_floor
python-path 5000 --no-publish [--sleep]``, docs/per-sample-path.md). This script times the
smallest form a compiled nominal path could take: from the two messages' bytes
(``np.frombuffer``), one numba call reads both stamps and the three values at their offsets
in the CDR layouts, checks that the stamps agree and the values are within bounds, runs the
shipped law (``controllers.controller_step``, ARC(v), the 1 ms gains) on a hold reference,
limits the command and writes both outputs into their CDR layouts, whose bytes are then
taken (``tobytes``). It has no join table, no stamp-period check, no fault latching and no
statistics, which the real path would need, so its cost is a lower bound.

    .venv/bin/python docs/scripts/compiled_bound.py busy    # spin between samples (hot)
    .venv/bin/python docs/scripts/compiled_bound.py sleep   # sleep between samples (cold)

Prints the fastest sample, the median and the mean of 5,000 samples (thread CPU time, µs).

The same bound in the running node: ``node`` is a ROS node with the controller's hot
subscriptions, publishers, executor and transport (``relay_floor relay``'s), shaped as a
compiled nominal path would leave controller_node: every callback takes the axis lock and
one clock read, hands its message's bytes to a numba call that stores the stamp and the
values, makes the controller's look for a backlog (``controller_node.take_backlog``, the
same handlers), and then one numba call answers the completed sample as ``sample`` above
does; the age check, both outputs' bytes, both publish calls and ``LoopStats.add`` stay in
Python. ``measure [ROUNDS] [DOMAIN]`` runs the relay, this node and controller_node under
the 1 kHz ``relay_floor driver`` (``relay_floor._measured_run``, 5,000 samples after 2 s),
every order of the three per round, DDS on localhost only, and prints each run and the
medians of the ratios to the round's relay:

    .venv/bin/python docs/scripts/compiled_bound.py measure 2 196
"""

import itertools
import json
import pathlib
import statistics
import sys
import threading
import time

import numpy as np
from numba import njit

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))

from hydraulic_arc.bags.wire import (CdrMessage, float64_template,  # noqa: E402
                                     fluid_pressure_template, joint_state_template)
from hydraulic_arc.core import controllers  # noqa: E402
from hydraulic_arc.core.axis import STATE_NAMES  # noqa: E402
from hydraulic_arc.core.setup_config import load_setup  # noqa: E402

NS = 1_000_000_000


@njit(cache=False)
def _f64(b: np.ndarray, at: int) -> float:
    return b[at:at + 8].view(np.float64)[0]


@njit(cache=False)
def _stamp(b: np.ndarray, at: int) -> int:
    sec = np.int64(b[at:at + 4].view(np.int32)[0])
    return sec * NS + np.int64(b[at + 4:at + 8].view(np.uint32)[0])


@njit(cache=False)
def _law_and_outputs(kind, ctrl, cstate, theta, omega, p_l, bounds, at, out_cmd, out_state,
                     internals):
    """Plausibility, the law on a hold reference, the limit, both outputs' bytes."""
    if not (abs(theta) < bounds[0] and abs(omega) < bounds[1] and abs(p_l) < bounds[2]):
        return 2
    u = controllers.controller_step(kind, ctrl[0], cstate, theta, omega, p_l, 0.0, 0.0, 0.0,
                                    internals)
    u = min(max(u, -bounds[3]), bounds[3])
    out_cmd[at[5]:at[5] + 8].view(np.float64)[0] = u
    state = out_state[at[6]:at[6] + 8 * internals.size].view(np.float64)
    for i in range(internals.size):
        state[i] = internals[i]
    return 0


@njit(cache=False)
def sample(kind, ctrl, cstate, jb, pb, at, bounds, out_cmd, out_state, internals):
    """One nominal sample: 0 when answered, > 0 where the real path would take over."""
    stamp = _stamp(jb, at[0])
    if _stamp(pb, at[3]) != stamp:
        return 1
    return _law_and_outputs(kind, ctrl, cstate, _f64(jb, at[1]), _f64(jb, at[2]),
                            _f64(pb, at[4]), bounds, at, out_cmd, out_state, internals)


@njit(cache=False)
def feed_joint(b, at, stamps, values):
    """Store a JointState's stamp, θ and θ̇ (slot 0); 1 for a layout this bound does not read."""
    if b.size < at[2] + 8:
        return 1
    stamps[0] = _stamp(b, at[0])
    values[0] = _f64(b, at[1])
    values[1] = _f64(b, at[2])
    return 0


@njit(cache=False)
def feed_pressure(b, at, stamps, values):
    """Store a FluidPressure's stamp and P_L (slot 1)."""
    if b.size < at[4] + 8:
        return 1
    stamps[1] = _stamp(b, at[3])
    values[2] = _f64(b, at[4])
    return 0


@njit(cache=False)
def answer(kind, ctrl, cstate, stamps, values, bounds, at, out_cmd, out_state, internals):
    """Answer the stored sample once both stamps agree: 0 answered, > 0 not (yet)."""
    stamp = stamps[0]
    if stamp <= stamps[2] or stamps[1] != stamp:
        return 1
    stamps[2] = stamp
    return _law_and_outputs(kind, ctrl, cstate, values[0], values[1], values[2], bounds, at,
                            out_cmd, out_state, internals)


def _layouts():
    joint_t = joint_state_template(['vane'], n_position=1, n_velocity=1)
    pressure_t = fluid_pressure_template()
    command_t = float64_template()
    state_t = joint_state_template(STATE_NAMES, n_position=len(STATE_NAMES))
    at = np.array([joint_t.dtype.fields['sec'][1], joint_t.dtype.fields['position'][1],
                   joint_t.dtype.fields['velocity'][1], pressure_t.dtype.fields['sec'][1],
                   pressure_t.dtype.fields['fluid_pressure'][1],
                   command_t.dtype.fields['data'][1], state_t.dtype.fields['position'][1]],
                  dtype=np.int64)
    return joint_t, pressure_t, command_t, state_t, at


def node_main() -> int:
    """The running-node form of the bound (see the module's docstring)."""
    from rclpy.event_handler import PublisherEventCallbacks
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure, JointState
    from std_msgs.msg import Float64

    from hydraulic_arc.core.axis import ControllerNodeOptions, LoopStats
    from hydraulic_arc.nodes.common import (CONTROL_QOS, STATE_QOS, raw_publisher,
                                            raw_subscription, run)
    from hydraulic_arc.nodes.controller_node import command_qos, take_backlog
    from hydraulic_arc.nodes.realtime import keep_off_shared_memory

    keep_off_shared_memory()          # the controller's transport, as the relay's
    setup = load_setup('sine_dist', 'arcv', sample_period_s=0.001)
    law = controllers.Controller(setup.controller)
    _, _, command_t, state_t, at = _layouts()
    out_cmd = np.frombuffer(bytearray(command_t.template), np.uint8).copy()
    out_state = np.frombuffer(bytearray(state_t.template), np.uint8).copy()
    internals = np.zeros(len(controllers.INTERNALS))
    bounds = np.array([10.0, 100.0, 1e8, setup.controller.command_limit_v])
    stamps = np.zeros(3, np.int64)
    values = np.zeros(3)
    kind, kernel, cstate = law._kind, law._kernel, law.state
    stats = LoopStats()
    lock = threading.RLock()
    frombuffer, u8 = np.frombuffer, np.uint8

    class BoundNode(Node):
        def __init__(self) -> None:
            super().__init__('compiled_bound')
            command_pub = self.create_publisher(
                Float64, 'valve_command', command_qos(ControllerNodeOptions()),
                event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
            state_pub = raw_publisher(self, JointState, 'controller_state', STATE_QOS)
            drains: list = []

            def on_joint(data: bytes, now: float) -> None:
                feed_joint(frombuffer(data, u8), at, stamps, values)

            def on_pressure(data: bytes, now: float) -> None:
                feed_pressure(frombuffer(data, u8), at, stamps, values)

            def callback(data: bytes, handler) -> None:
                with lock:
                    received = time.perf_counter_ns()
                    handler(data, received * 1e-9)
                    take_backlog(drains)
                    if answer(kind, kernel, cstate, stamps, values, bounds, at, out_cmd,
                              out_state, internals):
                        return
                    computed = time.perf_counter_ns()
                    late = time.time_ns() - stamps[2] > 1_000_000
                    command_pub.publish(out_cmd.tobytes())
                    state_pub.publish(out_state.tobytes())
                    stats.add(time.perf_counter_ns() - received, computed - received, late, 0)

            for msg_type, topic, handler in ((JointState, 'angle', on_joint),
                                             (FluidPressure, 'load_pressure', on_pressure)):
                sub = raw_subscription(self, msg_type, topic,
                                       lambda data, h=handler: callback(data, h), CONTROL_QOS)
                drains.append((sub.handle, sub.handle.take_message, sub.msg_type, handler))

    return run(BoundNode, None)


def measure_main(rounds: int, domain: int) -> int:
    """Relay, this bound's node and controller_node under the 1 kHz driver, every order."""
    from hydraulic_arc.tools import relay_floor
    from hydraulic_arc.tools.localhost_dds import localhost_env

    env = localhost_env(domain)
    targets = {
        'relay': [sys.executable, '-m', 'hydraulic_arc.tools.relay_floor', 'relay'],
        'bound': [sys.executable, str(pathlib.Path(__file__).resolve()), 'node'],
        'controller': [sys.executable, '-m', 'hydraulic_arc.nodes.controller_node',
                       '--ros-args', *relay_floor._controller_arguments(0.001)]}
    ratios: dict[str, list[float]] = {'bound': [], 'controller': []}
    cpu: dict[str, list[float]] = {name: [] for name in targets}
    for _ in range(rounds):
        for order in itertools.permutations(targets):
            got = {}
            for name in order:
                run = relay_floor._measured_run(targets[name], 1000.0, 5000, 2.0, env, 120.0)
                got[name] = run['cpu_us_per_sample']
                cpu[name].append(got[name])
                print(json.dumps({'target': name, 'cpu_us_per_sample': got[name],
                                  'answered_fraction': run['answered_fraction'],
                                  'faulted_states': run['faulted_states']}), flush=True)
            for name in ratios:
                ratios[name].append(got[name] / got['relay'])
    print(json.dumps({'cpu_us_per_sample': {n: statistics.median(v) for n, v in cpu.items()},
                      'ratio_to_relay': {n: statistics.median(v) for n, v in ratios.items()},
                      'ratio_range': {n: [min(v), max(v)] for n, v in ratios.items()}}))
    return 0


def main() -> int:
    mode = sys.argv[1] if len(sys.argv) > 1 else 'busy'
    if mode == 'node':
        return node_main()
    if mode == 'measure':
        return measure_main(int(sys.argv[2]) if len(sys.argv) > 2 else 2,
                            int(sys.argv[3]) if len(sys.argv) > 3 else 196)
    setup = load_setup('sine_dist', 'arcv', sample_period_s=0.001)
    law = controllers.Controller(setup.controller)
    joint_t, pressure_t, command_t, state_t, at = _layouts()
    joint, pressure = CdrMessage(joint_t, 'position'), CdrMessage(pressure_t, 'fluid_pressure')
    out_cmd = np.frombuffer(bytearray(command_t.template), np.uint8).copy()
    out_state = np.frombuffer(bytearray(state_t.template), np.uint8).copy()
    internals = np.zeros(len(controllers.INTERNALS))
    bounds = np.array([10.0, 100.0, 1e8, setup.controller.command_limit_v])
    period = 1_000_000
    start = (time.time_ns() // period + 5) * period
    times = []
    answer = -1
    for k in range(6000):
        stamp = start + k * period
        if mode == 'sleep':
            time.sleep(max(stamp + 50_000 - time.time_ns(), 0) * 1e-9)
        while time.time_ns() < stamp + 50_000:
            pass
        joint_bytes, pressure_bytes = joint.pack(stamp, 0.001), pressure.pack(stamp, 2e5)
        begin = time.thread_time_ns()
        answer = sample(law._kind, law._kernel, law.state,
                        np.frombuffer(joint_bytes, np.uint8),
                        np.frombuffer(pressure_bytes, np.uint8), at, bounds, out_cmd,
                        out_state, internals)
        command, state = out_cmd.tobytes(), out_state.tobytes()
        if k >= 1000:
            times.append(time.thread_time_ns() - begin)
    times.sort()
    print(f'{mode}: fastest {times[0] / 1e3:.1f} µs, median {times[len(times) // 2] / 1e3:.1f} '
          f'µs, mean {sum(times) / len(times) / 1e3:.1f} µs (last answer {answer}, '
          f'{len(command) + len(state)} bytes out)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
