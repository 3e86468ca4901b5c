"""The soak's own node: it observes the outputs, publishes samples and drives the services.

The checks of one event (:class:`~hydraulic_arc.tools.soak.checks.EventChecks`) are a base
of :class:`Soak`, so that an injector calls ``soak.expect_zero(...)`` on the one object.
"""

from __future__ import annotations

import collections
import math
import time
from typing import Any, Callable

from hydraulic_arc.tools.demo import RECORDER_STATUS
from hydraulic_arc.tools.soak.checks import EventChecks
from hydraulic_arc.tools.soak.event import (ACTIVATE, DEACTIVATE, HISTORY, HOME_TIMEOUT_S,
                                            HOME_TOLERANCE_RAD)
from hydraulic_arc.tools.soak.processes import ProcessGroups

#: A query or a set that got no answer is sent again after this long (s), see Soak.call.
RESEND_S = 2.0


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


class Soak(EventChecks):
    """The soak's own node: observes the outputs, injects the abuses, drives the services.

    :param node: an rclpy node in the soak's context; :param executor: its executor.
    :param children: the node processes.
    """

    def __init__(self, node: Any, executor: Any, children: ProcessGroups) -> None:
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

    def call(self, client: Any, request: Any, timeout_s: float = 10.0,
             resend_s: float | None = None) -> Any:
        """Call a service and return its response; RuntimeError when it does not answer.

        :param resend_s: for a request that may be repeated (a query, setting a value),
            send it again this often until answered: a first request can be lost while the
            response reader is still being matched. None: sent once (a transition).
        """
        if not self.spin(timeout_s, client.service_is_ready):
            raise RuntimeError(f'service {client.srv_name} not available')
        end = time.monotonic() + timeout_s
        while True:
            future = client.call_async(request)
            wait = end - time.monotonic() if resend_s is None else min(resend_s,
                                                                       end - time.monotonic())
            if self.spin(max(wait, 0.0), future.done, future):
                return future.result()
            if time.monotonic() >= end:
                raise RuntimeError(f'service {client.srv_name} did not answer in '
                                   f'{timeout_s} s')
            client.remove_pending_request(future)

    def transition(self, transition_id: int) -> bool:
        request = self._msgs['ChangeState'].Request()
        request.transition.id = transition_id
        return bool(self.call(self.change, request).success)

    def lifecycle(self) -> str:
        return self.call(self.get_state, self._msgs['GetState'].Request(),
                         resend_s=RESEND_S).current_state.label

    def trigger(self, client: Any) -> tuple[bool, str]:
        response = self.call(client, self._msgs['Trigger'].Request())
        return bool(response.success), response.message

    def set_param(self, name: str, value: Any) -> tuple[bool, str]:
        from rclpy.parameter import Parameter

        request = self._msgs['SetParameters'].Request()
        request.parameters = [Parameter(name, value=value).to_parameter_msg()]
        result = self.call(self.set_params, request, resend_s=RESEND_S).results[0]
        return bool(result.successful), result.reason

    def param(self, name: str) -> Any:
        from rclpy.parameter import parameter_value_to_python

        request = self._msgs['GetParameters'].Request(names=[name])
        values = self.call(self.get_params, request, resend_s=RESEND_S).values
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

    # -- restoring after an event --------------------------------------------------------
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
