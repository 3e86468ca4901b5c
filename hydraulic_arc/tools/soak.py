"""The ``soak`` verb: the axis in real time for M minutes under a seeded fault injector.

``python -m hydraulic_arc soak [--minutes M] [--seed K] [--json FILE]`` starts
``actuator_sim_node`` (real time, 2 ms), ``controller_node`` (configured, activated, the
``sine`` scenario started with ``~/start_scenario``) and ``recorder_node`` as processes of
their own (:func:`hydraulic_arc.tools.demo.node_commands`; each in its own process group on
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the soak's ``ROS_DOMAIN_ID``, all killed on
exit and on Ctrl-C). Between stretches of clean tracking of random length it injects, at
random, the abuses of issue 12 (:data:`INJECTORS`, one function each; numpy
``Generator(seed)`` draws the kind, the variant and the times; every kind comes once in a
shuffled first round, then at random; the run goes on past M minutes until that first
round is through):

==========  ==========================================================================
nan         1-5 complete samples with NaN or ±inf on one sensor topic
stall       the simulator stopped (SIGSTOP) for 0.4-1.2 s: no sensor samples at all
stamp       one complete sample stamped 1 h ahead, 0.5-30 s back, at 1970 + 1 s, a
            0.5-5 s clock step ahead, or with ``nanosec = 0xffffffff``
corrupt     1-5 malformed CDR messages on ``angle`` or ``load_pressure``: truncated,
            a sequence count of 0xffffffff, encapsulation byte 0x03, first byte 0x7f
lifecycle   invalid ``change_state`` requests: configure / activate / cleanup while active,
            an unknown id, deactivate twice (then activate again)
params      parameter changes: valid ones (applied, then restored) and invalid ones
            (out of range, NaN, wrong type, a relation broken, read-only)
foreign     a second publisher on ``valve_command`` (sending -0.0: no force on the plant,
            and bytes the controller never sends, so its messages are told apart)
==========  ==========================================================================

After each event it resets the faults it caused (``~/reset_fault``, retried while the cause
lasts; deactivate/activate where a reset cannot clear it), starts the scenario again and
checks:

- **no bad output**: every ``valve_command`` of the controller and every ``u`` of
  ``controller_state`` finite and within ``control.command_limit_v``, all run long;
- **detected**: the fault bit the event must latch (or, without a fault: the corrupt
  messages counted in /diagnostics, the invalid requests refused with the node alive,
  the valid parameters applied and the invalid ones rejected with the old value kept);
- **0 V in time**: from the injection to the first ``valve_command`` of 0 V after which every
  one is 0 V until the reset, within the documented reaction (:data:`INJECTORS`) plus
  :data:`TRANSPORT_S`; for a faulty sample, the answer to that very sample is 0 V;
- **recovered**: tracking back (no fault bit, |e| within the following-error limit for
  :data:`TRACKED_S`) within :data:`RECOVERY_S` of the reset;
- **bag complete**: per topic the soak subscribes to, the messages it received and those in
  the MCAP (read back with the ``mcap`` reader) whose publish time lies between the first
  and the last it received are the same number;
- **memory flat**: the controller's resident memory (psutil, else /proc) grows by at most
  :data:`RSS_GROWTH_LIMIT_MIB` from :data:`RSS_WARMUP_S` to the end.

It prints a table (events by kind, detected, time to 0 V p50/p99, recoveries, RSS) and with
``--json FILE`` writes the whole report. Exit status 0 when every check passed, 1 when one
failed, 2 on bad input.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import math
import os
import pathlib
import signal
import struct
import subprocess
import sys
import time
from typing import Any, Callable, Sequence

import numpy as np

from hydraulic_arc.core.errors import CliError
from hydraulic_arc.core.params import CONFIG_DIR
from hydraulic_arc.core.setup_config import PERIOD_GAINS, load_setup
from hydraulic_arc.tools.demo import (RECORDER_STATUS, NodeCommand, _Children, _domain_id,
                                      node_commands)

#: Scenario, control law and sample period of the soak (what ``demo --mode realtime`` runs:
#: two processes on a 2-core machine hold 2 ms).
SCENARIO, CONTROLLER, PERIOD_S = 'sine', 'arcv', 0.002
#: Allowance for a message to reach the soak through DDS on a loaded shared machine (s).
TRANSPORT_S = 0.1
#: Period of the controller's watchdog timer (controller_node), which sends the 0 V of a
#: sensor timeout.
WATCHDOG_S = 0.02
#: Time the controller may take to see a new publisher in the graph: its graph check period
#: (controller_node.GRAPH_CHECK_S) plus localhost discovery.
FOREIGN_DETECT_S = 0.5 + 0.5
#: After a reset the axis is moved back to 0 rad first when it is further off than this
#: (move_home), waiting at most HOME_TIMEOUT_S.
HOME_TOLERANCE_RAD, HOME_TIMEOUT_S = 0.05, 15.0
#: Most samples of one bad stamp (stamp event), see inject_stamp.
STAMP_TRIES = 5
#: How long the soak waits for an expected fault before it gives up on it (s).
DETECT_WAIT_S = 2.0
#: A fault is held this long (0 V checked) before the reset.
HOLD_S = 0.3
#: Tracking must be back within this long after a reset, for TRACKED_S without a break.
RECOVERY_S, TRACKED_S = 4.0, 0.5
#: Clean tracking between two events (s), drawn uniformly.
GAP_S = (0.3, 1.5)
#: The resident-memory check: growth allowed from the warm-up sample to the end (MiB). The
#: controller's bounded buffers (loop statistics, DDS histories of keep-last 10000) fill
#: in the first tens of seconds; the warm-up is min(RSS_WARMUP_S, a third of the run).
RSS_GROWTH_LIMIT_MIB, RSS_WARMUP_S, RSS_PERIOD_S = 8.0, 60.0, 2.0
#: Samples and commands kept for the analysis of the running event (40 s at 500 Hz).
HISTORY = 20000
#: What the foreign commander sends: -0.0 V. The controller never sends it (its value is
#: valve_offset + gain·u with a +0.0 offset, and +0.0 + -0.0 is +0.0 in IEEE arithmetic).
FOREIGN_VALUE = -0.0
#: Lifecycle transition ids (lifecycle_msgs/msg/Transition).
CONFIGURE, CLEANUP, ACTIVATE, DEACTIVATE = 1, 2, 3, 4
#: Injected samples are stamped this far ahead of the system clock (the simulator's stamps
#: are the system time of the sample): publishing three messages can take milliseconds on a
#: loaded machine, and a newer simulator sample answered first would make the injected one
#: an out-of-order sample, dropped instead of answered. Well inside safety.stamp_window_s.
LEAD_NS = 20_000_000
#: Fault bits of controller_state (hydraulic_arc.core.safety.Fault).
SOFT_LIMIT_BIT = 8
#: Faults a starved machine causes without any injection: sensor timeout (a simulator tick
#: very late), following error (commands late), sample period mismatch (more than half of
#: 64 simulator ticks late). Reset again on the way back, at most MAX_LOAD_RESETS times.
LOAD_FAULTS, MAX_LOAD_RESETS = 1 | 4 | 32, 2


@dataclasses.dataclass
class Event:
    """One injected abuse and what the checks found."""

    kind: str
    variant: str
    t_s: float                      #: start, seconds since the soak started
    expect: str                     #: fault bit name, or what must happen without a fault
    limit_s: float | None = None    #: documented time to 0 V (with TRANSPORT_S); None: no 0 V
    detected: bool = False
    time_to_zero_s: float | None = None
    zero_in_time: bool | None = None
    recovered: bool = False
    recovery_s: float | None = None
    load_resets: int = 0            #: resets of load faults on the way back (check_recovery)
    unexpected_bits: int = 0        #: kind 'unexpected': the fault bits seen
    detail: str = ''

    @property
    def ok(self) -> bool:
        """Return True when every check of this event passed."""
        return (self.detected and self.recovered
                and (self.limit_s is None or bool(self.zero_in_time)))


class _Groups(_Children):
    """The demo's children, each in a process group of its own, killed as groups."""

    def start(self, command: NodeCommand) -> None:
        log = self.logdir / f'{command.name}.log'
        with open(log, 'wb') as out:
            proc = subprocess.Popen(command.argv, stdout=out, stderr=subprocess.STDOUT,
                                    env=self.env, stdin=subprocess.DEVNULL,
                                    start_new_session=True)
        self.procs.append((command.name, proc, log))

    def proc(self, name: str) -> subprocess.Popen:
        return next(p for n, p, _ in self.procs if n == name)

    def signal(self, name: str, sig: int) -> None:
        try:
            os.killpg(self.proc(name).pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, timeout_s: float = 10.0, names: Sequence[str] | None = None
             ) -> dict[str, int]:
        """SIGCONT and SIGINT each group, SIGKILL what is left after ``timeout_s``."""
        chosen = [(n, p) for n, p, _ in self.procs if names is None or n in names]
        for name, proc in chosen:
            if proc.poll() is None:
                self.signal(name, signal.SIGCONT)     # a stalled simulator must see SIGINT
                self.signal(name, signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        codes = {}
        for name, proc in chosen:
            try:
                codes[name] = proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.signal(name, signal.SIGKILL)
                codes[name] = proc.wait()
        return codes

    def kill_all(self) -> None:
        """SIGKILL every group (also children of a leader that exited)."""
        for name, _, _ in self.procs:
            self.signal(name, signal.SIGKILL)


def rss_mib(pid: int) -> float | None:
    """Return the resident memory of a process in MiB (psutil, else /proc/PID/status)."""
    try:
        import psutil
        return psutil.Process(pid).memory_info().rss / 2 ** 20
    except ImportError:
        pass
    except Exception:  # noqa: BLE001 - the process is gone
        return None
    try:
        for line in pathlib.Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def soak_commands(bag: pathlib.Path) -> list[NodeCommand]:
    """Return the simulator, controller and recorder processes of the soak.

    The demo's real-time commands, with the controller at its rig defaults (reference
    ``hold`` until ``~/start_scenario``, the command ramp of controller.yaml) and the shipped
    2 ms gains; the simulator runs on past the scenario's 10 s for the whole soak, and the
    controller evaluates the sine past its 10 s table sample by sample (a table of the whole
    soak would be recomputed on every ``~/start_scenario``).
    """
    setup = load_setup(SCENARIO, CONTROLLER, 'tuned', sample_period_s=PERIOD_S)
    demo_args = argparse.Namespace(scenario=SCENARIO, controller=CONTROLLER, mode='realtime',
                                   gains='tuned', compose=False, record=str(bag),
                                   no_record=False)
    commands = node_commands(demo_args, setup, CONFIG_DIR)
    for command in commands:
        if command.name == 'controller_node':
            command.argv = _drop_overrides(command.argv, ('reference_mode',
                                                          'safety.command_ramp_s'))
            command.argv += ['--params-file', str(CONFIG_DIR / PERIOD_GAINS[PERIOD_S])]
        elif command.name == 'actuator_sim_node':
            command.argv += ['-p', 'stop_at_end:=false']
    return commands


def _drop_overrides(argv: list[str], names: Sequence[str]) -> list[str]:
    """Return ``argv`` without its ``-p NAME:=value`` pairs for these names."""
    out: list[str] = []
    skip = False
    for i, word in enumerate(argv):
        if skip:
            skip = False
            continue
        if word == '-p' and i + 1 < len(argv) and argv[i + 1].split(':=')[0] in names:
            skip = True
            continue
        out.append(word)
    return out


def sensor_messages() -> dict[str, Any]:
    """Return the pre-serialised sensor messages the injector fills (as the simulator's)."""
    from hydraulic_arc.bags import recording
    from hydraulic_arc.bags.wire import CdrMessage

    joint = recording.JOINT_NAME
    return {'angle': CdrMessage(recording.joint_state_template([joint], n_position=1),
                                'position'),
            'velocity': CdrMessage(recording.joint_state_template([joint], n_velocity=1),
                                   'velocity'),
            'load_pressure': CdrMessage(recording.fluid_pressure_template(),
                                        'fluid_pressure')}


class Soak:
    """The soak's own node: observes the outputs, injects the abuses, drives the services.

    :param node: an rclpy node in the soak's context; :param executor: its executor.
    :param children: the node processes.
    """

    def __init__(self, node: Any, executor: Any, children: _Groups) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.srv import ChangeState, GetState
        from rcl_interfaces.srv import GetParameters, SetParameters
        from sensor_msgs.msg import FluidPressure, JointState
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger

        from hydraulic_arc.nodes.common import CONTROL_QOS, STATE_QOS, raw_publisher

        self.node, self.executor, self.children = node, executor, children
        self.t_start = time.monotonic()
        self.commands: collections.deque = collections.deque(maxlen=HISTORY)
        self.states: collections.deque = collections.deque(maxlen=HISTORY)
        self.bad_outputs: list[str] = []
        self.n_bad = 0
        self.n_commands = self.n_states = self.n_foreign = 0
        self.received: dict[str, list[int]] = {}      # topic: [count, first, last publish ns]
        self.counting = False
        self.corrupt_counted: int | None = None
        self.recorder_counts: dict[str, int] = {}
        self.limit_v = 10.0
        self.last_theta = 0.0
        self.error_limit = 0.1
        self.node_params: dict[str, Any] = {}
        self.cdr = cdr = sensor_messages()
        types = {'angle': JointState, 'velocity': JointState, 'load_pressure': FluidPressure}
        self.pubs = {topic: raw_publisher(node, types[topic], topic, CONTROL_QOS)
                     for topic in cdr}
        self._foreign_type, self._control_qos = Float64, CONTROL_QOS
        self._float64 = Float64
        self.target_pub = node.create_publisher(Float64, 'target_angle', CONTROL_QOS)
        observe = {'valve_command': (Float64, self._on_command, CONTROL_QOS),
                   'controller_state': (JointState, self._on_state, STATE_QOS)}
        for topic, msg_type in types.items():
            observe[topic] = (msg_type, None, CONTROL_QOS)
        self._subs = []
        for topic, (msg_type, handler, qos) in observe.items():
            self._subs.append(self._observe(topic, msg_type, handler, qos))
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        prefix = '/controller_node/'
        self.change = node.create_client(ChangeState, prefix + 'change_state')
        self.get_state = node.create_client(GetState, prefix + 'get_state')
        self.set_params = node.create_client(SetParameters, prefix + 'set_parameters')
        self.get_params = node.create_client(GetParameters, prefix + 'get_parameters')
        self.reset = node.create_client(Trigger, prefix + 'reset_fault')
        self.start_scenario = node.create_client(Trigger, prefix + 'start_scenario')
        self.loop_stats = node.create_client(Trigger, prefix + 'loop_stats')
        self.sim_start = node.create_client(Trigger, '/actuator_sim_node/start')
        self._msgs = {'ChangeState': ChangeState, 'GetState': GetState,
                      'SetParameters': SetParameters, 'GetParameters': GetParameters,
                      'Trigger': Trigger}

    # -- observation ------------------------------------------------------------------------
    def _observe(self, topic: str, msg_type: type, handler: Callable | None, qos: Any) -> Any:
        from hydraulic_arc.nodes.recorder_node import take_queued

        holder: dict[str, Any] = {}
        resolved = '/' + topic
        count = self.received.setdefault(resolved, [0, 0, 0])

        def one(data: bytes, info: dict) -> None:
            if self.counting:
                published = int(info.get('source_timestamp') or 0)
                if not count[0]:
                    count[1] = published
                count[0] += 1
                count[2] = published
            if handler is not None:
                handler(data)

        def on_message(data: bytes, info: dict) -> None:
            one(data, info)
            for taken, taken_info in take_queued(holder['sub']):   # the recorder's fast path
                one(taken, taken_info)

        holder['sub'] = self.node.create_subscription(msg_type, topic, on_message, qos,
                                                      raw=True)
        return holder['sub']

    def _bad(self, what: str) -> None:
        self.n_bad += 1
        if len(self.bad_outputs) < 10:
            self.bad_outputs.append(what)

    def _on_command(self, data: bytes) -> None:
        from hydraulic_arc.bags.wire import parse_float64

        value = parse_float64(data)
        if value is None:
            self._bad(f'valve_command not a Float64: {data.hex()}')
            return
        if value == 0.0 and math.copysign(1.0, value) < 0.0:
            self.n_foreign += 1            # the soak's own foreign commander
            return
        self.n_commands += 1
        if not (math.isfinite(value) and abs(value) <= self.limit_v):
            self._bad(f'valve_command {value!r} at {self.elapsed():.3f} s')
        self.commands.append((time.monotonic(), value))

    def _on_state(self, data: bytes) -> None:
        from hydraulic_arc.bags.wire import WireError, read_joint_state
        from hydraulic_arc.core.axis import I_FAULT
        from hydraulic_arc.core.controllers import I_E, I_U, I_YD

        try:
            fields = read_joint_state(data)
            values = fields.arrays[0]
            u, e, fault = values[I_U], values[I_E], int(values[I_FAULT])
        except (WireError, IndexError, ValueError) as exc:
            self._bad(f'controller_state unreadable: {exc}')
            return
        self.n_states += 1
        if math.isfinite(e) and math.isfinite(values[I_YD]):
            self.last_theta = values[I_YD] + e
        if not (math.isfinite(u) and abs(u) <= self.limit_v):
            self._bad(f'controller_state u = {u!r} at {self.elapsed():.3f} s')
        self.states.append((time.monotonic(), fields.stamp_ns, u, e, fault))

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name.startswith('controller_node') and 'corrupt_messages' in values:
                self.corrupt_counted = int(values['corrupt_messages'])
            elif status.name == RECORDER_STATUS:
                self.recorder_counts.update({k[len('count '):]: int(v) for k, v in
                                             values.items() if k.startswith('count ')})

    # -- time, services -----------------------------------------------------------------------
    def elapsed(self) -> float:
        return time.monotonic() - self.t_start

    def spin(self, seconds: float, until: Callable[[], bool] | None = None,
             future: Any = None) -> bool:
        """Spin for ``seconds`` or until ``until()``; return whether ``until()`` came true.

        """
        from rclpy.task import Future

        end = time.monotonic() + seconds
        future = future or Future()
        while True:
            if until is not None and until():
                return True
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.children.check_alive()
            self.executor.spin_until_future_complete(future, timeout_sec=min(left, 0.02))

    def call(self, client: Any, request: Any, timeout_s: float = 10.0) -> Any:
        """Call a service and return its response; RuntimeError when it does not answer."""
        if not self.spin(timeout_s, client.service_is_ready):
            raise RuntimeError(f'service {client.srv_name} not available')
        future = client.call_async(request)
        if not self.spin(timeout_s, future.done, future):
            raise RuntimeError(f'service {client.srv_name} did not answer in {timeout_s} s')
        return future.result()

    def transition(self, transition_id: int) -> bool:
        request = self._msgs['ChangeState'].Request()
        request.transition.id = transition_id
        return bool(self.call(self.change, request).success)

    def lifecycle(self) -> str:
        return self.call(self.get_state, self._msgs['GetState'].Request()).current_state.label

    def trigger(self, client: Any) -> tuple[bool, str]:
        response = self.call(client, self._msgs['Trigger'].Request())
        return bool(response.success), response.message

    def set_param(self, name: str, value: Any) -> tuple[bool, str]:
        from rclpy.parameter import Parameter

        request = self._msgs['SetParameters'].Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg()]
        result = self.call(self.set_params, request).results[0]
        return bool(result.successful), result.reason

    def param(self, name: str) -> Any:
        from rclpy.parameter import parameter_value_to_python

        request = self._msgs['GetParameters'].Request(names=[name])
        values = self.call(self.get_params, request).values
        return parameter_value_to_python(values[0]) if values else None

    def start_motion(self) -> str:
        """Start the scenario (``~/start_scenario``) once the command ramp is through.

        After an activation or a reset the reference holds the measured angle while the
        command limit ramps up (``safety.command_ramp_s``); a scenario started within the
        ramp would meet a limited command and trip the following error. Without the service
        the controller runs the scenario on activation (``reference_mode: scenario``).
        """
        self.spin(float(self.node_params.get('safety.command_ramp_s') or 0.0))
        moved = self.move_home()
        if self.start_scenario.wait_for_service(timeout_sec=0.5):
            ok, message = self.trigger(self.start_scenario)
            return moved + (message if ok else f'start_scenario refused: {message}')
        return moved + 'no ~/start_scenario service: scenario runs on activation'

    def move_home(self) -> str:
        """Move the axis back to the scenario's start (0 rad) when a fault left it away.

        The scenario starts from the measured state through (23), whose transition runs at
        up to ``init_rate_rad_s`` (20 rad/s for ``sine``): started 1 rad off its path it
        asks for a violent move. An operator first sends a ``target_angle`` (a jerk-limited
        move at ``target_max_velocity_rad_s``), as this does.
        """
        theta = self.last_theta
        if abs(theta) <= HOME_TOLERANCE_RAD:
            return ''
        self.target_pub.publish(self._float64(data=0.0))
        back = self.spin(HOME_TIMEOUT_S, lambda: abs(self.last_theta) <= HOME_TOLERANCE_RAD)
        self.spin(0.2)    # the move's end: velocity and acceleration back to 0
        return f'moved home from {theta:.3g} rad ({"done" if back else "NOT done"}); '

    # -- injection helpers ------------------------------------------------------------------------
    def theta(self) -> float:
        """Return the latest measured angle (y_d + e of controller_state), 0 if unknown."""
        return self.last_theta

    def sample(self, stamp_ns: int, values: dict[str, float] | None = None) -> None:
        """Publish one complete sample (angle, velocity, load_pressure) with this stamp."""
        values = {'angle': 0.0, 'velocity': 0.0, 'load_pressure': 0.0, **(values or {})}
        for topic, cdr in self.cdr.items():
            self.pubs[topic].publish(cdr.pack(stamp_ns, values[topic]))

    def states_since(self, since: float) -> list[tuple]:
        """Return the controller_state rows received since ``since`` (oldest first)."""
        out = []
        for row in reversed(self.states):
            if row[0] < since:
                break
            out.append(row)
        return out[::-1]

    def fault_seen(self, since: float, bit: int) -> Callable[[], bool]:
        return lambda: any(row[4] & bit for row in self.states_since(since))

    def answer_to(self, stamp_ns: int) -> tuple[float, int] | None:
        """Return (u, fault) of the controller_state answering this stamp, None if none."""
        for _, stamp, u, _, fault in reversed(self.states):
            if stamp == stamp_ns:
                return u, fault
        return None

    def time_to_zero(self, t0: float, t1: float) -> float | None:
        """Return the delay from t0 to the first command of 0 V after which every command
        received before t1 is 0 V; None when the last command before t1 is not 0 V."""
        window = [(t, v) for t, v in self.commands if t0 <= t < t1]
        if not window or window[-1][1] != 0.0:
            return None
        first = window[-1][0]
        for t, v in reversed(window):
            if v != 0.0:
                break
            first = t
        return first - t0

    def unexpected_fault(self, since: float) -> int:
        """Return the fault bits (soft limit aside) seen in controller_state since then."""
        bits = 0
        for row in self.states_since(since):
            bits |= row[4] & ~SOFT_LIMIT_BIT
        return bits

    # -- the common part of each event ------------------------------------------------------
    def expect_zero(self, event: Event, t0: float, bit: int,
                    restore: Callable[[], tuple[bool, str]] | None = None,
                    stamps: Sequence[int] = (), while_waiting: Callable[[], None] | None = None
                    ) -> None:
        """Check an event that must give 0 V: the fault bit (if any), 0 V in time, then
        restore (default: reset the fault) and check the recovery."""
        seen = self.fault_seen(t0, bit) if bit else (lambda: False)
        # Wait for the fault well past its documented time: a late detection is measured
        # (time to 0 V), and a reset sent before it came would clear nothing.
        end = time.monotonic() + (DETECT_WAIT_S if bit else (event.limit_s or 0.0)
                                  + TRANSPORT_S)
        while time.monotonic() < end and not seen():
            if while_waiting is not None:
                while_waiting()
            self.spin(0.02)
        self.spin(HOLD_S)
        t_restore = time.monotonic()
        if bit:
            event.detected = seen()
            # The faulty samples themselves are answered with 0 V and the bit (each one
            # that was answered; at least one must be).
            answers = {stamp: self.answer_to(stamp) for stamp in stamps}
            answered = {k: a for k, a in answers.items() if a is not None}
            if stamps and not answered:
                event.detected = False
                event.detail += f' none of stamps {list(stamps)} answered;'
            for stamp, (u, fault) in answered.items():
                if u != 0.0 or not fault & bit:
                    event.detected = False
                    event.detail += f' answer to stamp {stamp}: u {u}, fault {fault};'
        delay = self.time_to_zero(t0, t_restore)
        event.time_to_zero_s = delay
        event.zero_in_time = delay is not None and delay <= (event.limit_s or 0.0) + TRANSPORT_S
        ok, message = (restore or self.reset_fault)()
        event.detail += f' restore: {message}'
        self.check_recovery(event, ok)

    def reset_fault(self, retry_s: float = 3.0) -> tuple[bool, str]:
        """Reset the fault, retrying while its cause lasts; deactivate/activate after that."""
        end = time.monotonic() + retry_s
        ok, message = self.trigger(self.reset)
        while not ok and time.monotonic() < end:
            self.spin(0.1)
            ok, message = self.trigger(self.reset)
        if not ok:
            reactivated = self.transition(DEACTIVATE) and self.transition(ACTIVATE)
            return False, f'reset refused ({message}); re-activated: {reactivated}'
        return True, f'{message}; {self.start_motion()}'

    def reactivate(self) -> tuple[bool, str]:
        ok = self.lifecycle() == 'active' or self.transition(ACTIVATE)
        return ok, f'activate: {ok}; {self.start_motion()}'

    def check_recovery(self, event: Event, restored: bool = True) -> None:
        """Wait for tracking (no fault, |e| within the limit) for TRACKED_S without a break.

        A fault of :data:`LOAD_FAULTS` on the way is reset again, at most
        :data:`MAX_LOAD_RESETS` times (counted in ``load_resets``): on a shared machine a
        starved simulator or a late command causes them without any injection.
        """
        t0 = time.monotonic()
        seen = {'bits': 0, 'max_abs_e': 0.0, 'states': 0}
        back = False
        while True:
            back, bits = self._wait_tracking(seen)
            if back or not bits or bits & ~(LOAD_FAULTS | SOFT_LIMIT_BIT) \
                    or event.load_resets >= MAX_LOAD_RESETS:
                break
            event.load_resets += 1
            ok, message = self.reset_fault()
            event.detail += f' load fault {bits} on the way back, reset: {message};'
        event.recovered = restored and back
        event.recovery_s = time.monotonic() - t0 if back else None
        if not back:
            event.detail += (f" not tracking within {RECOVERY_S:g} s ({seen['states']} states, "
                             f"fault bits {seen['bits']}, max |e| {seen['max_abs_e']:.3g} rad)")

    def _wait_tracking(self, seen: dict[str, Any]) -> tuple[bool, int]:
        """Spin until TRACKED_S of tracking (True, 0), a latched fault (False, bits), or
        RECOVERY_S without either (False, 0)."""
        t0 = time.monotonic()
        good_since: list[float | None] = [None]
        scanned = [t0]
        latched = [0]

        def done() -> bool:
            for t, _, u, e, fault in self.states_since(scanned[0]):
                scanned[0] = math.nextafter(t, math.inf)
                seen['states'] += 1
                seen['bits'] |= fault
                if math.isfinite(e):
                    seen['max_abs_e'] = max(seen['max_abs_e'], abs(e))
                if fault & ~SOFT_LIMIT_BIT:
                    latched[0] = fault & ~SOFT_LIMIT_BIT
                    return True
                if not (math.isfinite(e) and abs(e) <= self.error_limit):
                    good_since[0] = None
                elif good_since[0] is None:
                    good_since[0] = t
            return good_since[0] is not None and time.monotonic() - good_since[0] >= TRACKED_S
        finished = self.spin(RECOVERY_S, done)
        return finished and not latched[0], latched[0]

    def expect_no_fault(self, event: Event, t0: float, settle_s: float = 0.5) -> None:
        """Check an event that must not fault the axis: no fault bit, tracking goes on."""
        self.spin(settle_s)
        bits = self.unexpected_fault(t0)
        if bits:
            # A fault of LOAD_FAULTS only is the machine's (counted in load_resets); any
            # other bit means the event faulted the axis.
            if bits & ~LOAD_FAULTS:
                event.detected = False
            else:
                event.load_resets += 1
            event.detail += f' fault bits {bits} appeared;'
            self.reset_fault()
        self.check_recovery(event)


