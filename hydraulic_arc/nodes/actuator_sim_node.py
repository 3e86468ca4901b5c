"""actuator_sim_node: the simulated hydraulic axis (plant and sensors) on ROS 2 topics.

Wraps :class:`hydraulic_arc.core.simulation.ActuatorSim`, which reproduces
:func:`hydraulic_arc.core.simulation.simulate` exactly when stepped with the same commands.

Modes (parameter ``mode``):

- ``lockstep``: the node owns the clock. It publishes /clock and the three sensor topics of
  sample k (one header stamp, k·T_s), then waits; the next ``valve_command`` is the command
  of sample k, the plant advances one sample and sample k + 1 goes out. No timers pace the
  loop, so it runs as fast as the two processes can exchange messages, and the run equals
  ``simulate``. An unanswered sample is re-sent after ``resend_period_s``.
- ``realtime``: a steady-clock timer at the sample period; the plant is integrated up to the
  wall-clock time with the last command held (whole samples, at most
  ``max_catch_up_steps`` per tick), then the sensors are published. A command older than
  ``command_timeout_s`` is replaced by 0 V.

The sensors and /clock are published as pre-serialised CDR (:class:`~hydraulic_arc.nodes.
common.CdrMessage`: the bytes a normal publisher would send) and the command is read from
the raw bytes: the conversions of Python messages were most of the node's time per step.

Standing in for a rig driver, every option off by default:

- ``joint_states``: one ``sensor_msgs/JointState`` on ``joint_states`` with position and
  velocity (joint ``joint_name``, e.g. ``vane``) instead of ``angle`` and ``velocity``;
- ``pressures``: ``load`` (``load_pressure``, P_L), ``chambers`` (``pressure_a``,
  ``pressure_b``) or ``both``. The plant model (3)-(4) has one state, P_L = P_A − P_B; the
  chamber pressures follow from the flow balance of a critically centred, matched
  four-way valve on a symmetric actuator with return at 0 Pa, where the two chambers
  move symmetrically about P_s/2: P_A = (P_s + P_L)/2, P_B = (P_s − P_L)/2 (so
  P_A − P_B = P_L and P_A + P_B = P_s; both lie in [0, P_s] since |P_L| < P_s);
- ``stamps``: ``sample`` (start + k·T_s, exact) or ``wall`` (the system clock when the
  sample is published, with its jitter, as a driver stamps); ``pressure_stamp_skew_s`` adds
  an offset to the pressure stamps (a driver whose pressure card has its own clock);
- ``sensor_qos``: ``reliable`` or ``best_effort`` (SensorDataQoS-like, as most drivers);
- ``publish_period_s``: publish (and, in lock-step, take one command) every this long,
  while the plant is integrated at ``sample_period_s`` with the command held: e.g. a 1 kHz
  driver over a plant stepped at 0.2 ms. 0: every plant step (the default).

Stepping starts on the ``~/start`` service (std_srvs/Trigger), or by itself with
``autostart``; either only once a ``valve_command`` publisher and a subscriber of each
sensor topic are matched (the service answers success=false until then).
"""

from __future__ import annotations

import dataclasses
import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import FluidPressure, JointState
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from hydraulic_arc.bags import recording
from hydraulic_arc.bags.wire import CdrMessage, JointStateWire, parse_float64
from hydraulic_arc.nodes.common import (BEST_EFFORT_QOS, CLOCK_QOS, CONTROL_QOS, STATE_QOS,
                                        DIAGNOSTICS_QOS, changes_of, dataclass_from_node,
                                        declare_dataclass, diagnostics, load_named_scenario,
                                        period_ns, raw_publisher, raw_subscription, run)
from hydraulic_arc.core.params import ConfigError, Params, PlantParams, SensorParams, spec
from hydraulic_arc.core.safety import OK, WARN
from hydraulic_arc.core.simulation import DEFAULT_SUBSTEPS, ActuatorSim, chamber_pressures


