"""controller_node: the ARC(v) / DCARC / PID axis controller as a ROS 2 lifecycle node.

Lifecycle states (rclpy.lifecycle):

- unconfigured: parameters declared and validated, no subscriptions, nothing published
  but /diagnostics;
- inactive (after ``configure``): sensors subscribed, the control law built; every complete
  sample is answered with 0 V;
- active (after ``activate``): estimates and filters start from their initial values, the
  first complete sample starts the scenario's reference (initialised at the measured state,
  (23)); every complete sample is answered with one command;
- ``deactivate`` (and ``shutdown``, Ctrl-C, SIGTERM) publish 0 V.

The node is wiring only: the control law is :class:`hydraulic_arc.core.controllers.Controller`,
the safety logic :class:`hydraulic_arc.core.safety.SafetySupervisor`.

The sensors are read from raw CDR bytes and the command and ``controller_state`` go out
pre-serialised (:mod:`hydraulic_arc.nodes.common`); ``~/loop_stats`` (std_srvs/Trigger)
answers with the loop's latency and late samples as JSON (:class:`LoopStats`).
"""

from __future__ import annotations

import array
import dataclasses
import json
import math
import struct
import time

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from hydraulic_arc.bags import recording
from hydraulic_arc.core.controllers import I_E, I_U, I_YD, I_YD1, I_YD2, INTERNALS, Controller
from hydraulic_arc.nodes.common import (CONTROL_QOS, DIAGNOSTICS_QOS, STATE_QOS, CdrMessage,
                                        changes_of, dataclass_from_node, declare_dataclass,
                                        diagnostics, load_named_scenario, parse_fluid_pressure,
                                        parse_joint_state, period_ns, raw_publisher,
                                        raw_subscription, run)
from hydraulic_arc.core.params import ConfigError, ControllerParams, Params, spec
from hydraulic_arc.core.safety import OK, WARN, SafetyParams, SafetySupervisor, fault_names
from hydraulic_arc.core.simulation import scenario_reference
from hydraulic_arc.core.trajectories import PointToPoint, sample_times, scenario_trajectory

#: Names of controller_state: the internals, then the fault bits (hydraulic_arc.core.safety.Fault).
STATE_NAMES = list(INTERNALS) + ['fault']
_PENDING_MAX = 64
_F64 = struct.Struct('<d')


class LoopStats:
    """Latency of the answers and the share of late samples, for ``~/loop_stats``.

    The latency of a sample runs from the receipt of the message that completes it (the
    start of its callback) to the return of the command's publish, ``perf_counter_ns``;
    ``compute`` is the part before the publish call (parsing, safety, control law). The
    latest :attr:`WINDOW` samples are kept. A sample is late when its command goes
    out more than one sample period after its stamp (system clock: meaningful where the
    stamps are the system time, as the simulator's in real-time mode; off with
    ``use_sim_time``), and skipped when no sample with its index k arrived at all.
    """

    WINDOW = 1 << 17          # 26 s at 5 kHz

    def __init__(self) -> None:
        self._latency_ns = array.array('q', bytes(8 * self.WINDOW))
        self._compute_ns = array.array('q', bytes(8 * self.WINDOW))
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        self.answered = 0
        self.late = 0
        self.skipped = 0

    def add(self, latency_ns: int, compute_ns: int, late: bool, skipped: int) -> None:
        """Count one answered sample, and the samples skipped before it."""
        self._latency_ns[self.answered % self.WINDOW] = latency_ns
        self._compute_ns[self.answered % self.WINDOW] = compute_ns
        self.answered += 1
        self.late += late
        self.skipped += skipped

    def summary(self, wall_stamps: bool) -> dict:
        """Return the figures (latency in µs), ``late_fraction`` null without wall stamps."""
        n = min(self.answered, self.WINDOW)

        def percentiles(values: array.array) -> list:
            if not n:
                return [None, None, None]
            return np.percentile(np.frombuffer(values, dtype=np.int64)[:n] / 1e3,
                                 [50, 99, 100]).tolist()

        p50, p99, top = percentiles(self._latency_ns)
        c50, c99, _ = percentiles(self._compute_ns)
        due = self.answered + self.skipped
        late = (self.late + self.skipped) / due if wall_stamps and due else None
        return {'samples': self.answered, 'latency_us_p50': p50, 'latency_us_p99': p99,
                'latency_us_max': top, 'compute_us_p50': c50, 'compute_us_p99': c99,
                'latency_window': n,
                'late_samples': self.late if wall_stamps else None,
                'skipped_samples': self.skipped, 'late_fraction': late}