# -- the injectors: one function each ------------------------------------------------------------
def inject_nan(soak: Soak, rng: np.random.Generator) -> Event:
    """NaN or ±inf on one sensor topic in 1-5 complete samples (stamped now)."""
    topic = str(rng.choice(['angle', 'velocity', 'load_pressure']))
    value = float(rng.choice([math.nan, math.inf, -math.inf]))
    n = int(rng.integers(1, 6))
    event = Event('nan', f'{topic}={value} x{n}', soak.elapsed(), 'sensor_implausible',
                  limit_s=0.0)
    t0 = time.monotonic()
    stamps = []
    for _ in range(n):
        stamps.append(time.time_ns() + LEAD_NS)
        soak.sample(stamps[-1], {'angle': soak.theta(), topic: value})
        soak.spin(PERIOD_S)
    soak.expect_zero(event, t0, 2, stamps=stamps)
    return event


def inject_stall(soak: Soak, rng: np.random.Generator) -> Event:
    """The simulator stopped (SIGSTOP) for 0.4-1.2 s: no sample arrives."""
    stall_s = float(rng.uniform(0.4, 1.2))
    timeout_s = float(soak.node_params.get('safety.sensor_timeout_s', 0.25))
    event = Event('stall', f'{stall_s:.2f} s', soak.elapsed(), 'sensor_timeout',
                  limit_s=timeout_s + WATCHDOG_S)
    t0 = time.monotonic()
    soak.children.signal('actuator_sim_node', signal.SIGSTOP)
    try:
        soak.spin(stall_s)
    finally:
        soak.children.signal('actuator_sim_node', signal.SIGCONT)
    soak.expect_zero(event, t0, 1)
    return event