@dataclasses.dataclass(frozen=True)
class ActuatorSimOptions(Params):
    """Top-level parameters of actuator_sim_node (besides ``plant.*`` and ``sensor.*``)."""

    mode: str = spec('lockstep', '', 'lockstep: owns /clock, one sample per command; '
                     'realtime: wall-clock timer, last command held.',
                     choices=('lockstep', 'realtime'), read_only=True)
    scenario: str = spec('sine', '', 'Scenario of scenarios.yaml: its disturbance T_ed(t) '
                         'acts on the plant.', read_only=True)
    scenarios_file: str = spec('', '', 'The scenarios.yaml to read; empty: the package one.',
                               read_only=True)
    duration_s: float = spec(0.0, 's', 'Run length, 0: the scenario duration.', 0.0, 1e5,
                             read_only=True)
    stop_at_end: bool = spec(True, '', 'Stop stepping after duration_s (else run on).',
                             read_only=True)
    sample_period_s: float = spec(0.0002, 's', 'Sample period T_s (the controller\'s).',
                                  1e-6, 1.0, read_only=True)
    substeps: int = spec(DEFAULT_SUBSTEPS, '', 'RK4 substeps per sample.', 1, 1000,
                         read_only=True)
    autostart: bool = spec(True, '', 'Start stepping once a valve_command publisher is '
                           'matched; false: wait for ~/start.', read_only=True)
    command_limit_v: float = spec(10.0, 'V', 'The valve input saturates at ± this.',
                                  0.0, 100.0)
    command_timeout_s: float = spec(0.05, 's', 'realtime: a command older than this is '
                                    'replaced by 0 V.', 1e-4, 60.0)
    resend_period_s: float = spec(0.5, 's', 'lockstep: re-send an unanswered sample after '
                                  'this long (wall clock).', 1e-3, 60.0)
    max_catch_up_steps: int = spec(250, '', 'realtime: most samples integrated per timer '
                                   'tick; beyond it the plant falls behind the wall clock.',
                                   1, 100000)
    diagnostics_period_s: float = spec(0.25, 's', 'Period of the /diagnostics status.',
                                       0.01, 10.0, read_only=True)
    joint_states: bool = spec(False, '', 'Publish one JointState joint_states with position '
                              'and velocity instead of angle and velocity.', read_only=True)
    joint_name: str = spec(recording.JOINT_NAME, '', 'Joint name in the JointState name[].',
                           read_only=True)
    pressures: str = spec('load', '', 'load: load_pressure (P_L); chambers: pressure_a and '
                          'pressure_b, P_A,B = (P_s ± P_L)/2; both.',
                          choices=('load', 'chambers', 'both'), read_only=True)
    stamps: str = spec('sample', '', 'sample: start + k·T_s; wall: the system clock at '
                       'publication (with its jitter).', choices=('sample', 'wall'),
                       read_only=True)
    pressure_stamp_skew_s: float = spec(0.0, 's', 'Offset added to the pressure stamps.',
                                        -1.0, 1.0, read_only=True)
    sensor_qos: str = spec('reliable', '', 'Sensor publishers: reliable or best_effort.',
                           choices=('reliable', 'best_effort'), read_only=True)
    publish_period_s: float = spec(0.0, 's', 'Publish a sample every this long (a whole '
                                   'multiple of sample_period_s); 0: every plant step.',
                                   0.0, 1.0, read_only=True)

    def validate(self) -> None:
        if self.publish_period_s > 0.0:
            ratio = self.publish_period_s / self.sample_period_s
            if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
                raise ConfigError(f"key 'publish_period_s' ({self.publish_period_s:g}) must "
                                  f"be a whole multiple of 'sample_period_s' "
                                  f'({self.sample_period_s:g})')

    @property
    def steps_per_sample(self) -> int:
        """Return the plant steps between two published samples."""
        if self.publish_period_s <= 0.0:
            return 1
        return int(round(self.publish_period_s / self.sample_period_s))