@dataclasses.dataclass(frozen=True)
class ControllerNodeOptions(Params):
    """Top-level parameters of controller_node (besides ``control.*`` and ``safety.*``)."""

    scenario: str = spec('sine', '', 'Scenario of scenarios.yaml whose reference is tracked.',
                         read_only=True)
    scenarios_file: str = spec('', '', 'The scenarios.yaml to read; empty: the package one.',
                               read_only=True)
    duration_s: float = spec(
        0.0, 's', 'Length of the precomputed reference table, 0: the scenario duration; '
        'past it the trajectory is evaluated sample by sample.', 0.0, 1e5, read_only=True)
    max_stamp_skew_s: float = spec(
        0.0, 's', '0: a sample is the three sensor messages with one stamp; > 0: the newest '
        'message of each topic once their stamps lie within this skew.', 0.0, 1.0)
    autostart: bool = spec(False, '', 'Configure and activate at start-up (no lifecycle '
                           'manager needed).', read_only=True)
    diagnostics_period_s: float = spec(0.25, 's', 'Period of the /diagnostics status.',
                                       0.01, 10.0, read_only=True)


class ControllerNode(LifecycleNode):
    """Subscribe to the sensors, run the control law, publish the valve command."""

    def __init__(self, **kwargs) -> None:
        super().__init__('controller_node', **kwargs)
        declare_dataclass(self, ControllerParams, 'control.')
        declare_dataclass(self, SafetyParams, 'safety.')
        declare_dataclass(self, ControllerNodeOptions)
        self.options = dataclass_from_node(self, ControllerNodeOptions)
        self.control_params = dataclass_from_node(self, ControllerParams, 'control.')
        self.supervisor = SafetySupervisor(
            dataclass_from_node(self, SafetyParams, 'safety.'),
            self.control_params.supply_pressure_pa, self.control_params.command_limit_v)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.controller: Controller | None = None
        self.lifecycle = 'unconfigured'
        self._subscriptions = []
        self._command = CdrMessage(recording.float64_template(), 'data')
        self._state = CdrMessage(recording.joint_state_template(
            STATE_NAMES, n_position=len(STATE_NAMES)), 'position')
        self.stats = LoopStats()
        self._received_ns = 0
        self._wall_stamps = not self.get_parameter('use_sim_time').value
        self._last_command_v = 0.0
        self._samples = 0
        self._steps = 0
        self._rate_mark = (time.monotonic(), 0)
        self._rate_hz = 0.0
        self._reset_run()
        self._command_pub = raw_publisher(self, Float64, 'valve_command', CONTROL_QOS)
        self._state_pub = raw_publisher(self, JointState, 'controller_state', STATE_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               DIAGNOSTICS_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.02, self._on_watchdog, clock=steady)
        self.create_timer(self.options.diagnostics_period_s, self._publish_diagnostics,
                          clock=steady)
        self.create_service(Trigger, '~/reset_fault', self._on_reset_fault)
        self.create_service(Trigger, '~/loop_stats', self._on_loop_stats)
        if self.options.autostart:
            self.trigger_configure()
            self.trigger_activate()

    # -- lifecycle ---------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Build the control law, load the scenario and subscribe to the sensors."""
        try:
            self.scenario = load_named_scenario(self.options.scenario,
                                                self.options.scenarios_file,
                                                self.options.duration_s)
        except ConfigError as exc:
            self.get_logger().error(str(exc))
            return TransitionCallbackReturn.FAILURE
        self.controller = Controller(self.control_params)
        # Compile (or load) the kernel now: a first step that takes 100 ms would trip the
        # sensor timeout.
        Controller(self.control_params).step(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._subscriptions = [
            raw_subscription(self, JointState, 'angle', self._on_angle, CONTROL_QOS),
            raw_subscription(self, JointState, 'velocity', self._on_velocity, CONTROL_QOS),
            raw_subscription(self, FluidPressure, 'load_pressure', self._on_pressure,
                             CONTROL_QOS),
            self.create_subscription(Float64, 'target_angle', self._on_target, CONTROL_QOS)]
        self.lifecycle = 'inactive'
        self._publish_command(0.0)
        self.get_logger().info(f'configured: {self.control_params.controller}, scenario '
                               f'{self.options.scenario}')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start a fresh run: initial estimates, faults cleared, reference on next sample."""
        self.controller.reset()
        self.supervisor.arm()
        self._reset_run()
        self.stats.reset()
        self.lifecycle = 'active'
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Hold the valve at 0 V."""
        self.lifecycle = 'inactive'
        self._publish_command(0.0)
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the subscriptions and the control law."""
        for sub in self._subscriptions:
            self.destroy_subscription(sub)
        self._subscriptions = []
        self.controller = None
        self.lifecycle = 'unconfigured'
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish 0 V before the node goes."""
        self.lifecycle = 'finalized'
        self._publish_command(0.0)
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish 0 V; the node returns to unconfigured."""
        self._publish_command(0.0)
        self.lifecycle = 'unconfigured'
        return TransitionCallbackReturn.SUCCESS

    # -- sensors -----------------------------------------------------------------------
    def _reset_run(self) -> None:
        self._start_ns: int | None = None
        self._table: np.ndarray | None = None
        self._trajectory = None
        self._last_ns = -1
        self._last_k = -1
        self._counted_k = -1
        self._pending: dict[int, list] = {}
        self._latest = [None, None, None]
        self._fresh = [False, False, False]

    def _on_angle(self, data: bytes) -> None:
        self._received_ns = time.perf_counter_ns()
        stamped = parse_joint_state(data, 0)
        if stamped is not None:
            self._feed(0, *stamped)

    def _on_velocity(self, data: bytes) -> None:
        self._received_ns = time.perf_counter_ns()
        stamped = parse_joint_state(data, 1)
        if stamped is not None:
            self._feed(1, *stamped)

    def _on_pressure(self, data: bytes) -> None:
        self._received_ns = time.perf_counter_ns()
        stamped = parse_fluid_pressure(data)
        if stamped is not None:
            self._feed(2, *stamped)

    def _feed(self, channel: int, ns: int, value: float) -> None:
        """Assemble complete samples: same stamp, or newest of each within the skew."""
        skew_ns = period_ns(self.options.max_stamp_skew_s)
        if skew_ns > 0:
            self._latest[channel] = (ns, value)
            self._fresh[channel] = True
            if not all(self._fresh):
                return
            stamps = [entry[0] for entry in self._latest]
            if max(stamps) - min(stamps) > skew_ns:
                return
            self._fresh = [False, False, False]
            newest = max(stamps)
            if newest > self._last_ns:
                self._process(newest, *(entry[1] for entry in self._latest))
            return
        if ns < self._last_ns:
            return
        entry = self._pending.setdefault(ns, [None, None, None])
        entry[channel] = value
        if None in entry:
            if len(self._pending) > _PENDING_MAX:
                del self._pending[min(self._pending)]
            return
        del self._pending[ns]
        if ns == self._last_ns:
            # A re-sent sample that was answered already: answering twice would make a
            # lock-step simulator take the second answer for the next sample.
            return
        for old in [k for k in self._pending if k < ns]:
            del self._pending[old]
        self._process(ns, *entry)

    def _process(self, ns: int, theta: float, omega: float, p_l: float) -> None:
        """Run one control step on a complete sample and publish command and internals."""
        self._samples += 1
        self._last_ns = ns
        usable = self.supervisor.check_sample(theta, omega, p_l, time.monotonic())
        if self.lifecycle != 'active' or self.controller is None:
            self._publish_command(0.0)
            return
        if self._start_ns is None:
            if not usable:
                self._publish_command(0.0)
                return
            self._start_reference(ns, theta, omega)
        params = self.control_params
        k = int(round((ns - self._start_ns) / period_ns(params.sample_period_s)))
        self._last_k = k
        t = k * params.sample_period_s
        yd, yd1, yd2 = self._reference(k)
        internals = self.controller.internals
        if usable:
            u_law = self.controller.step(theta, omega, p_l, yd, yd1, yd2)
            self.supervisor.check_following_error(internals[I_E], t)
            u = self.supervisor.limit_command(u_law, theta)
            self._steps += 1
        else:
            internals[:] = math.nan
            internals[I_YD], internals[I_YD1], internals[I_YD2] = yd, yd1, yd2
            u = 0.0
        internals[I_U] = u
        computed_ns = time.perf_counter_ns()
        self._publish_command(u)
        self._count_answer(ns, k, computed_ns)
        self._state_pub.publish(self._state.pack_doubles(
            ns, internals.tobytes() + _F64.pack(self.supervisor.fault_code)))

    def _count_answer(self, ns: int, k: int, computed_ns: int) -> None:
        latency_ns = time.perf_counter_ns() - self._received_ns
        late = (self._wall_stamps
                and time.time_ns() - ns > period_ns(self.control_params.sample_period_s))
        skipped = k - self._counted_k - 1 if self._counted_k >= 0 else 0
        self._counted_k = k
        self.stats.add(latency_ns, computed_ns - self._received_ns, late, max(skipped, 0))

    def _start_reference(self, ns: int, theta: float, omega: float) -> None:
        """Start the scenario's reference at this sample from the measured state (23)."""
        self._start_ns = ns
        t = sample_times(self.scenario.duration_s, self.control_params.sample_period_s)
        self._table = scenario_reference(self.scenario, t, theta, omega)
        self._trajectory = scenario_trajectory(self.scenario, theta, omega, 0.0)

    def _reference(self, k: int) -> tuple[float, float, float]:
        """Return (y_d, ẏ_d, ÿ_d) at sample k: the table, else the trajectory itself."""
        if self._table is not None and 0 <= k < self._table.shape[1]:
            column = self._table[:, k]
            return float(column[0]), float(column[1]), float(column[2])
        return self._trajectory.sample(k * self.control_params.sample_period_s)

    def _on_target(self, msg: Float64) -> None:
        """Plan a point-to-point move from the current reference state to a new angle."""
        target = msg.data
        limits = self.supervisor.params
        if self.lifecycle != 'active' or self._start_ns is None:
            self.get_logger().warning('target_angle ignored: not active with a sample yet')
            return
        if not (math.isfinite(target)
                and limits.soft_angle_min_rad < target < limits.soft_angle_max_rad):
            self.get_logger().warning(f'target_angle {target} rad ignored: outside the soft '
                                      'angle limits')
            return
        k = self._last_k + 1
        t = k * self.control_params.sample_period_s
        s = self.scenario
        try:
            move = PointToPoint(self._reference(k), target, t, s.max_velocity_rad_s,
                                s.max_acceleration_rad_s2, s.max_jerk_rad_s3)
        except ValueError as exc:
            self.get_logger().error(f'target_angle {target} rad: {exc}')
            return
        self._table = None
        self._trajectory = move
        self.get_logger().info(f'moving to {target:.4g} rad in {move.duration_s:.3g} s')

    # -- outputs -----------------------------------------------------------------------
    def _publish_command(self, command_v: float) -> None:
        if not math.isfinite(command_v):   # never reached: the supervisor limits first
            command_v = 0.0
        self._last_command_v = command_v
        self._command_pub.publish(self._command.pack(0, command_v))

    def publish_zero(self) -> None:
        """Publish 0 V and wait briefly until the subscribers have it (shutdown path)."""
        self._publish_command(0.0)
        try:
            self._command_pub.wait_for_all_acked(Duration(seconds=0.5))
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass

    def _on_watchdog(self) -> None:
        if self.lifecycle == 'active' and self.supervisor.check_timeout(time.monotonic()):
            self._publish_command(0.0)

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        mark_t, mark_n = self._rate_mark
        if now > mark_t:
            self._rate_hz = (self._samples - mark_n) / (now - mark_t)
        self._rate_mark = (now, self._samples)
        level, message = self.supervisor.status()
        if self.lifecycle != 'active':
            level, message = (OK, f'{self.lifecycle}: valve held at 0 V') if level == OK \
                else (level, message)
        elif self._start_ns is None and level == OK:
            level, message = WARN, 'active, waiting for the first complete sensor sample'
        values = {'lifecycle': self.lifecycle, 'controller': self.control_params.controller,
                  'scenario': self.options.scenario,
                  'fault': fault_names(self.supervisor.fault_code),
                  'fault_code': self.supervisor.fault_code,
                  'command_v': self._last_command_v, 'samples': self._samples,
                  'steps': self._steps, 'sample_rate_hz': self._rate_hz}
        self._diag_pub.publish(diagnostics(self.get_clock().now().to_msg(),
                                           f'{self.get_name()}: axis controller', level,
                                           message, values))

    # -- services and parameters -------------------------------------------------------
    def _on_reset_fault(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        """Clear latched faults once their cause is gone; restart the reference."""
        had_fault = self.supervisor.faulted
        response.success, response.message = self.supervisor.reset(time.monotonic())
        if response.success and had_fault:
            self._start_ns = None      # the reference restarts from the measured state
            if self.supervisor.params.reset_estimates_on_fault_reset and self.controller:
                self.controller.reset()
                response.message += '; estimates reset'
            else:
                response.message += '; estimates kept'
        self.get_logger().info(f'reset_fault: {response.message}')
        return response

    def _on_loop_stats(self, request: Trigger.Request,
                       response: Trigger.Response) -> Trigger.Response:
        """Answer with :meth:`LoopStats.summary` as JSON (since the last activation)."""
        response.success = True
        response.message = json.dumps(self.stats.summary(self._wall_stamps))
        return response

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """Validate a parameter change as a whole; keep the running values on rejection."""
        control = changes_of(parameters, 'control.')
        safety = changes_of(parameters, 'safety.')
        options = {p.name: p.value for p in parameters if '.' not in p.name}
        try:
            new_control = (dataclass_from_node(self, ControllerParams, 'control.', control)
                           if control else self.control_params)
            new_safety = (dataclass_from_node(self, SafetyParams, 'safety.', safety)
                          if safety else self.supervisor.params)
            new_options = (dataclass_from_node(self, ControllerNodeOptions, '', options)
                           if options else self.options)
            if self.controller is not None and new_control is not self.control_params:
                self.controller.set_params(new_control)
        except (ConfigError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.control_params = new_control
        self.options = new_options
        self.supervisor.set_limits(new_safety, new_control.supply_pressure_pa,
                                   new_control.command_limit_v)
        return SetParametersResult(successful=True)


def publish_zero_on_exit(node: ControllerNode) -> None:
    """Exit hook of :func:`hydraulic_arc.nodes.common.run_nodes`: send 0 V, wait for acks."""
    node.publish_zero()


def main(args: list[str] | None = None) -> int:
    """Run controller_node until Ctrl-C or SIGTERM; 0 V is the last command it sends."""
    return run(ControllerNode, args, publish_zero_on_exit)


if __name__ == '__main__':
    raise SystemExit(main())