def inject_stamp(soak: Soak, rng: np.random.Generator) -> Event:
    """One complete sample with an implausible stamp (future, past, 1970, step, invalid)."""
    variant = str(rng.choice(['future_1h', 'past', 'epoch_1970', 'clock_step',
                              'nanosec_invalid']))
    now = time.time_ns()
    stamp = {'future_1h': now + 3600 * 10 ** 9,
             'past': now - int(rng.uniform(0.5, 30.0) * 1e9),
             'epoch_1970': 10 ** 9,
             'clock_step': now + int(rng.uniform(0.5, 5.0) * 1e9),
             'nanosec_invalid': now}[variant]
    event = Event('stamp', variant, soak.elapsed(), 'stamp_implausible', limit_s=0.0)
    t0 = time.monotonic()
    if variant == 'nanosec_invalid':
        # nanosec = 0xffffffff (sec of now): not a valid builtin_interfaces/Time. Either
        # outcome is safe and documented: the axis latches a stamp fault (answered with
        # stamp 0), or the wire parser rejects the message as malformed (dropped, counted
        # in corrupt_messages, never used).
        soak.spin(0.6, lambda: soak.corrupt_counted is not None)
        before = soak.corrupt_counted or 0
        for topic, cdr in soak.cdr.items():
            data = bytearray(cdr.pack(stamp, soak.theta() if topic == 'angle' else 0.0))
            struct.pack_into('<I', data, 8, 0xffffffff)
            soak.pubs[topic].publish(bytes(data))
        want = before + len(soak.cdr)
        outcome = soak.spin(DETECT_WAIT_S, lambda: soak.fault_seen(t0, 16)()
                            or (soak.corrupt_counted or 0) >= want)
        if outcome and not soak.fault_seen(t0, 16)():
            event.expect, event.limit_s = 'stamp fault, or dropped as corrupt', None
            event.detected = soak.corrupt_counted == want
            event.detail = (f'dropped as corrupt: corrupt_messages {before} -> '
                            f'{soak.corrupt_counted};')
            soak.expect_no_fault(event, t0, settle_s=0.0)
            return event
        answered = [0]
    else:
        # A sample older than a newer one completed meanwhile is dropped as stale before
        # its stamp is checked (core.axis, input assembly): one of the three messages
        # arriving after a simulator sample loses it. A broken driver clock sends many;
        # up to STAMP_TRIES samples (one sample period apart) until the fault shows.
        answered = []
        for i in range(STAMP_TRIES):
            answered.append(stamp + i * int(PERIOD_S * 1e9))
            soak.sample(answered[-1], {'angle': soak.theta()})
            if soak.spin(0.05, soak.fault_seen(t0, 16)):
                break
        event.detail = f'{len(answered)} sample(s) sent;'
    soak.expect_zero(event, t0, 16, stamps=answered)
    return event