class ActuatorSimNode(Node):
    """Publish the simulated sensors, apply the valve command to the plant."""

    def __init__(self, **kwargs) -> None:
        super().__init__('actuator_sim_node', **kwargs)
        declare_dataclass(self, PlantParams, 'plant.')
        declare_dataclass(self, SensorParams, 'sensor.')
        declare_dataclass(self, ActuatorSimOptions)
        self.options = dataclass_from_node(self, ActuatorSimOptions)
        opts = self.options
        scenario = load_named_scenario(opts.scenario, opts.scenarios_file, opts.duration_s)
        self.sim = ActuatorSim(dataclass_from_node(self, PlantParams, 'plant.'), scenario,
                               dataclass_from_node(self, SensorParams, 'sensor.'),
                               opts.sample_period_s, opts.substeps)
        warm_up = ActuatorSim(self.sim.plant, scenario, self.sim.sensor, opts.sample_period_s,
                              opts.substeps)
        warm_up.measure()
        warm_up.advance(0.0)    # compile (or load) the kernels before the first sample
        self.steps_total = int(round(scenario.duration_s / opts.sample_period_s))
        self.lockstep = opts.mode == 'lockstep'
        self._steps = opts.steps_per_sample
        self._skew_ns = period_ns(opts.pressure_stamp_skew_s)
        self.state = 'waiting'
        self._period_ns = period_ns(opts.sample_period_s)
        self._start_ns = 0
        self._awaiting = False
        self._sent_at = 0.0
        self._wall_start = 0.0
        self._wall_end = 0.0
        self._held_v = 0.0
        self._held_at = -math.inf
        self._stale = False
        self._behind = False
        self._resends = 0
        #: Samples published (one per sample: a JointState or angle + velocity, and the
        #: pressures), on /diagnostics as ``published``: what a recorder must have recorded.
        self._published = 0
        joint = opts.joint_name
        # Reliable sensors keep STATE_QOS's deep history (10,000 samples, 2 s at 5 kHz): a
        # subscriber the machine starved for a while (the recorder, when the lock-step loop
        # runs flat out beside other work) gets what it missed repaired from it. The 100 of
        # CONTROL_QOS is too shallow for that: a starved recorder loses messages for good.
        qos = STATE_QOS if opts.sensor_qos == 'reliable' else BEST_EFFORT_QOS
        self._angle = CdrMessage(recording.joint_state_template([joint], n_position=1),
                                 'position')
        self._velocity = CdrMessage(recording.joint_state_template([joint], n_velocity=1),
                                    'velocity')
        self._joint = JointStateWire(joint)
        self._pressure = CdrMessage(recording.fluid_pressure_template(), 'fluid_pressure')
        self._clock_msg = CdrMessage(recording.clock_template())
        self._angle_pub = self._velocity_pub = self._joint_pub = None
        self._pressure_pub = self._pressure_a_pub = self._pressure_b_pub = None
        if opts.joint_states:
            self._joint_pub = raw_publisher(self, JointState, 'joint_states', qos)
        else:
            self._angle_pub = raw_publisher(self, JointState, 'angle', qos)
            self._velocity_pub = raw_publisher(self, JointState, 'velocity', qos)
        if opts.pressures in ('load', 'both'):
            self._pressure_pub = raw_publisher(self, FluidPressure, 'load_pressure', qos)
        if opts.pressures in ('chambers', 'both'):
            self._pressure_a_pub = raw_publisher(self, FluidPressure, 'pressure_a', qos)
            self._pressure_b_pub = raw_publisher(self, FluidPressure, 'pressure_b', qos)
        self._sensor_pubs = [p for p in (self._joint_pub, self._angle_pub, self._velocity_pub,
                                         self._pressure_pub, self._pressure_a_pub,
                                         self._pressure_b_pub) if p is not None]
        self._clock_pub = (raw_publisher(self, ClockMsg, '/clock', CLOCK_QOS)
                           if self.lockstep else None)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               DIAGNOSTICS_QOS)
        self._valve_sub = raw_subscription(self, Float64, 'valve_command', self._on_command,
                                           CONTROL_QOS)
        self.create_service(Trigger, '~/start', self._on_start)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.05, self._on_watchdog, clock=steady)
        self.create_timer(opts.diagnostics_period_s, self._publish_diagnostics, clock=steady)
        self._tick = (None if self.lockstep else
                      self.create_timer(opts.sample_period_s * self._steps, self._on_tick,
                                        clock=steady, autostart=False))
        # rclpy's parameter callbacks as designed: the on-set one validates (and can reject),
        # the post-set one applies what was accepted.
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        if self.lockstep:
            self._publish_clock(0)

    # -- parameters --------------------------------------------------------------------
    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Accept a change only if the options and plant it leads to are valid together.

        ``sensor.*`` is read when the node starts (it seeds the noise): a change is refused
        with the reason rather than accepted and silently ignored.
        """
        try:
            if changes_of(parameters, 'sensor.'):
                raise ConfigError('sensor.* is read at start-up: restart the node to change it')
            dataclass_from_node(self, ActuatorSimOptions, '', changes_of(parameters, ''))
            dataclass_from_node(self, PlantParams, 'plant.', changes_of(parameters, 'plant.'))
        except ConfigError as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        """Apply accepted changes: the options at once, the plant from the next sample."""
        self.options = dataclass_from_node(self, ActuatorSimOptions)
        if changes_of(parameters, 'plant.'):
            self.sim.set_plant(dataclass_from_node(self, PlantParams, 'plant.'))

    # -- stepping ----------------------------------------------------------------------
    def matched(self) -> bool:
        """Return True when the sensors have a subscriber and the command a publisher.

        Reliable QoS loses nothing once matched, so a lock-step run never has to guess
        whether a sample or its command went missing.
        """
        return (self._valve_sub.get_publisher_count() > 0
                and all(p.get_subscription_count() > 0 for p in self._sensor_pubs))

    def start(self) -> tuple[bool, str]:
        """Start stepping; return (started, why not)."""
        if self.state != 'waiting':
            return False, f'already {self.state}'
        if not self.matched():
            return False, 'not yet matched: no valve_command publisher or sensor subscriber'
        self.state = 'running'
        self._wall_start = time.monotonic()
        if self.lockstep:
            self._start_ns = 0
            self._publish_sample()
        else:
            # Real time: the first tick publishes the first sample, as a driver's first
            # cycle does. Publishing one here, before the ticks run, would leave a lone sample
            # and then a gap as long as the executor takes to come back to the timer
            # (a hundred milliseconds or more), a sample that is stale when the stream starts.
            self._start_ns = self.get_clock().now().nanoseconds
            self._tick.reset()
        self.get_logger().info(f'started ({self.options.mode}, {self.steps_total} steps)')
        return True, 'started'

    def _finish(self) -> None:
        self.state = 'finished'
        self._wall_end = time.monotonic()
        if self._tick is not None:
            self._tick.cancel()
        rate, rtf = self.loop_speed()
        self.get_logger().info(f'finished: {self.sim.k} steps, {rate:.0f} steps/s, '
                               f'real-time factor {rtf:.3g}')

    def loop_speed(self) -> tuple[float, float]:
        """Return (steps per wall second, real-time factor) since the start."""
        if self.state == 'waiting':
            return 0.0, 0.0
        end = self._wall_end if self.state == 'finished' else time.monotonic()
        wall = max(end - self._wall_start, 1e-9)
        return self.sim.k / wall, self.sim.t / wall

    def _limit(self, command_v: float) -> float:
        if not math.isfinite(command_v):
            return 0.0
        limit = self.options.command_limit_v
        return min(max(command_v, -limit), limit)

    def _on_command(self, data: bytes) -> None:
        command = parse_float64(data)
        if command is None:
            return
        command = self._limit(command)
        self._held_v = command
        if not self.lockstep:
            self._held_at = time.monotonic()
            return
        if self.state != 'running' or not self._awaiting:
            return
        self._awaiting = False
        for _ in range(self._steps):     # the command held over the plant steps of a sample
            self.sim.advance(command)
            if self.options.stop_at_end and self.sim.k >= self.steps_total:
                self._finish()
                return
        self._publish_sample()

    def _on_tick(self) -> None:
        if self.state != 'running':
            return
        now = time.monotonic()
        # Whole published samples only: a driver samples the axis at its own rate.
        due = int((now - self._wall_start) / (self.options.sample_period_s * self._steps))
        n = due * self._steps - self.sim.k
        if n <= 0:
            return
        self._behind = n > self.options.max_catch_up_steps
        n = min(n, self.options.max_catch_up_steps)
        self._stale = now - self._held_at > self.options.command_timeout_s
        command = 0.0 if self._stale else self._held_v
        for _ in range(n):
            self.sim.advance(command)
            if self.options.stop_at_end and self.sim.k >= self.steps_total:
                self._finish()
                return
        self._publish_sample()

    def _publish_clock(self, ns: int) -> None:
        self._clock_pub.publish(self._clock_msg.pack(ns))

    def _publish_sample(self) -> None:
        """Publish the sensors of the current sample (and /clock in lock-step)."""
        ns = self._start_ns + self.sim.k * self._period_ns
        theta, omega, p_l = self.sim.measure()
        if self.lockstep:
            self._publish_clock(ns)
        if self.options.stamps == 'wall':
            ns = time.time_ns()
        self._awaiting = True
        self._sent_at = time.monotonic()
        self._published += 1
        if self._joint_pub is not None:
            self._joint_pub.publish(self._joint.pack(ns, theta, omega))
        else:
            self._angle_pub.publish(self._angle.pack(ns, theta))
            self._velocity_pub.publish(self._velocity.pack(ns, omega))
        p_ns = ns + self._skew_ns
        if self._pressure_pub is not None:
            self._pressure_pub.publish(self._pressure.pack(p_ns, p_l))
        if self._pressure_a_pub is not None:
            p_a, p_b = chamber_pressures(p_l, self.sim.plant.supply_pressure_pa)
            self._pressure_a_pub.publish(self._pressure.pack(p_ns, p_a))
            self._pressure_b_pub.publish(self._pressure.pack(p_ns, p_b))

    # -- supervision -------------------------------------------------------------------
    def _on_start(self, request: Trigger.Request, response: Trigger.Response):
        response.success, response.message = self.start()
        return response

    def _on_watchdog(self) -> None:
        if self.state == 'waiting' and self.options.autostart:
            self.start()
        elif (self.state == 'running' and self.lockstep and self._awaiting
              and time.monotonic() - self._sent_at > self.options.resend_period_s):
            self._resends += 1
            self._publish_sample()

    def _publish_diagnostics(self) -> None:
        rate, rtf = self.loop_speed()
        level, message = OK, self.state
        if self.state == 'waiting':
            level, message = WARN, 'waiting for start (valve_command publisher or ~/start)'
        elif self.state == 'running' and not self.lockstep and self._stale:
            level, message = WARN, 'valve command timed out: plant driven with 0 V'
        elif self.state == 'running' and self._behind:
            level, message = WARN, 'real-time loop behind: plant time lags the wall clock'
        values = {'mode': self.options.mode, 'state': self.state, 'step': self.sim.k,
                  'sim_time_s': self.sim.t, 'steps_total': self.steps_total,
                  'steps_per_s': rate, 'real_time_factor': rtf, 'resends': self._resends,
                  'published': self._published, 'command_v': self._held_v}
        self._diag_pub.publish(diagnostics(self.get_clock().now().to_msg(),
                                           f'{self.get_name()}: simulated axis', level,
                                           message, values))


def main(args: list[str] | None = None) -> int:
    """Run actuator_sim_node until Ctrl-C or SIGTERM."""
    return run(ActuatorSimNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
