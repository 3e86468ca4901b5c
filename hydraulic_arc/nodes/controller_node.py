"""controller_node: the ARC(v) / DCARC / PID axis controller as a ROS 2 lifecycle node.

Lifecycle states (rclpy.lifecycle):

- unconfigured: parameters declared and validated, no subscriptions, nothing published
  but /diagnostics;
- inactive (after ``configure``): sensors subscribed, the control law built; every complete
  sample is answered with 0 V (and its ``controller_state``);
- active (after ``activate``): estimates and filters start from their initial values; the
  first complete sample starts the reference: it holds the measured angle
  (``reference_mode: hold``, the default) until a ``target_angle`` or ``~/start_scenario``,
  or starts the scenario from the measured state (``reference_mode: scenario``, (23));
  the command limit ramps up over ``safety.command_ramp_s``;
- ``deactivate`` (and ``shutdown``, Ctrl-C, SIGTERM) publish 0 V.

A transition that is not valid in the current state (deactivate while inactive, configure
while active) is answered ``success: false`` and the node keeps running.

The node is wiring only, as control_toolbox's ``PidROS`` is around ``Pid``: it binds the
parameters, topics, services, the watchdog thread and the executor to
:class:`hydraulic_arc.core.axis.Axis` (what is done with a sample) and
:class:`hydraulic_arc.core.cycle.Watchdog` (the sensor timeout and the stalls of this
process). It also watches the graph: another publisher on its command topic latches
``foreign_commander``, and a second node of the same name refuses to start.

The sensors are read from raw CDR bytes and the command and ``controller_state`` go out
pre-serialised (:mod:`hydraulic_arc.bags.wire`); ``~/loop_stats`` (std_srvs/Trigger)
answers with the loop's latency and late samples as JSON (:class:`LoopStats`), and
``~/fault_history`` (std_srvs/Trigger) with the last faults, their samples and their clearing
(:class:`hydraulic_arc.core.fault_history.FaultHistory`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                       ReliabilityPolicy)
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Bool, Float64, Float64MultiArray
from std_srvs.srv import Trigger

from hydraulic_arc.bags import wire
from hydraulic_arc.core.axis import (ANGLE, CHANNEL_TOPICS, PRESSURE, PRESSURE_A,
                                     PRESSURE_B, STATE_NAMES, VELOCITY, Axis, AxisOptions,
                                     LoopStats)
from hydraulic_arc.core.cycle import Watchdog, next_tick
from hydraulic_arc.core.params import ConfigError, ControllerParams, RealtimeOptions, spec
from hydraulic_arc.core.safety import SafetyParams
from hydraulic_arc.nodes.common import (CONTROL_QOS, DIAGNOSTICS_QOS, STATE_QOS, changes_of,
                                        dataclass_from_node, declare_dataclass, diagnostics,
                                        guard_transitions, load_named_scenario,
                                        other_publishers, raw_publisher,
                                        refuse_duplicate_name, run)
from hydraulic_arc.nodes.hardware_mode import HardwareMode
from hydraulic_arc.nodes.realtime import GcGuard, apply_realtime, keep_off_shared_memory

__all__ = ['ControllerNode', 'ControllerNodeOptions', 'LoopStats', 'STATE_NAMES', 'main',
           'take_backlog']

#: How long start-up looks for another node of the same name (discovery needs a moment).
#: One discovered later still shows: its command publisher latches foreign_commander.
DUPLICATE_CHECK_S = 2.0
#: Period of the graph check for foreign publishers on the command topic (steady clock).
GRAPH_CHECK_S = 0.5
#: Most messages one look takes from one sensor subscription (a bound, never reached with
#: the keep-last 100 queues: taking is far faster than a driver publishes).
DRAIN_MAX = 1000
#: perf_counter and monotonic read one clock (Linux: CLOCK_MONOTONIC): a callback then reads
#: it once.
_ONE_CLOCK = (time.get_clock_info('perf_counter').implementation
              == time.get_clock_info('monotonic').implementation)


@dataclasses.dataclass(frozen=True)
class ControllerNodeOptions(AxisOptions):
    """Top-level parameters of controller_node (besides ``control.*`` and ``safety.*``):
    the axis options, then what only the node uses."""

    scenario: str = spec('sine', '', 'Scenario of scenarios.yaml run by start_scenario (and '
                         'on activation with reference_mode scenario).', read_only=True)
    scenarios_file: str = spec('', '', 'The scenarios.yaml to read; empty: the package one.',
                               read_only=True)
    duration_s: float = spec(
        0.0, 's', 'Length of the precomputed reference table, 0: the scenario duration; '
        'past it the trajectory is evaluated sample by sample.', 0.0, 1e5, read_only=True)
    joint_name: str = spec('', '', 'Joint read from the JointState messages; empty: the '
                           'first entry. A message without it latches joint_missing.',
                           read_only=True)
    sensor_qos: str = spec('reliable', '', 'Reliability of the sensor subscriptions.',
                           choices=('reliable', 'best_effort'), read_only=True)
    valve_message: str = spec('float64', '', 'valve_command type: std_msgs Float64, or '
                              'Float64MultiArray (forward_command_controller).',
                              choices=('float64', 'float64_multi_array'), read_only=True)
    command_deadline_s: float = spec(
        0.05, 's', 'Deadline QoS the command publisher offers; 0: none.', 0.0, 10.0,
        read_only=True)
    command_liveliness_s: float = spec(
        0.5, 's', 'Liveliness lease the command publisher offers; 0: none.', 0.0, 60.0,
        read_only=True)
    autostart: bool = spec(False, '', 'Configure and activate at start-up (no lifecycle '
                           'manager needed).', read_only=True)
    diagnostics_period_s: float = spec(0.25, 's', 'Period of the /diagnostics status.',
                                       0.01, 10.0, read_only=True)
    hardware: str = spec(
        '', '', "In-process loop: the hardware interface 'package.module:Class' that reads "
        'the sensors and writes the valve in a control thread of this process, its '
        'parameters under hardware_params.*; empty: the topic mode (sensor and command '
        'topics).', read_only=True)
    monitor_period_s: float = spec(
        0.02, 's', 'In-process loop: period of the decimated controller_state, joint_states '
        'and pressure topics.', 0.001, 10.0, read_only=True)
    trace_dir: str = spec(
        '', '', 'In-process loop: folder of the full-rate trace bag of every cycle '
        '(hardware_<date>_<time>.mcap per activation); empty: no trace.', read_only=True)


class ControllerNode(LifecycleNode):
    """Subscribe to the sensors, run the axis core, publish the valve command."""

    def __init__(self, **kwargs) -> None:
        # One lock for the axis: the executor's callbacks and the watchdog thread take it.
        self._lock = threading.RLock()
        super().__init__('controller_node', **kwargs)
        guard_transitions(self, self._locked, lambda: self._publish_command_zero())
        declare_dataclass(self, ControllerParams, 'control.')
        declare_dataclass(self, SafetyParams, 'safety.')
        declare_dataclass(self, ControllerNodeOptions)
        declare_dataclass(self, RealtimeOptions)
        refuse_duplicate_name(self, DUPLICATE_CHECK_S)
        self._realtime = dataclass_from_node(self, RealtimeOptions)
        self._realtime_in_effect: dict | None = None
        self._gc = GcGuard(self._realtime.python_gc)
        options = dataclass_from_node(self, ControllerNodeOptions)
        self.axis = Axis(dataclass_from_node(self, ControllerParams, 'control.'),
                         dataclass_from_node(self, SafetyParams, 'safety.'), options)
        self._wall_stamps = not self.get_parameter('use_sim_time').value
        self.cycle = Watchdog(self.axis, self._wall_stamps, time.monotonic)
        self.add_on_set_parameters_callback(self._locked(self._on_set_parameters))
        self.lifecycle = 'unconfigured'
        self._sensor_subs = []
        self._drains: list = []
        self._command = wire.CdrMessage(wire.float64_template(), 'data')
        self._state = wire.CdrMessage(wire.joint_state_template(
            STATE_NAMES, n_position=len(STATE_NAMES)), 'position')
        self._parser = wire.SensorParser(options.joint_name)
        self._corrupt = 0
        self._enable_sent: bool | None = None
        self._rate_mark = (time.monotonic(), 0)
        self._rate_hz = 0.0
        self._command_topic = self.resolve_topic_name('valve_command')
        self._multi = options.valve_message == 'float64_multi_array'
        self.steady_clock = Clock(clock_type=ClockType.STEADY_TIME)
        # The in-process loop writes the valve through its interface: no command topic that
        # a driver on the domain could act on.
        self.hardware = HardwareMode(self) if options.hardware else None
        self._command_pub = None if self.hardware else self.create_publisher(
            Float64MultiArray if self._multi else Float64, 'valve_command',
            command_qos(options),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self._state_pub = raw_publisher(self, JointState, 'controller_state', STATE_QOS)
        self._enable_pub = self.create_publisher(Bool, 'valve_enable', QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               DIAGNOSTICS_QOS)
        self._foreign_seen: list[str] = []    # foreign command publishers last logged
        if _TRANSPORT_SET:
            self.get_logger().info(f'DDS transport: UDP only, no shared memory '
                                   f'({_TRANSPORT_SET})')
        steady = self.steady_clock
        self.create_timer(options.diagnostics_period_s, self._publish_diagnostics,
                          clock=steady)
        self.create_timer(GRAPH_CHECK_S, self._locked(self._check_graph), clock=steady)
        self.create_service(Trigger, '~/reset_fault', self._locked(self._on_reset_fault))
        self.create_service(Trigger, '~/start_scenario', self._locked(self._on_start_scenario))
        self.create_service(Trigger, '~/loop_stats', self._locked(self._on_loop_stats))
        self.create_service(Trigger, '~/fault_history', self._locked(self._on_fault_history))
        self._publish_enable()
        if options.autostart:
            self.trigger_configure()
            self.trigger_activate()
        # The watchdog is a thread of its own, not an executor timer: its 0 V must not
        # depend on the executor, which can hold a timer back behind a burst of samples.
        # The in-process loop judges the sensor timeout and its own overruns every cycle.
        self._watchdog_stop = threading.Event()
        self._watchdog = threading.Thread(target=self._watchdog_loop,
                                          name='controller-watchdog', daemon=True)
        if self.hardware is None:
            self._watchdog.start()

    # What the in-process loop (nodes.hardware_mode) shares with the node.
    axis_lock = property(lambda self: self._lock, doc='The axis lock.')
    gc = property(lambda self: self._gc, doc='The garbage-collector guard.')
    realtime_options = property(lambda self: self._realtime, doc='The real-time settings.')

    @property
    def realtime_in_effect(self) -> dict | None:
        """The real-time settings that took effect (None: not applied yet)."""
        return self._realtime_in_effect

    @realtime_in_effect.setter
    def realtime_in_effect(self, done: dict) -> None:
        self._realtime_in_effect = done

    def publish_state(self, stamp_ns: int, state: bytes) -> None:
        """Publish one controller_state row (pre-serialised)."""
        self._state_pub.publish(self._state.pack_doubles(stamp_ns, state))

    def _locked(self, callback):
        """Return ``callback`` run under the axis lock (an executor callback)."""
        @functools.wraps(callback)
        def locked(*args, **kwargs):
            with self._lock:
                return callback(*args, **kwargs)
        return locked

    def _watchdog_loop(self) -> None:
        """Tick the watchdog at the deadlines of :func:`next_tick` until stopped."""
        next_at = time.monotonic()
        failed = False
        while True:
            next_at, delay = next_tick(next_at, time.monotonic())
            if self._watchdog_stop.wait(delay) or not self.context.ok():
                return
            try:
                with self._lock:
                    if self._watchdog_stop.is_set():
                        return
                    self._on_watchdog()
            except Exception as exc:  # noqa: BLE001 - the watchdog must keep running
                if not self.context.ok():
                    return
                if not failed:
                    failed = True
                    self.get_logger().error(f'watchdog: {type(exc).__name__}: {exc}')

    def _on_watchdog(self) -> None:
        tick = self.cycle.tick()
        if tick.stalled:
            self.get_logger().error(self.axis.supervisor.reason)
        if tick.send_zero:
            self._send(self.axis.valve_value)
            self._publish_enable()
        if tick.late:
            return
        if self.axis.enabled != self._enable_sent:
            self._publish_enable()
        self._gc.collect_due()          # between samples: under the lock the sample path holds

    def stop_watchdog(self) -> None:
        """End the watchdog thread (before the node goes away)."""
        self._watchdog_stop.set()
        if self._watchdog.is_alive() and threading.current_thread() is not self._watchdog:
            self._watchdog.join(timeout=2.0)

    def destroy_node(self) -> None:
        """Stop the watchdog thread, then destroy the node."""
        self.stop_watchdog()
        super().destroy_node()

    @property
    def options(self) -> ControllerNodeOptions:
        """Return the node options in use."""
        return self.axis.options

    @property
    def supervisor(self):
        """Return the axis's safety supervisor."""
        return self.axis.supervisor

    # -- lifecycle ---------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Load the scenario and subscribe to the sensors."""
        try:
            self.axis.scenario = load_named_scenario(self.options.scenario,
                                                     self.options.scenarios_file,
                                                     self.options.duration_s)
        except ConfigError as exc:
            self.get_logger().error(str(exc))
            return TransitionCallbackReturn.FAILURE
        # Compile (or load) the law's kernel now: a first step that takes 100 ms would trip
        # the sensor timeout.
        self.axis.controller.reset()
        self.axis.controller.step(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if self.hardware is not None:
            if not self.hardware.configure():
                return TransitionCallbackReturn.FAILURE
            self._subscribe_target()
        else:
            self._subscribe()
        if self._realtime_in_effect is None and self.hardware is None:
            # Once per process: one warning per setting. The in-process loop applies them
            # to its control thread when it starts.
            logger = self.get_logger()
            self._realtime_in_effect = apply_realtime(self._realtime, logger.warning,
                                                      logger.info)
        self._gc.configured()
        self.lifecycle = 'inactive'
        self._publish_command_zero()
        self.get_logger().info(f'configured: {self.axis.control.controller}, reference '
                               f'{self.options.reference_mode}, scenario '
                               f'{self.options.scenario}; '
                               + (f'hardware {self.options.hardware}' if self.hardware else
                                  f"sensors {', '.join(self.axis.topics_needed)}"))
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start a fresh run: initial estimates, faults cleared, reference on next sample."""
        if self.hardware is not None:
            if not self.hardware.activate():
                return TransitionCallbackReturn.FAILURE
        else:
            self.axis.activate()
        self.lifecycle = 'active'
        self._gc.activated()
        self._publish_enable()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Hold the valve at 0 V."""
        self.lifecycle = 'inactive'
        self._stop_and_publish()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the subscriptions (the hardware interface)."""
        if self.hardware is not None:
            self.hardware.cleanup()
        for sub in self._sensor_subs:
            self.destroy_subscription(sub)
        self._sensor_subs = []
        self._drains = []
        self._gc.cleaned_up()
        self.lifecycle = 'unconfigured'
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish 0 V before the node goes."""
        self.lifecycle = 'finalized'
        self._stop_and_publish()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish 0 V; the node returns to unconfigured."""
        self.lifecycle = 'unconfigured'
        self._stop_and_publish()
        return TransitionCallbackReturn.SUCCESS

    def _stop_and_publish(self) -> None:
        if self.hardware is not None:
            self.hardware.deactivate()      # outside the axis lock: the thread takes it
        self.axis.deactivate()
        self._publish_command_zero()
        self._publish_enable()
        self._gc.deactivated()

    # -- sensors -----------------------------------------------------------------------
    def _subscribe(self) -> None:
        """Subscribe once per resolved topic; each subscription feeds its channels."""
        opts = self.options
        topics: dict[str, list[int]] = {}
        for channel in self.axis.channels:
            if channel == VELOCITY and opts.velocity_source == 'angle_message':
                continue
            topic = self.resolve_topic_name(CHANNEL_TOPICS[channel])
            topics.setdefault(topic, []).append(channel)
        if opts.velocity_source == 'angle_message':
            topics[self.resolve_topic_name('angle')].append(VELOCITY)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=CONTROL_QOS.depth,
                         reliability=(ReliabilityPolicy.BEST_EFFORT
                                      if opts.sensor_qos == 'best_effort'
                                      else ReliabilityPolicy.RELIABLE),
                         durability=DurabilityPolicy.VOLATILE)
        for topic, channels in topics.items():
            is_pressure = channels[0] in (PRESSURE, PRESSURE_A, PRESSURE_B)
            handler = (self._pressure_handler(channels[0]) if is_pressure
                       else self._joint_handler(channels))

            def callback(data: bytes, handler=handler) -> None:
                with self._lock:
                    self._on_sensor(handler, data)
            events = SubscriptionEventCallbacks(
                incompatible_qos=lambda event, topic=topic: self.get_logger().warning(
                    f'{topic}: a publisher offers a QoS this subscription ({opts.sensor_qos}) '
                    f'cannot match (policy {event.last_policy_kind}); set sensor_qos to '
                    'match the driver'),
                use_default_callbacks=False)
            sub = self.create_subscription(
                FluidPressure if is_pressure else JointState, topic, callback, qos, raw=True,
                event_callbacks=events)
            self._sensor_subs.append(sub)
            # What take_backlog takes with, bound once: (the subscription's rcl handle, its
            # take call, the message type, the handler).
            handle = sub.handle
            self._drains.append((handle, handle.take_message, sub.msg_type, handler))
        self._subscribe_target()

    def _subscribe_target(self) -> None:
        self._sensor_subs.append(self.create_subscription(
            Float64, 'target_angle', self._locked(self._on_target), CONTROL_QOS))

    def _on_sensor(self, handler, data: bytes) -> None:
        """One sensor message: feed it; answer the newest sample of the backlog it completes.

        The executor hands over one message per callback, oldest first; after a stall of
        this process (or a burst) a queue of them waits. The callback whose message
        completes a sample takes whatever waits on every sensor subscription (its stamps
        are judged and the join completes samples), and the axis answers only the newest
        complete sample (:meth:`Axis.answer_newest`); the callbacks that the executor still
        has queued for the taken messages find nothing and return. A callback whose
        message completes no sample only feeds it: the executor hands the next waiting
        message over right after.
        """
        received_ns = time.perf_counter_ns()
        now = received_ns * 1e-9 if _ONE_CLOCK else time.monotonic()
        stalled = self.cycle.judge_hole(now)
        if stalled:
            self.get_logger().error(self.axis.supervisor.reason)
        handler(data, now)
        axis = self.axis
        if not axis.holds_sample:
            # A fault latched here (a hole in this process's cycle, a stamp far back on
            # arrival) with no sample to answer: 0 V now, not at the next answer.
            if stalled or (self._enable_sent and not axis.enabled):
                self._publish_command_zero()
                self._publish_enable()
            return
        take_backlog(self._drains)
        if not axis.answer_newest(time.monotonic(),
                                  time.time_ns() if self._wall_stamps else None):
            return
        computed_ns = time.perf_counter_ns()
        if axis.reference_started:
            # The scenario's table was built in this callback: the watchdog's next gap is
            # that start, not a stall of the process.
            axis.reference_started = False
            self.cycle.restart()
        # The last age check sits right before the publish call, the message packed before
        # it: a stall of this process between the two is what would let a command go out
        # late, so the window is kept to the call itself.
        message = self._command_message(axis.valve_value)
        if self._wall_stamps and not axis.confirm_fresh(time.time_ns()):
            message = self._command_message(axis.valve_value)   # stalled since: 0 V instead
        self._command_pub.publish(message)
        self._state_pub.publish(self._state.pack_doubles(axis.stamp_ns, axis.state.tobytes()))
        if axis.active:
            late = self._wall_stamps and time.time_ns() - axis.stamp_ns > axis.period_ns
            axis.count_answer(time.perf_counter_ns() - received_ns,
                              computed_ns - received_ns, late)
        if axis.enabled != self._enable_sent:
            self._publish_enable()

    def _joint_handler(self, channels: list[int]):
        """The handler of a JointState topic that carries ``channels`` (angle, velocity)."""
        parse = self._parser.joint_state
        feed = self.axis.feed_message
        angle, velocity = ANGLE in channels, VELOCITY in channels

        def on_joint_state(data: bytes, now: float) -> None:
            parsed = parse(data)      # (stamp, θ, θ̇, why the joint is missing)
            if parsed is None:        # also for an invalid stamp: corrupt bytes
                self._corrupt += 1
                return
            stamp, theta, omega, missing = parsed
            values = (((ANGLE, theta), (VELOCITY, omega)) if angle and velocity
                      else ((ANGLE, theta),) if angle else ((VELOCITY, omega),))
            feed(stamp, values, now, missing, defer=True)
        return on_joint_state

    def _pressure_handler(self, channel: int):
        parse = self._parser.fluid_pressure
        feed = self.axis.feed

        def on_pressure(data: bytes, now: float) -> None:
            parsed = parse(data)      # (stamp, fluid_pressure); None also for an invalid
            if parsed is None:        # stamp
                self._corrupt += 1
                return
            feed(channel, parsed[0], parsed[1], now, defer=True)
        return on_pressure

    def _on_target(self, msg: Float64) -> None:
        """Plan a point-to-point move from the current reference state to a new angle."""
        ok, message = self.axis.set_target(msg.data)
        # One call site per severity: rclpy raises when one line logs at two severities.
        if ok:
            self.get_logger().info(message)
        else:
            self.get_logger().warning(message)

    # -- outputs -----------------------------------------------------------------------
    def _command_message(self, value: float):
        """Return the valve command message for ``value`` (raw CDR, or Float64MultiArray)."""
        if not math.isfinite(value):   # never reached: the axis limits first
            value = self.axis.stop()
        if self._multi:
            return Float64MultiArray(data=[value])
        return self._command.pack(0, value)

    def _send(self, value: float) -> None:
        if self.hardware is not None:
            self.hardware.write_zero()      # while the control thread runs, it writes
            return
        self._command_pub.publish(self._command_message(value))

    def _publish_command_zero(self) -> None:
        self._send(self.axis.stop())

    def _publish_enable(self) -> None:
        self._enable_sent = self.axis.enabled
        self._enable_pub.publish(Bool(data=self._enable_sent))

    def publish_zero(self) -> None:
        """Publish 0 V and wait briefly until the subscribers have it (shutdown path)."""
        self.stop_watchdog()
        if self.hardware is not None:
            self.hardware.deactivate()
        with self._lock:
            self.axis.deactivate()
            self._publish_command_zero()
            self._publish_enable()
        if self._command_pub is None:
            return
        try:
            self._command_pub.wait_for_all_acked(Duration(seconds=0.5))
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass

    def _check_graph(self) -> None:
        """Latch foreign_commander while another publisher is on the command topic."""
        if self.hardware is not None:       # no command topic: the interface writes
            if self.axis.enabled != self._enable_sent:
                self._publish_enable()
            return
        others = other_publishers(self, self._command_topic)
        had = self.axis.supervisor.faulted
        self.axis.foreign_commanders(others)
        if self.axis.supervisor.faulted and not had:
            self._publish_command_zero()
        if others and others != self._foreign_seen:
            # Said again when discovery names a node it first reported without a name.
            self.get_logger().error(
                f"another publisher on the valve command topic: {', '.join(others)}")
        self._foreign_seen = others
        if self.axis.enabled != self._enable_sent:
            self._publish_enable()

    def _publish_diagnostics(self) -> None:
        """Publish /diagnostics: the axis lock is held only while its values are copied
        (building and publishing the message outside it take a few hundred µs that the
        sample path, or the in-process loop's next cycle, must not wait for)."""
        with self._lock:
            level, message = self.axis.status(self.lifecycle)
            axis_values = self.axis.values()
            samples = self.axis.samples
        now = time.monotonic()
        mark_t, mark_n = self._rate_mark
        if now > mark_t:
            self._rate_hz = (samples - mark_n) / (now - mark_t)
        self._rate_mark = (now, samples)
        values = {'lifecycle': self.lifecycle, 'scenario': self.options.scenario,
                  'reference_mode': self.options.reference_mode, **axis_values,
                  'corrupt_messages': self._corrupt, 'watchdog_stalls': self.cycle.stalls,
                  'sample_rate_hz': self._rate_hz,
                  'gc_collections': self._gc.collections,
                  'gc_longest_us': self._gc.longest_ns / 1e3,
                  # What this node's writers matched: a subscriber that sees the publisher
                  # may not be matched by it yet (DDS discovery runs both ways), and a
                  # volatile topic's samples before the match never reach it.
                  'controller_state_subscribers': self._state_pub.get_subscription_count()}
        if self.hardware is not None:
            values.update(self.hardware.values())
        else:
            values['valve_command_subscribers'] = self._command_pub.get_subscription_count()
        if self._realtime_in_effect is not None:
            values.update({f'rt_{k}': str(v) for k, v in self._realtime_in_effect.items()})
        self._diag_pub.publish(diagnostics(self.get_clock().now().to_msg(),
                                           f'{self.get_name()}: axis controller', level,
                                           message, values))

    # -- services and parameters -------------------------------------------------------
    def _on_reset_fault(self, request: Trigger.Request,
                        response: Trigger.Response) -> Trigger.Response:
        """Clear latched faults once their cause is gone; the reference holds the angle."""
        response.success, response.message = self.axis.reset_fault(time.monotonic())
        self.get_logger().info(f'reset_fault: {response.message}')
        if self.axis.enabled != self._enable_sent:
            self._publish_enable()
        return response

    def _on_start_scenario(self, request: Trigger.Request,
                           response: Trigger.Response) -> Trigger.Response:
        """Start the configured scenario from the measured state at the next sample."""
        response.success, response.message = self.axis.start_scenario()
        self.get_logger().info(f'start_scenario {self.options.scenario}: {response.message}')
        return response

    def _on_loop_stats(self, request: Trigger.Request,
                       response: Trigger.Response) -> Trigger.Response:
        """Answer with :meth:`LoopStats.summary` as JSON (since the last activation)."""
        response.success = True
        response.message = json.dumps(self.hardware.loop_stats() if self.hardware is not None
                                      else self.axis.stats.summary(self._wall_stamps))
        return response

    def _on_fault_history(self, request: Trigger.Request,
                          response: Trigger.Response) -> Trigger.Response:
        """Answer with the last faults as JSON (``FaultHistory.to_json``), oldest first."""
        response.success = True
        response.message = self.axis.history.to_json()
        return response

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """Validate a parameter change as a whole; keep the running values on rejection."""
        control = changes_of(parameters, 'control.')
        safety = changes_of(parameters, 'safety.')
        options = {p.name: p.value for p in parameters if '.' not in p.name}
        axis = self.axis
        try:
            new_control = (dataclass_from_node(self, ControllerParams, 'control.', control)
                           if control else axis.control)
            new_safety = (dataclass_from_node(self, SafetyParams, 'safety.', safety)
                          if safety else axis.supervisor.params)
            new_options = (dataclass_from_node(self, ControllerNodeOptions, '', options)
                           if options else axis.options)
            axis.set_params(new_control, new_safety, new_options)
        except (ConfigError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)


def take_backlog(drains: list) -> None:
    """Take what waits on every sensor subscription and hand each message to its handler.

    ``drains``: per subscription (its rcl handle, the handle's ``take_message``, the message
    type, ``handler(data, now)``). Round robin, one message per subscription and round,
    until every queue is empty (at most :data:`DRAIN_MAX` rounds): the topics of one sample
    (equal stamps) come in together, as they arrived, and the join table stays small.
    Draining one topic whole before the next would overflow the join table with a long
    backlog and make the next complete sample look like a stamp jump.
    """
    waiting = drains
    for _ in range(DRAIN_MAX):
        if not waiting:
            break
        more = []
        for drain in waiting:
            handle, take_message, msg_type, handle_message = drain
            with handle:
                taken = take_message(msg_type, True)
            if taken is not None:
                handle_message(taken[0], time.monotonic())
                more.append(drain)
        waiting = more


def command_qos(options: ControllerNodeOptions) -> QoSProfile:
    """Return the command publisher's QoS: reliable, with the offered deadline and liveliness.

    A driver that requests a deadline (or a liveliness lease) no shorter than these gets a
    "requested deadline missed" (or "liveliness changed") event when the controller stops
    commanding or dies, and should then close its valve (docs/nodes.md, "For driver writers").
    """
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=CONTROL_QOS.depth,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    if options.command_deadline_s > 0.0:
        qos.deadline = Duration(seconds=options.command_deadline_s)
    if options.command_liveliness_s > 0.0:
        qos.liveliness = LivelinessPolicy.AUTOMATIC
        qos.liveliness_lease_duration = Duration(seconds=options.command_liveliness_s)
    return qos


def publish_zero_on_exit(node: ControllerNode) -> None:
    """Exit hook of :func:`hydraulic_arc.nodes.common.run_nodes`: send 0 V, wait for acks."""
    node.publish_zero()


#: What :func:`main` set for the DDS transport (logged once by the node).
_TRANSPORT_SET = ''


def main(args: list[str] | None = None) -> int:
    """Run controller_node until Ctrl-C or SIGTERM; 0 V is the last command it sends.

    Its DDS participant stays off shared memory (:func:`keep_off_shared_memory`): a stopped
    driver or recorder must not hold up the watchdog's 0 V.
    """
    global _TRANSPORT_SET
    _TRANSPORT_SET = keep_off_shared_memory()
    return run(ControllerNode, args, publish_zero_on_exit)


if __name__ == '__main__':
    raise SystemExit(main())