def corrupt_messages(rng: np.random.Generator, cdr: dict[str, Any]
                     ) -> list[tuple[str, str, bytes]]:
    """Return 1-5 malformed CDR messages (topic, variant, bytes) built from valid ones."""
    from hydraulic_arc.bags import recording

    out = []
    position_at = recording.joint_state_template([recording.JOINT_NAME], n_position=1) \
        .dtype.fields['position'][1]
    for _ in range(int(rng.integers(1, 6))):
        topic = str(rng.choice(['angle', 'load_pressure']))
        variant = str(rng.choice(['truncated', 'huge_count', 'encapsulation_0x03',
                                  'first_byte_0x7f']))
        if topic == 'load_pressure' and variant == 'huge_count':
            variant = 'truncated'           # FluidPressure has no sequence
        data = bytearray(cdr[topic].pack(time.time_ns(), 0.0))
        if variant == 'truncated':
            # At least 8 bytes short: padding to a multiple of 4 cannot complete it.
            data = data[:int(rng.integers(8, len(data) - 7))]
        elif variant == 'huge_count':
            # The position count (1) precedes position[0], maybe with alignment padding.
            at = next(i for i in range(position_at - 4, 0, -4)
                      if struct.unpack_from('<I', data, i)[0] == 1)
            struct.pack_into('<I', data, at, 0xffffffff)
        elif variant == 'encapsulation_0x03':
            data[1] = 0x03
        else:
            data[0] = 0x7f
        out.append((topic, variant, bytes(data)))
    return out


def inject_corrupt(soak: Soak, rng: np.random.Generator) -> Event:
    """Malformed CDR on the sensor topics: dropped and counted, no fault, no change."""
    messages = corrupt_messages(rng, soak.cdr)
    event = Event('corrupt', ','.join(f'{t}:{v}' for t, v, _ in messages), soak.elapsed(),
                  'counted in corrupt_messages')
    soak.spin(0.6, lambda: soak.corrupt_counted is not None)
    before = soak.corrupt_counted
    t0 = time.monotonic()
    for topic, _, data in messages:
        soak.pubs[topic].publish(data)
        soak.spin(PERIOD_S)
    want = (before or 0) + len(messages)
    counted = soak.spin(DETECT_WAIT_S, lambda: (soak.corrupt_counted or 0) >= want)
    event.detected = before is not None and counted and soak.corrupt_counted == want
    event.detail = f'corrupt_messages {before} -> {soak.corrupt_counted} (sent {len(messages)});'
    soak.expect_no_fault(event, t0, settle_s=0.0)
    return event


def inject_lifecycle(soak: Soak, rng: np.random.Generator) -> Event:
    """Invalid change_state requests; the node answers success: false and keeps running."""
    variant = str(rng.choice(['configure_while_active', 'activate_while_active',
                              'cleanup_while_active', 'unknown_id', 'deactivate_twice']))
    event = Event('lifecycle', variant, soak.elapsed(), 'refused, node alive')
    t0 = time.monotonic()
    if variant == 'deactivate_twice':
        event.expect, event.limit_s = 'refused, 0 V while inactive', 0.0
        first = soak.transition(DEACTIVATE)
        second = soak.transition(DEACTIVATE)        # deactivate while inactive
        third = soak.transition(CONFIGURE)          # configure while inactive
        state = soak.lifecycle()
        event.detected = first and not second and not third and state == 'inactive'
        event.detail = (f'deactivate {first}, deactivate again {second}, configure {third}, '
                        f'state {state};')
        soak.expect_zero(event, t0, 0, restore=soak.reactivate)
        return event
    transition = {'configure_while_active': CONFIGURE, 'activate_while_active': ACTIVATE,
                  'cleanup_while_active': CLEANUP, 'unknown_id': 99}[variant]
    answered = soak.transition(transition)
    state = soak.lifecycle()
    event.detected = not answered and state == 'active'
    event.detail = f'success {answered}, state {state};'
    soak.expect_no_fault(event, t0)
    return event


#: Parameter changes: (name, value, must be accepted). Valid ones are restored afterwards.
PARAMETER_CHANGES = (
    ('safety.following_error_limit_rad', 0.12, True),
    ('control.ks1', 4000.0, True),
    ('safety.sensor_timeout_s', 0.3, True),
    ('control.k1', -5.0, False),                          # outside the declared range
    ('control.k1', math.nan, False),
    ('control.k1', 'abc', False),                         # wrong type
    ('safety.following_error_window_s', 0.01, False),     # below the delay: a relation
    ('control.inertia_min_kgm2', 1e3, False),             # above inertia_max_kgm2
    ('scenario', 'p2p', False),                           # read-only
)


def inject_params(soak: Soak, rng: np.random.Generator) -> Event:
    """One parameter change: a valid one applied (then restored) or an invalid one rejected."""
    name, value, valid = PARAMETER_CHANGES[int(rng.integers(len(PARAMETER_CHANGES)))]
    event = Event('params', f'{name}={value!r}', soak.elapsed(),
                  'applied' if valid else 'rejected, value kept')
    t0 = time.monotonic()
    old = soak.param(name)
    ok, reason = soak.set_param(name, value)
    now = soak.param(name)
    if valid:
        restored, _ = soak.set_param(name, old)
        event.detected = ok and now == value and restored and soak.param(name) == old
    else:
        event.detected = not ok and (now == old or (isinstance(old, float) and math.isnan(old)
                                                    and math.isnan(now)))
    event.detail = f'successful {ok} ({reason}); value {old!r} -> {now!r};'
    soak.expect_no_fault(event, t0)
    return event


def inject_foreign(soak: Soak, rng: np.random.Generator) -> Event:
    """A second publisher on valve_command (sending -0.0 V) until the fault is seen."""
    rate_hz = float(rng.choice([10.0, 50.0, 200.0]))
    event = Event('foreign', f'{rate_hz:g} Hz', soak.elapsed(), 'foreign_commander',
                  limit_s=FOREIGN_DETECT_S)
    from hydraulic_arc.nodes.common import raw_publisher

    pub = raw_publisher(soak.node, soak._foreign_type, 'valve_command', soak._control_qos)
    data = struct.pack('<4sd', b'\x00\x01\x00\x00', FOREIGN_VALUE)
    last = [0.0]

    def send() -> None:
        if time.monotonic() - last[0] >= 1.0 / rate_hz:
            last[0] = time.monotonic()
            pub.publish(data)
    t0 = time.monotonic()

    def restore() -> tuple[bool, str]:
        soak.node.destroy_publisher(pub)
        return soak.reset_fault(retry_s=5.0)
    soak.expect_zero(event, t0, 64, restore=restore, while_waiting=send)
    return event


#: The injectors: kind → function (the module docstring's table).
INJECTORS: dict[str, Callable[[Soak, np.random.Generator], Event]] = {
    'nan': inject_nan, 'stall': inject_stall, 'stamp': inject_stamp,
    'corrupt': inject_corrupt, 'lifecycle': inject_lifecycle, 'params': inject_params,
    'foreign': inject_foreign}


# -- the run ---------------------------------------------------------------------------------
def schedule(rng: np.random.Generator, kinds: Sequence[str]):
    """Yield (gap before, kind) forever: first every kind once in random order, then at random."""
    for kind in rng.permutation(list(kinds)):
        yield float(rng.uniform(*GAP_S)), str(kind)
    while True:
        yield float(rng.uniform(*GAP_S)), str(rng.choice(list(kinds)))


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarise(events: list[Event]) -> dict[str, dict[str, Any]]:
    """Return per kind: events, detected, time to 0 V p50/p99/max, recovered, failed."""
    out = {}
    for kind in list(INJECTORS) + sorted({e.kind for e in events} - set(INJECTORS)):
        chosen = [e for e in events if e.kind == kind]
        zeros = [e.time_to_zero_s for e in chosen if e.time_to_zero_s is not None]
        out[kind] = {'events': len(chosen), 'detected': sum(e.detected for e in chosen),
                     'zero_v_in_time': sum(bool(e.zero_in_time) for e in chosen
                                           if e.limit_s is not None),
                     'zero_v_expected': sum(e.limit_s is not None for e in chosen),
                     'time_to_zero_p50_s': _percentile(zeros, 50),
                     'time_to_zero_p99_s': _percentile(zeros, 99),
                     'time_to_zero_max_s': max(zeros) if zeros else None,
                     'recovered': sum(e.recovered for e in chosen),
                     'load_resets': sum(e.load_resets for e in chosen),
                     'failed': sum(not e.ok for e in chosen)}
    return out


def read_bag_counts(path: pathlib.Path, windows: dict[str, tuple[int, int]]) -> dict[str, int]:
    """Count per topic the bag's messages whose publish time lies in [first, last]."""
    from mcap.reader import make_reader

    counts = dict.fromkeys(windows, 0)
    with open(path, 'rb') as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(windows)):
            first, last = windows[channel.topic]
            if first <= message.publish_time <= last:
                counts[channel.topic] += 1
    return counts


def run_soak(minutes: float, seed: int, domain: int, out_dir: pathlib.Path,
             progress: Callable[[str], None]) -> dict[str, Any]:
    """Run the soak; return the report (see the module docstring)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from rclpy.executors import SingleThreadedExecutor

    run_s = 60.0 * minutes
    out_dir.mkdir(parents=True, exist_ok=True)
    bag = (out_dir / 'soak.mcap').resolve()
    if bag.exists():
        raise CliError(f'{bag} exists: not overwriting it')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    children = _Groups(dict(os.environ, PYTHONUNBUFFERED='1'))
    rng = np.random.default_rng(seed)
    events: list[Event] = []
    rss: list[tuple[float, float]] = []
    report: dict[str, Any] = {'minutes': minutes, 'seed': seed, 'domain_id': domain,
                              'bag': str(bag), 'logs': str(children.logdir)}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        node = rclpy.create_node('hydraulic_arc_soak')
        # Not the nodes' EventsExecutor: in rclpy 7.1 it fails ("null argument to internal
        # routine") when a service response arrives; the subscriptions drain their queues.
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        soak = Soak(node, executor, children)
        for command in soak_commands(bag):
            children.start(command)
        _start(soak, report, progress)
        controller_pid = children.proc('controller_node').pid
        soak.counting = True
        soak.t_start = time.monotonic()
        next_rss = 0.0
        progress(f'soak: {minutes:g} min, seed {seed}, domain {domain}, bag {bag}')
        for gap, kind in schedule(rng, list(INJECTORS)):
            since = time.monotonic()
            soak.spin(gap)
            bits = soak.unexpected_fault(since)
            if bits:      # a fault that no injection caused: recorded, reset, recovered
                event = Event('unexpected', f'fault bits {bits}', soak.elapsed(),
                              'no fault between events', unexpected_bits=bits)
                ok, message = soak.reset_fault()
                event.detail = f'restore: {message}'
                soak.check_recovery(event, ok)
                events.append(event)
                progress(f'{event.t_s:7.1f} s unexpected fault {bits}: {message}')
            if soak.elapsed() >= next_rss:
                value = rss_mib(controller_pid)
                if value is not None:
                    rss.append((soak.elapsed(), value))
                next_rss = soak.elapsed() + RSS_PERIOD_S
            # M minutes, and at least the first round: every kind once.
            if soak.elapsed() >= run_s and {e.kind for e in events} >= set(INJECTORS):
                break
            event = INJECTORS[kind](soak, rng)
            events.append(event)
            progress(f'{event.t_s:7.1f} s {event.kind:9s} {event.variant:40s} '
                     f"{'ok' if event.ok else 'FAILED'}{'' if event.ok else ': ' + event.detail}")
        value = rss_mib(controller_pid)
        if value is not None:
            rss.append((soak.elapsed(), value))
        soak.counting = False
        report['duration_s'] = soak.elapsed()
        stats = soak.trigger(soak.loop_stats)[1]
        report['loop_stats'] = json.loads(stats) if stats.startswith('{') else stats
        _finish(soak, report, bag)
        node.destroy_node()
    finally:
        signal.signal(signal.SIGTERM, previous)
        rclpy.try_shutdown()
        children.stop()         # SIGINT first: the recorder closes its bag
        children.kill_all()
    report['events'] = [dataclasses.asdict(e) | {'ok': e.ok} for e in events]
    report['by_kind'] = summarise(events)
    report['rss_mib'] = _rss_report(rss, run_s)
    report['outputs'] = {'valve_commands': soak.n_commands, 'controller_states': soak.n_states,
                         'foreign_commands': soak.n_foreign, 'bad': soak.n_bad,
                         'bad_examples': soak.bad_outputs}
    report['checks'] = _checks(report, events)
    report['ok'] = all(c['ok'] for c in report['checks'].values())
    return report


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _start(soak: Soak, report: dict[str, Any], progress: Callable[[str], None]) -> None:
    """Configure and activate the controller, start the simulator and the motion."""
    for transition, label in ((CONFIGURE, 'configure'), (ACTIVATE, 'activate')):
        if not soak.transition(transition):
            soak.spin(0.2)
            log = soak.children.logdir / 'controller_node.log'
            raise RuntimeError(f'controller_node refused to {label}: {soak.children.tail(log)}')
    # The recorder must be listening before the first sample is published.
    soak.spin(30.0, lambda: soak.node.count_subscribers('/controller_state') >= 2
              and soak.node.count_subscribers('/angle') >= 3)
    started, message = soak.trigger(soak.sim_start)
    end = time.monotonic() + 30.0
    while not started and time.monotonic() < end:     # endpoints not matched yet
        soak.spin(0.1)
        started, message = soak.trigger(soak.sim_start)
    if not started:
        raise RuntimeError(f'actuator_sim_node did not start: {message}')
    if not soak.spin(10.0, lambda: len(soak.states) > 10):
        raise RuntimeError('no controller_state after the simulator started')
    for name in ('control.command_limit_v', 'safety.following_error_limit_rad',
                 'safety.sensor_timeout_s', 'safety.command_ramp_s', 'reference_mode',
                 'control.sample_period_s'):
        soak.node_params[name] = soak.param(name)
    soak.limit_v = float(soak.node_params['control.command_limit_v'])
    soak.error_limit = float(soak.node_params['safety.following_error_limit_rad'])
    report['controller'] = {'parameters': soak.node_params, 'motion': soak.start_motion()}
    progress(f"controller: {report['controller']}")
    first = Event('start', SCENARIO, 0.0, 'tracking')
    soak.check_recovery(first)
    if not first.recovered:
        raise RuntimeError(f'the axis does not track at the start of the soak:{first.detail}')


def _finish(soak: Soak, report: dict[str, Any], bag: pathlib.Path) -> None:
    """Deactivate, stop simulator and controller, let the recorder catch up, read the bag."""
    report['final_deactivate'] = soak.transition(DEACTIVATE)
    soak.spin(0.3)
    windows = {t: (c[1], c[2]) for t, c in soak.received.items() if c[0]}
    report['child_exit_status'] = soak.children.stop(
        names=['actuator_sim_node', 'controller_node'])
    # Every message counted by the soak was sent before this point.
    want = {t: c[0] for t, c in soak.received.items() if c[0]}
    caught_up = soak.spin(60.0, lambda: all(soak.recorder_counts.get(t, 0) >= n
                                            for t, n in want.items()))
    report['child_exit_status'].update(soak.children.stop(names=['recorder_node'],
                                                          timeout_s=30.0))
    counts = read_bag_counts(bag, windows) if bag.exists() else {}
    report['bag_topics'] = {t: {'received': want[t], 'in_bag': counts.get(t, 0)}
                            for t in want}
    report['recorder_caught_up'] = caught_up


def _rss_report(rss: list[tuple[float, float]], run_s: float) -> dict[str, Any]:
    if not rss:
        return {'start': None, 'warm': None, 'end': None, 'samples': []}
    warm_at = min(RSS_WARMUP_S, run_s / 3.0)
    warm = next((v for t, v in rss if t >= warm_at), rss[-1][1])
    return {'start': rss[0][1], 'warm': warm, 'warm_at_s': warm_at, 'end': rss[-1][1],
            'growth_after_warm_mib': rss[-1][1] - warm,
            'samples': [[round(t, 1), round(v, 2)] for t, v in rss]}


def _checks(report: dict[str, Any], events: list[Event]) -> dict[str, dict[str, Any]]:
    """Return each check: ok and the figures behind it."""
    injected = [e for e in events if e.kind in INJECTORS]
    by_kind = report['by_kind']
    outputs = report['outputs']
    bag = report.get('bag_topics', {})
    rss = report['rss_mib']
    missing = [k for k in INJECTORS if not by_kind[k]['events']]
    zero = [e for e in injected if e.limit_s is not None]
    # The soak's own subscription may drop under load (keep-last history); the bag must
    # not: it holds at least every message the soak received in the same window.
    lost = {t: c for t, c in bag.items() if c['in_bag'] < c['received']}
    unexpected = [e for e in events if e.kind == 'unexpected']
    codes = report.get('child_exit_status', {})
    return {
        'every_kind_injected': {'ok': not missing, 'missing': missing},
        'no_bad_output': {'ok': outputs['bad'] == 0, 'bad': outputs['bad'],
                          'examples': outputs['bad_examples']},
        'detected': {'ok': all(e.detected for e in injected),
                     'failed': [f'{e.kind}:{e.variant}' for e in injected if not e.detected]},
        'zero_v_held': {'ok': all(e.time_to_zero_s is not None for e in zero),
                        'failed': [f'{e.kind}:{e.variant}' for e in zero
                                   if e.time_to_zero_s is None]},
        'zero_v_in_time': {'ok': all(e.zero_in_time for e in zero),
                           'failed': [f'{e.kind}:{e.variant} {e.time_to_zero_s}'
                                      for e in zero if not e.zero_in_time]},
        'recovered': {'ok': all(e.recovered for e in events),
                      'failed': [f'{e.kind}:{e.variant}' for e in events if not e.recovered]},
        'no_unexpected_fault': {'ok': not unexpected,
                                'faults': [e.variant for e in unexpected],
                                'load_faults_only': all(e.unexpected_bits & ~LOAD_FAULTS == 0
                                                        for e in unexpected)},
        'bag_complete': {'ok': bool(bag) and not lost and report.get('recorder_caught_up',
                                                                     False),
                         'lost': lost},
        'memory_flat': {'ok': rss['warm'] is not None
                        and rss['growth_after_warm_mib'] <= RSS_GROWTH_LIMIT_MIB,
                        'growth_mib': rss.get('growth_after_warm_mib'),
                        'limit_mib': RSS_GROWTH_LIMIT_MIB},
        'clean_exit': {'ok': bool(codes) and all(c == 0 for c in codes.values()),
                       'exit_status': codes},
    }


def _fmt(value: Any, scale: float = 1.0, unit: str = '') -> str:
    return '–' if value is None else f'{value * scale:.0f}{unit}'


def table(report: dict[str, Any]) -> str:
    """Return the report as a Markdown table (events by kind, then RSS and the checks)."""
    lines = ['| kind | events | detected | 0 V in time | time to 0 V p50 / p99 | recovered |',
             '|---|---|---|---|---|---|']
    for kind, row in report['by_kind'].items():
        if not row['events'] and kind not in INJECTORS:
            continue
        zero = (f"{row['zero_v_in_time']}/{row['zero_v_expected']}"
                if row['zero_v_expected'] else '–')
        lines.append(f"| {kind} | {row['events']} | {row['detected']}/{row['events']} | "
                     f"{zero} | {_fmt(row['time_to_zero_p50_s'], 1e3, ' ms')} / "
                     f"{_fmt(row['time_to_zero_p99_s'], 1e3, ' ms')} | "
                     f"{row['recovered']}/{row['events']} |")
    rss = report['rss_mib']
    lines.append('')
    if rss['start'] is not None:
        lines.append(f"controller RSS: {rss['start']:.1f} MiB at start, {rss['warm']:.1f} MiB "
                     f"at {rss['warm_at_s']:.0f} s, {rss['end']:.1f} MiB at the end")
    unexpected = report['by_kind'].get('unexpected', {}).get('events', 0)
    resets = sum(row['load_resets'] for row in report['by_kind'].values())
    lines.append(f'faults without an injection: {unexpected}; load faults reset again on the '
                 f'way back: {resets}')
    lines.append('checks: ' + ', '.join(f"{name} {'ok' if c['ok'] else 'FAILED'}"
                                        for name, c in report['checks'].items()))
    return '\n'.join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the soak verb's options to ``parser``."""
    parser.add_argument('--minutes', type=float, default=10.0, metavar='M',
                        help='length of the run (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=0, metavar='K',
                        help='seed of the injector (numpy Generator; default: %(default)s)')
    parser.add_argument('--json', type=pathlib.Path, default=None, metavar='FILE',
                        help='write the report as JSON to this file')
    parser.add_argument('--out', type=pathlib.Path, default=None, metavar='DIR',
                        help='folder of the bag soak.mcap (default: out/soak/<time>)')
    parser.add_argument('--domain-id', type=int, default=None, metavar='N',
                        help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else a free one claimed '
                        'for the run)')


def run(args: argparse.Namespace) -> int:
    """Run the soak verb; return 0 when every check passed, 1 when one failed."""
    if not (math.isfinite(args.minutes) and args.minutes > 0):
        raise CliError(f'--minutes must be positive, got {args.minutes}')
    domain = _domain_id(args.domain_id)
    out = args.out or pathlib.Path('out') / 'soak' / time.strftime('%Y%m%d_%H%M%S')
    try:
        import rclpy  # noqa: F401 - only to fail early with a clear message
    except ImportError:
        raise CliError('rclpy is not importable: pip install -r requirements-ros.txt, or '
                       'source a ROS 2 Jazzy install') from None
    try:
        report = run_soak(args.minutes, args.seed, domain, out,
                          lambda line: print(line, file=sys.stderr, flush=True))
    except RuntimeError as exc:
        print(f"hydraulic_arc: error: soak stopped: {' '.join(str(exc).split())}",
              file=sys.stderr)
        return 1
    print(table(report))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1, default=str) + '\n')
    return 0 if report['ok'] else 1
