"""The axis core: what controller_node does per sample, without ROS.

One :class:`Axis` is one hydraulic rotary axis under control. The node (and ``replay``, and
the tests) feed it sensor values with their stamps and a steady-clock time; per complete
sample it answers with one command and one ``controller_state`` row:

1. **input assembly** (:meth:`Axis.feed`): the channels the configuration needs (angle;
   velocity unless it comes with the angle or is estimated; the load pressure, or the two
   chamber pressures P_A, P_B with P_L = P_A − P_B) are joined into a sample: by equal
   stamps (``max_stamp_skew_s`` = 0), or the newest of each once their stamps lie within
   the skew;
2. **stamp plausibility**: a sample's stamp must advance, and by no more than
   max(steady time elapsed, T_s) + ``safety.stamp_window_s`` beyond the last stamp;
   a stamp further ahead or more than the window back (a driver clock step, a bad stamp,
   ``nanosec`` ≥ 1e9) latches ``STAMP_IMPLAUSIBLE`` and is not taken as the last stamp, so
   one bad stamp cannot block the stream; a reset re-synchronises to the stream. A stamp
   back by less than the window is an out-of-order message: dropped and counted, and
   ``safety.max_stamps_behind`` of them in a row latch ``STAMP_IMPLAUSIBLE``. The
   spacing of the stamps (median of 64 differences) is checked against T_s
   (``SAMPLE_PERIOD_MISMATCH``, which also catches stamps that do not advance);
   **freshest sample only**: the node feeds a backlog with ``defer=True`` and answers only
   the newest complete sample (:meth:`Axis.answer_newest`); the superseded ones pass the
   stamp checks (the period is measured on every stamp the driver sent) and are counted as
   skipped; skipping for longer than ``safety.max_overrun_s`` latches ``OVERRUN``, and a
   sample older than ``safety.max_sample_age_s`` when answered (wall stamps) latches
   ``SAMPLE_STALE``: 0 V, never a command computed from it;
3. **the reference schedule**: on activation and after a fault reset the reference holds the
   measured angle (ẏ_d = ÿ_d = 0); it moves only on :meth:`Axis.set_target` (a jerk-limited
   move with the node's limits) or :meth:`Axis.start_scenario`. With
   ``reference_mode = scenario`` activation starts the scenario from the measured state, (23),
   as the simulator runs do;
   the open-loop scenario ``excite_valve`` (reference ``valve_prbs``) starts the same way but
   sends :class:`hydraulic_arc.core.excitation.ValveExcitation`'s guarded PRBS instead of the
   law's command (4.–6. act on it unchanged; the following-error check watches the excursion
   beyond the excitation window instead of e); after ``duration_s`` the law holds the
   measured angle;
4. **the control law** (:class:`hydraulic_arc.core.controllers.Controller`) and **the safety
   supervisor** (:class:`hydraulic_arc.core.safety.SafetySupervisor`); the command limit
   ramps from 0 over ``safety.command_ramp_s`` after activation and after a reset;
5. **the valve adapter**: slew limit, sign, scale and offset of the value sent
   (:class:`ValveAdapter`); the safety limits hold for it;
6. **loop statistics** (:class:`LoopStats`) and the **status** for /diagnostics.

Times: ``now_s`` is a steady (monotonic) clock in seconds; the *axis time* is
max(stamp time, steady time) since the stream was synchronised, which the following-error
window and the command ramp use: a stalled stamp clock cannot stop them (12.3), nor can a
lock-step simulation running faster than real time.
"""

from __future__ import annotations

import array
import dataclasses
import math
import statistics

import numpy as np

from hydraulic_arc.bags.wire import fluid_pressure_layout, joint_state_layout
from hydraulic_arc.core import nominal
from hydraulic_arc.core._jit import JIT
from hydraulic_arc.core.controllers import I_E, I_U, I_YD, I_YD1, I_YD2, INTERNALS, Controller
from hydraulic_arc.core.excitation import ValveExcitation
from hydraulic_arc.core.params import ControllerParams, Params, ScenarioParams, spec
from hydraulic_arc.core.safety import OK, WARN, Fault, SafetyParams, SafetySupervisor, fault_names
from hydraulic_arc.core.simulation import ReferenceTable
from hydraulic_arc.core.trajectories import PointToPoint, Trajectory, sample_times, \
    scenario_trajectory

#: Names of controller_state: the internals, then the fault bits (hydraulic_arc.core.safety.Fault).
STATE_NAMES = list(INTERNALS) + ['fault']
I_FAULT = len(INTERNALS)

#: Input channels of :meth:`Axis.feed`.
ANGLE, VELOCITY, PRESSURE, PRESSURE_A, PRESSURE_B = range(5)
CHANNEL_TOPICS = ('angle', 'velocity', 'load_pressure', 'pressure_a', 'pressure_b')

_PENDING_MAX = 64
_PERIOD_BLOCK = 64
#: The compiled path's message kinds: a JointState of the angle (and the velocity), one of
#: the velocity topic, a FluidPressure; each one's layout size index and feed kernel.
_JOINT, _VELOCITY_TOPIC, _PRESSURE = 0, 1, 2
_LAYOUT_SIZE = (nominal.J_SIZE, nominal.V_SIZE, nominal.P_SIZE)
_FEED_KERNELS = (nominal.feed_joint_state, nominal.feed_velocity, nominal.feed_fluid_pressure)
#: Samples of a point-to-point scenario's reference evaluated at a time (ReferenceTable):
#: about 0.1 ms on the sample that evaluates one, where the whole 4 s table took 34–68 ms at
#: 5 kHz in the start sample's callback (docs/per-sample-path.md, "The p2p start").
REFERENCE_CHUNK = 64


@dataclasses.dataclass(frozen=True)
class ControllerNodeOptions(Params):
    """Top-level parameters of controller_node (besides ``control.*`` and ``safety.*``)."""

    scenario: str = spec('sine', '', 'Scenario of scenarios.yaml run by start_scenario (and '
                         'on activation with reference_mode scenario).', read_only=True)
    scenarios_file: str = spec('', '', 'The scenarios.yaml to read; empty: the package one.',
                               read_only=True)
    duration_s: float = spec(
        0.0, 's', 'Length of the precomputed reference table, 0: the scenario duration; '
        'past it the trajectory is evaluated sample by sample.', 0.0, 1e5, read_only=True)
    reference_mode: str = spec(
        'hold', '', 'hold: on activation the reference holds the measured angle until a '
        'target_angle or start_scenario; scenario: activation starts the scenario.',
        choices=('hold', 'scenario'))
    target_max_velocity_rad_s: float = spec(0.5, 'rad/s', 'target_angle move: |ẏ_d| limit.',
                                            1e-6, 100.0)
    target_max_acceleration_rad_s2: float = spec(
        5.0, 'rad/s²', 'target_angle move: |ÿ_d| limit.', 1e-6, 1e4)
    target_max_jerk_rad_s3: float = spec(100.0, 'rad/s³', 'target_angle move: jerk limit.',
                                         1e-6, 1e7)
    max_stamp_skew_s: float = spec(
        0.0, 's', '0: a sample is the sensor messages with one stamp; > 0: the newest '
        'message of each topic once their stamps lie within this skew.', 0.0, 1.0)
    joint_name: str = spec('', '', 'Joint read from the JointState messages; empty: the '
                           'first entry. A message without it latches joint_missing.',
                           read_only=True)
    velocity_source: str = spec(
        'topic', '', 'topic: velocity[0] of the velocity topic; angle_message: the velocity '
        'of the angle JointState; estimate: filtered difference of the angle.',
        choices=('topic', 'angle_message', 'estimate'), read_only=True)
    velocity_filter: str = spec(
        'tracking', '', 'velocity_source estimate: tracking (a second-order tracking loop '
        'on the angle, as drives use on encoders) or lowpass (backward difference through '
        'a first-order low-pass).', choices=('tracking', 'lowpass'), read_only=True)
    velocity_filter_hz: float = spec(
        100.0, 'Hz', 'Bandwidth of the velocity estimate (tracking: natural frequency, '
        'damping 1; lowpass: cut-off).', 0.1, 1e5, read_only=True)
    pressure_source: str = spec(
        'load', '', 'load: load_pressure topic; chambers: pressure_a − pressure_b.',
        choices=('load', 'chambers'), read_only=True)
    sensor_qos: str = spec('reliable', '', 'Reliability of the sensor subscriptions.',
                           choices=('reliable', 'best_effort'), read_only=True)
    valve_offset: float = spec(0.0, '', 'Added to the value sent (null bias, in the output '
                               'unit); sent on every stop.', -1e3, 1e3)
    valve_scale: float = spec(1.0, '', 'Output units per volt of command (1: volts; e.g. '
                              '1.0 mA/V for a ±10 mA valve).', 1e-6, 1e3)
    valve_invert: bool = spec(False, '', 'Send −u: a valve wired the other way round.')
    valve_slew_v_per_s: float = spec(0.0, 'V/s', 'Slew limit of the command; 0: none (a '
                                     'stop is never slewed).', 0.0, 1e9)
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
    nominal_path: str = spec(
        'compiled', '', 'compiled: a sample on which every check passes is answered by one '
        'compiled path from the bytes (velocity_source angle_message or topic: the angle and '
        'the velocity in one JointState, as rig.launch.py remaps them, or on a JointState '
        'topic each; pressure_source load; max_stamp_skew_s 0; every other sample by the '
        'Python path, with the same result); python: every sample by the Python path.',
        choices=('compiled', 'python'), read_only=True)


class LoopStats:
    """Latency of the answers and the share of late samples, for ``~/loop_stats``.

    The latency of a sample runs from the receipt of the message that completes it (the
    start of its callback) to the return of the command's publish, ``perf_counter_ns``;
    ``compute`` is the part before the publish call (parsing, safety, control law). The
    latest :attr:`WINDOW` samples are kept. A sample is late when its command goes
    out more than one sample period after its stamp (system clock: meaningful where the
    stamps are the system time, as the simulator's in real-time mode; off with
    ``use_sim_time``); skipped when it arrived complete but a newer sample was answered
    instead (the controller was behind: freshest sample only), and missing when no
    complete sample with its index k arrived at all.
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
        self.missing = 0
        self.overruns = 0

    def add(self, latency_ns: int, compute_ns: int, late: bool, skipped: int,
            missing: int = 0, overrun: bool = False) -> None:
        """Count one answered sample, and the samples skipped and missing before it."""
        self._latency_ns[self.answered % self.WINDOW] = latency_ns
        self._compute_ns[self.answered % self.WINDOW] = compute_ns
        self.answered += 1
        self.late += late
        self.skipped += skipped
        self.missing += missing
        self.overruns += overrun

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
        due = self.answered + self.skipped + self.missing
        late = ((self.late + self.skipped + self.missing) / due if wall_stamps and due
                else None)
        return {'samples': self.answered, 'latency_us_p50': p50, 'latency_us_p99': p99,
                'latency_us_max': top, 'compute_us_p50': c50, 'compute_us_p99': c99,
                'latency_window': n,
                'late_samples': self.late if wall_stamps else None,
                'skipped_samples': self.skipped, 'missing_samples': self.missing,
                'overruns': self.overruns, 'late_fraction': late}


class Hold(Trajectory):
    """y_d = a constant angle, ẏ_d = ÿ_d = 0."""

    def __init__(self, angle_rad: float) -> None:
        self.angle_rad = float(angle_rad)

    def sample(self, t: float) -> tuple[float, float, float]:
        return self.angle_rad, 0.0, 0.0

    def sample_many(self, t):
        t = np.asarray(t, dtype=float)
        return np.full(t.shape, self.angle_rad), np.zeros(t.shape), np.zeros(t.shape)


class ValveAdapter:
    """The value sent for a command in volts: slew limit, then sign, scale and offset.

    value = offset + s·scale·u_slewed, s = −1 when inverted. The slew limit bounds
    |Δu| ≤ slew·Δt between answered samples; a stop (:meth:`stop`) is never slewed, it sends
    the offset at once. Because u is within ±command_limit_v before it is adapted,
    |value − offset| ≤ scale·command_limit_v always holds.
    """

    def __init__(self, options: ControllerNodeOptions) -> None:
        self.configure(options)
        self.last_v = 0.0

    def configure(self, options: ControllerNodeOptions) -> None:
        """Use new adapter settings from the next command on."""
        self.offset = options.valve_offset
        self.gain = -options.valve_scale if options.valve_invert else options.valve_scale
        self.slew_v_per_s = options.valve_slew_v_per_s

    def value(self, command_v: float, dt_s: float) -> float:
        """Return the value to send for ``command_v`` (limited), ``dt_s`` after the last."""
        if self.slew_v_per_s > 0.0:
            step = self.slew_v_per_s * max(dt_s, 0.0)
            command_v = min(max(command_v, self.last_v - step), self.last_v + step)
        self.last_v = command_v
        return self.offset + self.gain * command_v

    def stop(self) -> float:
        """Return the value of 0 V (the offset) and forget the slew state."""
        self.last_v = 0.0
        return self.offset


class Axis:
    """One axis: assemble samples, check stamps, schedule the reference, control, supervise.

    :param control: gains and design model.
    :param safety: limits of the supervisor.
    :param options: the node options (reference mode, adapters, target limits).
    :param scenario: the scenario of :meth:`start_scenario`; None: none available.

    After :meth:`feed` or :meth:`step` returned True, the answer is :attr:`command_v`
    (volts, limited), :attr:`valve_value` (what goes on the wire), :attr:`state` (the row of
    :data:`STATE_NAMES`) and :attr:`stamp_ns`; :attr:`k` is the sample index since the
    reference started (-1 before). During the open-loop ``excite_valve`` the row is
    :meth:`ValveExcitation.internals`' (y_d = θ_0, ẏ_d = ÿ_d = 0, e = θ − θ_0, p = θ̇ + e,
    ``u_unsaturated`` the PRBS bit, u the command sent) and every internal of the law
    (estimates, filters, robust and adaptive terms) is NaN: the law does not run.
    """

    def __init__(self, control: ControllerParams, safety: SafetyParams,
                 options: ControllerNodeOptions | None = None,
                 scenario: ScenarioParams | None = None) -> None:
        self.options = options or ControllerNodeOptions()
        self.control = control
        self.scenario = scenario
        self.state = np.full(len(STATE_NAMES), math.nan)
        # The law writes its internals straight into the state row: no copy per sample.
        self.controller = Controller(control, internals=self.state[:I_FAULT])
        self.supervisor = SafetySupervisor(safety, control.supply_pressure_pa,
                                           control.command_limit_v)
        self.valve = ValveAdapter(self.options)
        self.stats = LoopStats()
        self.active = False
        self.command_v = 0.0
        self.valve_value = self.valve.offset
        self.stamp_ns = 0
        self.samples = 0          # complete samples assembled
        self.steps = 0            # control-law steps
        self.nominal_answers = 0  # of them, answered by the compiled nominal path
        self.dropped = 0          # duplicate or out-of-order samples, not answered
        self.skipped = 0          # complete samples superseded by a newer one (deferred feed)
        self.overruns = 0         # answers that came after skipped samples
        self.longest_overrun = 0  # most samples skipped in a row
        self.last_skipped = 0     # samples skipped before the latest answer
        self.last_overrun = False  # the latest answer came after skipped samples
        self._held: tuple | None = None
        self.received = [0] * 5   # messages per channel
        self.latest_stamps: list[int | None] = [None] * 5
        # The compiled nominal path's state while it runs (hydraulic_arc.core.nominal).
        self._nominal = False
        self._nominal_held = False    # the compiled path holds a sample (its HELD)
        self._ni = np.zeros(nominal.N_I, dtype=np.int64)
        self._nf = np.zeros(nominal.N_F)
        self._ndiffs = np.zeros(_PERIOD_BLOCK, dtype=np.int64)
        self._no_table = np.zeros((3, 0))
        self._ntable = self._no_table
        # Per message kind (_JOINT, _VELOCITY_TOPIC, _PRESSURE): (pieces, positions, values).
        self._layouts: list[tuple | None] = [None, None, None]
        self._ni[nominal.J_BITS] = nominal.JOINT_BITS
        self._configure_channels()
        self._sync()
        self._restart_reference()

    # -- configuration -----------------------------------------------------------------
    def _configure_channels(self) -> None:
        opts = self.options
        channels = [ANGLE]
        if opts.velocity_source != 'estimate':
            channels.append(VELOCITY)
        channels += [PRESSURE] if opts.pressure_source == 'load' else [PRESSURE_A, PRESSURE_B]
        self.channels = tuple(channels)
        self._n_channels = len(channels)
        # Per-sample branches of _complete, decided once (both options are read-only).
        self._load_pressure = opts.pressure_source == 'load'
        self._estimate_omega = opts.velocity_source == 'estimate'
        self._wanted = [c in self.channels for c in range(5)]
        self._skew_ns = int(round(opts.max_stamp_skew_s * 1e9))
        self._constants()

    @property
    def nominal_configured(self) -> bool:
        """True where the compiled nominal path may answer (:meth:`feed_joint_state_bytes`).

        The options allow it (``nominal_path: compiled``, a measured velocity, the load
        pressure); controller_node uses it where the angle and the velocity come in one
        JointState (``velocity_source: angle_message``, or ``topic`` with ``angle`` and
        ``velocity`` remapped to one topic, as rig.launch.py does) or on a JointState topic
        each (``topic``), and calls :meth:`prepare_nominal` first.
        """
        opts = self.options
        return (JIT and opts.nominal_path == 'compiled' and opts.velocity_source != 'estimate'
                and opts.pressure_source == 'load')

    def prepare_nominal(self, velocity_in_joint_state: bool = True) -> None:
        """Compile the nominal path's kernels now (or load them from numba's cache).

        A first call inside a sample's callback would compile them there (14 s on a first
        run, 0.6 s from the cache) and make that sample stale; controller_node calls this
        when it subscribes, before any sample.

        :param velocity_in_joint_state: True: :meth:`feed_joint_state_bytes` takes the angle
            and the velocity of one JointState; False: the angle only, and the velocity
            comes by :meth:`feed_velocity_bytes` (``velocity_source: topic`` on two topics).
        """
        self.sync()
        self._ni[nominal.J_BITS] = (nominal.JOINT_BITS if velocity_in_joint_state
                                    else nominal.ANGLE_BIT)
        self._layouts[_JOINT] = None
        if self.nominal_configured:
            nominal.warm_up()

    def _constants(self) -> None:
        """Derive the per-sample constants from the parameters (not recomputed per sample)."""
        self.period_ns = int(round(self.control.sample_period_s * 1e9))
        self._window_ns = int(self.supervisor.params.stamp_window_s * 1e9)

    def set_params(self, control: ControllerParams | None = None,
                   safety: SafetyParams | None = None,
                   options: ControllerNodeOptions | None = None) -> None:
        """Use new parameters from the next sample on (validated by the caller).

        :raises ValueError: for a control law change (not possible at run time).
        """
        self.sync()
        if control is not None and control is not self.control:
            self.controller.set_params(control)
            self.control = control
        if options is not None:
            self.options = options
            self.valve.configure(options)
            self._skew_ns = int(round(options.max_stamp_skew_s * 1e9))
        self.supervisor.set_limits(safety, self.control.supply_pressure_pa,
                                   self.control.command_limit_v)
        self._constants()

    @property
    def topics_needed(self) -> list[str]:
        """Return the topic names (relative) of the channels a sample needs."""
        return [CHANNEL_TOPICS[c] for c in self.channels]

    # -- lifecycle ---------------------------------------------------------------------
    def activate(self) -> None:
        """Start a fresh run: initial estimates, faults cleared, reference on next sample."""
        self.sync()
        self.controller.reset()
        self.supervisor.arm()
        self.stats.reset()
        self._sync()
        self._restart_reference()
        self._hold = self.options.reference_mode == 'hold'
        self.active = True

    def deactivate(self) -> float:
        """Stop controlling; return the value of 0 V to send."""
        self.active = False
        return self.stop()

    def stop(self) -> float:
        """Set the answer to 0 V and return the value to send."""
        self.sync()
        self.command_v = 0.0
        self.valve_value = self.valve.stop()
        return self.valve_value

    @property
    def enabled(self) -> bool:
        """Return True while active and unfaulted (the ``valve_enable`` output)."""
        return self.active and not self.supervisor.faulted

    def _sync(self) -> None:
        """Forget the stream: the next sample's stamp is taken as it comes."""
        self._last_ns: int | None = None
        self._last_now_s = 0.0
        self._anchor: tuple[int, float] | None = None
        self.axis_time_s = 0.0
        self._pending: dict[int, list] = {}
        self._latest: list = [None] * 5
        self._fresh = [False] * 5
        self._diffs = [0] * _PERIOD_BLOCK   # stamp differences (ns), ints
        self._n_diffs = 0
        self._behind = 0          # consecutive samples stamped before the last one
        self._held = None
        self._skipping = 0        # samples superseded since the last answer
        self._cycling = False     # answered since the stream was synchronised
        self.reference_started = False   # a scenario's table was built in this answer
        self.measured_period_s: float | None = None
        self._velocity_estimate: tuple[int, float, float] | None = None

    def _restart_reference(self) -> None:
        self._start_ns: int | None = None
        self._ramp_from_s = 0.0
        self._table: ReferenceTable | None = None
        self._trajectory: Trajectory | None = None
        self._scenario_pending = False
        self._excitation: ValveExcitation | None = None
        self._hold = True
        self.k = -1
        self._counted_k = -1

    # -- input assembly ----------------------------------------------------------------
    def feed(self, channel: int, stamp_ns: int | None, value: float | None,
             now_s: float, missing: str = '', defer: bool = False) -> bool:
        """Take one channel's value; return True when it completed a sample that was answered.

        :param channel: :data:`ANGLE`, :data:`VELOCITY`, :data:`PRESSURE`, ...
        :param stamp_ns: the message's stamp; None for an invalid stamp (nanosec ≥ 1e9).
        :param value: the value; ``missing`` says why there is none (joint absent).
        :param now_s: steady clock.
        :param defer: hold a completed sample instead of answering it (always False is
            returned): the node feeds a whole backlog this way and then answers only the
            newest complete sample with :meth:`answer_newest`; the samples it superseded
            are counted as skipped (their stamps still pass the stamp checks, so the
            sample-period check measures the driver's stamps, not the answered subset).
        """
        self.sync()
        self.received[channel] += 1
        self.latest_stamps[channel] = stamp_ns
        if not self._wanted[channel]:
            return False
        entry_value = (value, missing)
        skew_ns = self._skew_ns
        if stamp_ns is None:
            return self._complete(None, self._entry_values(channel, entry_value), now_s,
                                  defer)
        if skew_ns > 0:
            self._latest[channel] = (stamp_ns, entry_value)
            self._fresh[channel] = True
            if not all(self._fresh[c] for c in self.channels):
                return False
            stamps = [self._latest[c][0] for c in self.channels]
            if max(stamps) - min(stamps) > skew_ns:
                return False
            for c in self.channels:
                self._fresh[c] = False
            values = [self._latest[c][1] if c in self.channels else None for c in range(5)]
            return self._complete(max(stamps), values, now_s, defer)
        last = self._last_ns
        if (last is not None and last - stamp_ns > self._window_ns
                and not self.supervisor.fault_code & Fault.STAMP_IMPLAUSIBLE):
            # Stamped further back than the window (a broken driver clock, 1970): latched on
            # arrival, because such a message may never complete a sample (a newer sample
            # completes first and the join drops the older incomplete one), and waiting for
            # it would leave the fault to the sensor timeout (issue 16.5). Where it does
            # complete a sample, that sample is answered with 0 V as before.
            self.supervisor.latch(
                Fault.STAMP_IMPLAUSIBLE,
                f'stamp implausible: {CHANNEL_TOPICS[channel]} stamped {_ns_text(stamp_ns)}, '
                f'{(last - stamp_ns) * 1e-9:.6g} s before the last sample {_ns_text(last)} '
                f'(window {self.supervisor.params.stamp_window_s:g} s)')
        entry = self._pending.get(stamp_ns)
        if entry is None:
            if last is not None and stamp_ns == last:
                # A re-sent sample that was answered already: answering twice would make a
                # lock-step simulator take the second answer for the next sample.
                self.dropped += 1
                return False
            entry = self._pending[stamp_ns] = [None, None, None, None, None, 0]
        if entry[channel] is None:
            entry[5] += 1                 # channels present
        entry[channel] = entry_value
        if entry[5] < self._n_channels:
            if len(self._pending) > _PENDING_MAX:
                del self._pending[min(self._pending)]
            return False
        pending = self._pending
        del pending[stamp_ns]
        if pending:                       # older incomplete samples: never completed now
            for old in [s for s in pending if s < stamp_ns]:
                del pending[old]
        return self._complete(stamp_ns, entry, now_s, defer)

    def _entry_values(self, channel: int, entry_value: tuple) -> list:
        values = [None] * 5
        for c in self.channels:
            values[c] = (math.nan, '')
        values[channel] = entry_value
        return values

    def _complete(self, stamp_ns: int | None, values: list, now_s: float,
                  defer: bool = False) -> bool:
        missing = ''
        for c in self.channels:           # ascending, as the channel numbers
            entry = values[c]
            if entry is not None and entry[1]:
                missing = entry[1]
                break
        theta = _number(values[ANGLE])
        if self._load_pressure:
            chambers = None
            p_l = _number(values[PRESSURE])
        else:
            chambers = (_number(values[PRESSURE_A]), _number(values[PRESSURE_B]))
            p_l = chambers[0] - chambers[1]
        if self._estimate_omega:
            omega = self._estimate_velocity(stamp_ns, theta)
        else:
            omega = _number(values[VELOCITY])
        if defer:
            self._hold_newest(stamp_ns, theta, omega, p_l, now_s, chambers, missing)
            return False
        return self.step(stamp_ns, theta, omega, p_l, now_s, chambers, missing)

    # -- freshest sample only --------------------------------------------------------------
    def _hold_newest(self, stamp_ns: int | None, theta: float, omega: float, p_l: float,
                     now_s: float, chambers: tuple[float, float] | None,
                     missing: str) -> None:
        """Check a completed sample's stamp and hold it as the newest, superseding the last."""
        stamp_ok = self._check_stamp(stamp_ns, now_s)
        if stamp_ok is None:
            self.dropped += 1
            return
        if self._held is not None:
            self.skipped += 1
            self._skipping += 1
        self._held = (stamp_ok, stamp_ns, theta, omega, p_l, chambers, missing)

    @property
    def holds_sample(self) -> bool:
        """A sample completed by ``feed(..., defer=True)`` waits for :meth:`answer_newest`."""
        return self._nominal_held if self._nominal else self._held is not None

    def answer_newest(self, now_s: float, wall_ns: int | None = None) -> bool:
        """Answer the newest sample held by ``feed(..., defer=True)``; False when none.

        The samples skipped since the last answer make this answer an overrun (counted);
        skipping for more than ``safety.max_overrun_s`` (samples × T_s) latches ``OVERRUN``.

        :param wall_ns: the system time now (ns) where the stamps are wall stamps of this
            host's clock (or a synchronised one): the sample's age is checked against
            ``safety.max_sample_age_s``; None: no age check (simulated time).
        """
        if self._nominal:
            if not self._nominal_held:
                return False
            if self._answer_nominal(now_s, wall_ns):
                return True
            self.sync()           # not nominal: the Python path answers it
        held = self._held
        if held is None:
            return False
        self._held = None
        skipped, self._skipping = self._skipping, 0
        self.last_skipped = skipped
        cycling, self._cycling = self._cycling, True
        # Before the first answer since (re)synchronisation there is no cycle to overrun:
        # the queue that filled while the node came up is skipped, not a fault.
        self.last_overrun = bool(skipped and cycling)
        if self.last_overrun:
            self.overruns += 1
            self.longest_overrun = max(self.longest_overrun, skipped)
            limit_s = self.supervisor.params.max_overrun_s
            period_s = self.control.sample_period_s
            if limit_s > 0.0 and skipped * period_s > limit_s:
                self.supervisor.latch(
                    Fault.OVERRUN, f'overrun: {skipped} samples ({skipped * period_s * 1e3:.4g}'
                    f' ms) skipped in a row before this answer (max_overrun_s '
                    f'{limit_s * 1e3:g} ms)')
        stamp_ok, stamp_ns, theta, omega, p_l, chambers, missing = held
        return self._answer(stamp_ok, stamp_ns, theta, omega, p_l, now_s, chambers, missing,
                            None, wall_ns)

    def confirm_fresh(self, wall_ns: int) -> bool:
        """Check the answered sample's age once more just before its command goes out.

        The age check of :meth:`answer_newest` runs before the control law; a stall of
        this process between it and the publish call would send a command from a sample
        that is stale by then. Here, past ``safety.max_sample_age_s``, ``SAMPLE_STALE``
        latches and the answer becomes 0 V (command, valve value and state row).

        :return: True when the answer may go out as it is.
        """
        if self._nominal:
            limit = self.supervisor.params.max_sample_age_s
            if self.stamp_ns <= 0 or limit <= 0.0 or (wall_ns - self.stamp_ns) * 1e-9 <= limit:
                return True
            self.sync()
        if self.stamp_ns <= 0 or self.supervisor.check_age((wall_ns - self.stamp_ns) * 1e-9):
            return True
        self.stop()
        self.state[I_U] = 0.0
        self.state[I_FAULT] = self.supervisor.fault_code
        return False

    def _estimate_velocity(self, stamp_ns: int | None, theta: float) -> float:
        """θ̇ estimate from the angle (``velocity_source: estimate``).

        ``tracking``: a second-order tracking loop, ε = θ_k − θ̂, ω̂ += Δt·ω_n²·ε,
        θ̂ += Δt·(ω̂ + 2ω_n·ε) (critically damped, ω_n = 2π·``velocity_filter_hz``): the
        estimate is the loop's integrator, so an encoder count is smoothed instead of
        differentiated. ``lowpass``: ω_k = ω_{k−1} + (1 − e^(−2π·f_c·Δt))·((θ_k − θ_{k−1})/Δt
        − ω_{k−1}). The first sample gives 0; a non-finite θ gives NaN (the sample is
        implausible anyway) and restarts the estimate.
        """
        last = self._velocity_estimate
        if stamp_ns is None or not math.isfinite(theta):
            self._velocity_estimate = None
            return math.nan
        if last is None or stamp_ns <= last[0]:
            self._velocity_estimate = (stamp_ns, theta, 0.0)
            return 0.0
        dt = (stamp_ns - last[0]) * 1e-9
        w_n = 2.0 * math.pi * self.options.velocity_filter_hz
        if self.options.velocity_filter == 'tracking':
            error = theta - last[1]
            omega = last[2] + dt * w_n * w_n * error
            angle = last[1] + dt * (omega + 2.0 * w_n * error)
            self._velocity_estimate = (stamp_ns, angle, omega)
            return omega
        raw = (theta - last[1]) / dt
        omega = last[2] + (1.0 - math.exp(-w_n * dt)) * (raw - last[2])
        self._velocity_estimate = (stamp_ns, theta, omega)
        return omega

    # -- one sample ----------------------------------------------------------------------
    def step(self, stamp_ns: int | None, theta: float, omega: float, p_l: float,
             now_s: float, chambers: tuple[float, float] | None = None,
             missing: str = '', reference: tuple[float, float, float] | None = None,
             wall_ns: int | None = None) -> bool:
        """Answer one complete sample; return False when it is dropped (not answered).

        A duplicate stamp, or one back by less than ``safety.stamp_window_s`` (out of order),
        is dropped. Every other sample is answered: a command (0 V unless active, unfaulted
        and plausible) and a state row with the fault bits.

        :param stamp_ns: the sample's stamp; None for an invalid one.
        :param chambers: (P_A, P_B) where p_l was formed from them (checked too).
        :param missing: why the configured joint is absent ('' when present).
        :param reference: (y_d, ẏ_d, ÿ_d) to use instead of the schedule's (``replay`` of a
            recorded reference); the schedule still decides when control starts.
        :param wall_ns: the system time now (ns), for the age check of wall stamps
            (:meth:`answer_newest`); None: none.
        """
        self.sync()
        stamp_ok = self._check_stamp(stamp_ns, now_s)
        if stamp_ok is None:
            self.dropped += 1
            return False
        self.last_skipped = 0
        self.last_overrun = False
        self._cycling = True
        return self._answer(stamp_ok, stamp_ns, theta, omega, p_l, now_s, chambers, missing,
                            reference, wall_ns)

    def _answer(self, stamp_ok: bool, stamp_ns: int | None, theta: float, omega: float,
                p_l: float, now_s: float, chambers: tuple[float, float] | None,
                missing: str, reference: tuple[float, float, float] | None,
                wall_ns: int | None) -> bool:
        """Answer a sample whose stamp was checked (:meth:`step`, :meth:`answer_newest`)."""
        sup = self.supervisor
        period_s = self.control.sample_period_s
        self.samples += 1
        self.stamp_ns = stamp_ns if stamp_ns is not None and stamp_ns >= 0 else 0
        if wall_ns is not None and stamp_ok:
            sup.check_age((wall_ns - stamp_ns) * 1e-9)
        usable = sup.check_sample(theta, omega, p_l, now_s, chambers, missing) and stamp_ok
        if not self.active or not stamp_ok:
            return self._answer_zero(math.nan, math.nan, math.nan)
        if self._start_ns is None or self._scenario_pending:
            if not usable:
                return self._answer_zero(math.nan, math.nan, math.nan)
            self._start_reference(stamp_ns, theta, omega)
        k = int(round((stamp_ns - self._start_ns) / (period_s * 1e9)))
        dt_s = (k - self.k) * period_s if self.k >= 0 else period_s
        self.k = k
        excitation = self._excitation
        if excitation is not None and k >= excitation.samples:
            # The excitation is over: the law holds where the axis stands, as on activation.
            self._excitation = excitation = None
            self._table, self._trajectory = None, Hold(theta)
        yd, yd1, yd2 = self._reference(k) if reference is None else reference
        if not usable:
            return self._answer_zero(yd, yd1, yd2)
        state = self.state
        if excitation is None:
            # Writes the internals into state[:I_FAULT] (the controller's view of the row).
            u_law = self.controller.step(theta, omega, p_l, yd, yd1, yd2)
            error = state.item(I_E)
        else:
            u_law = excitation.bounced(k * period_s, theta)
            state[:I_FAULT] = math.nan
            # No reference is tracked: the guard is the excursion beyond the window.
            error = max(abs(theta - excitation.operating_point_rad)
                        - self.scenario.amplitude_rad, 0.0)
        sup.check_following_error(error, self.axis_time_s)
        ramp_s = sup.params.command_ramp_s
        elapsed = self.axis_time_s - self._ramp_from_s
        limit = None if ramp_s <= 0.0 or elapsed >= ramp_s else \
            self.control.command_limit_v * max(elapsed, 0.0) / ramp_s
        u = sup.limit_command(u_law, theta, limit)
        self.steps += 1
        if excitation is not None:
            excitation.internals(state, theta, omega, u_law, u)
        state[I_U] = u
        state[I_FAULT] = sup.fault_code
        self.command_v = u
        self.valve_value = self.valve.stop() if sup.faulted else self.valve.value(u, dt_s)
        return True

    def _answer_zero(self, yd: float, yd1: float, yd2: float) -> bool:
        state = self.state
        state[:] = math.nan
        state[I_YD], state[I_YD1], state[I_YD2] = yd, yd1, yd2
        state[I_U] = 0.0
        state[I_FAULT] = self.supervisor.fault_code
        self.stop()
        return True

    def _check_stamp(self, stamp_ns: int | None, now_s: float) -> bool | None:
        """Return True for a plausible stamp, False for an implausible one, None to drop.

        Updates the axis time and the sample-spacing measurement.
        """
        sup = self.supervisor
        window_ns = self._window_ns
        period_ns = self.period_ns
        if stamp_ns is None or stamp_ns < 0:
            sup.latch(Fault.STAMP_IMPLAUSIBLE,
                      'stamp implausible: invalid header stamp (nanosec >= 1e9 or negative)')
            return False
        last = self._last_ns
        if last is None:
            self._last_ns, self._last_now_s = stamp_ns, now_s
            self._anchor = (stamp_ns, now_s)
            return True
        diff = stamp_ns - last
        if diff == 0:
            return None
        if diff < 0:
            if -diff <= window_ns:
                self._behind += 1
                if self._behind < sup.params.max_stamps_behind:
                    return None
                sup.latch(Fault.STAMP_IMPLAUSIBLE,
                          f'stamp implausible: {self._behind} samples in a row stamped before '
                          f'the last sample {_ns_text(last)} (latest {-diff * 1e-9:.6g} s '
                          'before it)')
                return False
            sup.latch(Fault.STAMP_IMPLAUSIBLE,
                      f'stamp implausible: {_ns_text(stamp_ns)} is {-diff * 1e-9:.6g} s before '
                      f'the last sample {_ns_text(last)} (window {sup.params.stamp_window_s:g} s)')
            return False
        steady_ns = int((now_s - self._last_now_s) * 1e9)
        if diff > max(steady_ns, period_ns) + window_ns and not self._cycling:
            # No answer yet since (re)synchronisation: the first sample came late (a driver
            # or simulator starting up, a first delivery held back) and the stream catches
            # up. That is the start of the stream, not a clock step: start it here.
            self._last_ns, self._last_now_s = stamp_ns, now_s
            self._anchor = (stamp_ns, now_s)
            return True
        if diff > max(steady_ns, period_ns) + window_ns:
            sup.latch(Fault.STAMP_IMPLAUSIBLE,
                      f'stamp implausible: {_ns_text(stamp_ns)} is {diff * 1e-9:.6g} s after the '
                      f'last sample {_ns_text(last)}, {steady_ns * 1e-9:.3g} s of steady time '
                      f'later (window {sup.params.stamp_window_s:g} s)')
            return False
        self._last_ns, self._last_now_s = stamp_ns, now_s
        self._behind = 0
        anchor_ns, anchor_s = self._anchor
        self.axis_time_s = max((stamp_ns - anchor_ns) * 1e-9, now_s - anchor_s)
        self._diffs[self._n_diffs] = diff
        self._n_diffs += 1
        if self._n_diffs == _PERIOD_BLOCK:
            self._n_diffs = 0
            # statistics.median of the int list, not np.median: the same value (the mean
            # of the middle two, exact for ns differences below 2**53), 1.9 µs instead of
            # 38.5 µs on the 2-core VM, every 64th sample (docs/per-sample-path.md).
            measured = statistics.median(self._diffs) * 1e-9
            self.measured_period_s = measured
            expected = self.control.sample_period_s
            if abs(measured - expected) > sup.params.sample_period_tolerance * expected:
                sup.latch(Fault.SAMPLE_PERIOD_MISMATCH,
                          f'sample period mismatch: the stamps are {measured * 1e3:.6g} ms '
                          f'apart (median of {_PERIOD_BLOCK}), control.sample_period_s is '
                          f'{expected * 1e3:.6g} ms')
        return True

    # -- reference -----------------------------------------------------------------------
    def _start_reference(self, stamp_ns: int, theta: float, omega: float) -> None:
        """Start the reference at this sample from the measured state: hold, or scenario (23)."""
        if self._start_ns is None:
            self._ramp_from_s = self.axis_time_s
        self._start_ns = stamp_ns
        self.k = -1
        self._counted_k = -1
        self._excitation = None
        if self._hold and not self._scenario_pending:
            self._table = None
            self._trajectory = Hold(theta)
            return
        # Building a scenario's table holds this sample's callback (a sine's whole table,
        # a point-to-point move's first chunk): the samples skipped meanwhile and the
        # watchdog's late tick are that start, not a lost cycle.
        self._cycling = False
        self.reference_started = True
        self._scenario_pending = False
        self._hold = False
        period_s = self.control.sample_period_s
        self._trajectory = scenario_trajectory(self.scenario, theta, omega, 0.0)
        # The table of scenario_reference(scenario, sample_times(duration, T_s), θ, θ̇),
        # float for float; a p2p move's (ruckig, point by point) in chunks as k reaches them.
        self._table = ReferenceTable(
            self._trajectory, len(sample_times(self.scenario.duration_s, period_s)), period_s,
            REFERENCE_CHUNK if self.scenario.reference == 'p2p' else None)
        if self.scenario.reference == 'valve_prbs':
            self._excitation = ValveExcitation(
                self.scenario, self.control.sample_period_s, self.supervisor.params,
                self.control.supply_pressure_pa, self.control.command_limit_v)

    def _reference(self, k: int) -> tuple[float, float, float]:
        """Return (y_d, ẏ_d, ÿ_d) at sample k: the table, else the trajectory itself."""
        if self._table is not None and 0 <= k < self._table.samples:
            return self._table.at(k)
        return self._trajectory.sample(k * self.control.sample_period_s)

    def set_target(self, target_rad: float) -> tuple[bool, str]:
        """Plan a jerk-limited move from the current reference state to ``target_rad``."""
        self.sync()
        limits = self.supervisor.params
        if not self.active or self._start_ns is None or self.supervisor.faulted:
            return False, 'target_angle ignored: not active and unfaulted with a sample yet'
        if not (math.isfinite(target_rad)
                and limits.soft_angle_min_rad < target_rad < limits.soft_angle_max_rad):
            return False, (f'target_angle {target_rad} rad ignored: outside the soft angle '
                           'limits')
        k = self.k + 1
        o = self.options
        try:
            move = PointToPoint(self._reference(k), target_rad,
                                k * self.control.sample_period_s, o.target_max_velocity_rad_s,
                                o.target_max_acceleration_rad_s2, o.target_max_jerk_rad_s3)
        except ValueError as exc:
            return False, f'target_angle {target_rad} rad: {exc}'
        self._table = None
        self._trajectory = move
        self._excitation = None
        return True, f'moving to {target_rad:.4g} rad in {move.duration_s:.3g} s'

    def start_scenario(self) -> tuple[bool, str]:
        """Start the scenario at the next usable sample from the measured state (23)."""
        self.sync()
        if self.scenario is None:
            return False, 'no scenario configured'
        if not self.active or self.supervisor.faulted:
            return False, 'not active and unfaulted'
        self._scenario_pending = True
        return True, 'scenario starts at the next sample'

    # -- watchdog, reset, graph ---------------------------------------------------------
    def tick(self, now_s: float) -> bool:
        """Check the sensor timeout; return True when the valve must be sent 0 V now."""
        if self._nominal:
            age_s = now_s - self._nf.item(nominal.LAST_SAMPLE_S)
            if not age_s > self.supervisor.params.sensor_timeout_s:
                return False
            self.sync()
        if self.active and self.supervisor.check_timeout(now_s):
            self.stop()
            return True
        return False

    def reset_fault(self, now_s: float) -> tuple[bool, str]:
        """Clear latched faults once their cause is gone; hold, re-synchronise, ramp again."""
        self.sync()
        sup = self.supervisor
        had_fault = sup.faulted
        ok, message = sup.reset(now_s)
        if ok and had_fault:
            self._sync()
            self._restart_reference()     # hold the measured angle at the next sample
            if sup.params.reset_estimates_on_fault_reset:
                self.controller.reset()
                message += '; estimates reset'
            else:
                message += '; estimates kept'
        return ok, message

    def foreign_commanders(self, names: list[str]) -> None:
        """Latch ``FOREIGN_COMMANDER`` while other publishers on the command topic exist."""
        self.sync()
        cause = (f"another publisher on the valve command topic: {', '.join(names)}"
                 if names else '')
        was = self.supervisor.faulted
        self.supervisor.hold_cause(Fault.FOREIGN_COMMANDER, cause)
        if cause and not was:
            self.stop()

    # -- status ----------------------------------------------------------------------------
    def status(self, lifecycle: str) -> tuple[int, str]:
        """Return the diagnostic level and message for this lifecycle state."""
        self.sync()
        level, message = self.supervisor.status()
        if lifecycle != 'active':
            return ((OK, f'{lifecycle}: valve held at 0 V') if level == OK else (level, message))
        if self._start_ns is None and level == OK:
            return WARN, f'active, waiting for a complete sensor sample: {self.waiting_for()}'
        return level, message

    def waiting_for(self) -> str:
        """Say which needed topics have not delivered, and the stamp skew seen."""
        self.sync()
        silent = [CHANNEL_TOPICS[c] for c in self.channels if not self.received[c]]
        stamps = [self.latest_stamps[c] for c in self.channels
                  if self.latest_stamps[c] is not None]
        parts = []
        if silent:
            parts.append('no message yet on ' + ', '.join(silent))
        if len(stamps) > 1:
            parts.append(f'stamp skew {(max(stamps) - min(stamps)) * 1e-9:.6g} s '
                         f'(max_stamp_skew_s {self.options.max_stamp_skew_s:g})')
        return '; '.join(parts) or 'nothing received'

    def values(self) -> dict:
        """Return the key values of /diagnostics."""
        self.sync()
        sup = self.supervisor
        return {'controller': self.control.controller, 'fault': fault_names(sup.fault_code),
                'fault_code': sup.fault_code, 'command_v': self.command_v,
                'valve_value': self.valve_value, 'valve_enable': self.enabled,
                'samples': self.samples, 'steps': self.steps,
                'compiled_answers': self.nominal_answers, 'dropped_samples': self.dropped,
                'skipped_samples': self.skipped, 'overruns': self.overruns,
                'longest_overrun_samples': self.longest_overrun,
                'reference': 'hold' if self._hold else 'moving',
                'measured_sample_period_s': (math.nan if self.measured_period_s is None
                                             else self.measured_period_s),
                'last_stamp_ns': self._last_ns if self._last_ns is not None else -1}

    def process_stalled(self, stall_s: float) -> bool:
        """Latch ``OVERRUN`` when this process did not run for more than ``max_overrun_s``.

        The controller's own cycle stopped (SIGSTOP, a starved or swapped-out process) while
        the driver kept publishing: the valve held the last command meanwhile. The newest
        sample after the stall may be fresh, so neither the age check nor the skipped count
        sees it (DDS keeps only the writer's history of what came meanwhile).

        :param stall_s: how long the process did not run (the watchdog's late time).
        :return: True when 0 V must be sent now.
        """
        self.sync()
        limit_s = self.supervisor.params.max_overrun_s
        if (not self.active or not self._cycling or limit_s <= 0.0 or stall_s <= limit_s
                or self.supervisor.faulted):
            # Before the first answer since (re)synchronisation there is no cycle to overrun
            # (configure and activate block the thread before the node spins).
            return False
        self.overruns += 1
        self.supervisor.latch(Fault.OVERRUN,
                              f'overrun: the controller process did not run for '
                              f'{stall_s * 1e3:.0f} ms (max_overrun_s {limit_s * 1e3:g} ms)')
        self.stop()
        return True

    def count_answer(self, latency_ns: int, compute_ns: int, late: bool) -> None:
        """Count one answered sample in :attr:`stats`.

        Skipped: the samples this answer superseded (:meth:`answer_newest`); missing: the
        rest of the gap in k since the last counted answer (never arrived complete).
        """
        if self._nominal:
            ints = self._ni
            k, skipped = ints.item(nominal.K), ints.item(nominal.LAST_SKIPPED)
            overrun = bool(ints.item(nominal.LAST_OVERRUN))
        else:
            k, skipped, overrun = self.k, self.last_skipped, self.last_overrun
        gap = k - self._counted_k - 1 if self._counted_k >= 0 and k >= 0 else 0
        if k >= 0:
            self._counted_k = k
        self.stats.add(latency_ns, compute_ns, late, skipped, max(gap - skipped, 0), overrun)

    # -- the compiled nominal path (hydraulic_arc.core.nominal) ---------------------------
    def feed_joint_state_bytes(self, data: bytes, now_s: float) -> bool:
        """Feed a raw JointState's angle and velocity by the compiled path, deferred.

        For controller_node's handlers (:attr:`nominal_configured`): True when the compiled
        path took the message; False when it did not (not configured, a state it does not
        hold, a layout not seen yet, or any check that would not pass): then nothing has
        changed and the caller parses and feeds it as before (``feed(..., defer=True)``).
        After ``prepare_nominal(velocity_in_joint_state=False)``: the angle only.
        """
        return self._feed_bytes(data, now_s, _JOINT)

    def feed_velocity_bytes(self, data: bytes, now_s: float) -> bool:
        """Feed a raw JointState of the velocity topic (its velocity) by the compiled path.

        ``velocity_source: topic`` on a topic of its own; as :meth:`feed_joint_state_bytes`.
        """
        return self._feed_bytes(data, now_s, _VELOCITY_TOPIC)

    def feed_fluid_pressure_bytes(self, data: bytes, now_s: float) -> bool:
        """Feed a raw FluidPressure's load pressure by the compiled path, deferred.

        As :meth:`feed_joint_state_bytes`.
        """
        return self._feed_bytes(data, now_s, _PRESSURE)

    def _feed_bytes(self, data: bytes, now_s: float, kind: int) -> bool:
        if not self._nominal and not self._enter_nominal():
            return False
        layout = self._layouts[kind]
        if layout is None or len(data) != self._ni.item(_LAYOUT_SIZE[kind]):
            layout = self._learn_layout(data, kind)
            if layout is None:
                self.sync()
                return False
        kernel = _FEED_KERNELS[kind]
        for _ in range(2):
            result = kernel(np.frombuffer(data, np.uint8), layout[1], layout[2], self._ni,
                            self._nf, self._ndiffs, now_s)
            if result == nominal.DONE:
                return True
            if result == nominal.HELD_NOW:
                self._nominal_held = True
                return True
            # Another layout of the same size, where the parser remembers one for the data.
            layout = self._learn_layout(data, kind, unless=layout[0])
            if layout is None:
                break
        self.sync()
        return False

    def _learn_layout(self, data: bytes, kind: int, unless: tuple | None = None
                      ) -> tuple | None:
        """Take the layout the Python parser remembers for ``data``.

        :param unless: the constant pieces of the layout in use: None is returned for it too.
        :return: (pieces, positions, values); None where the parser has not seen one yet.
        """
        entry = (fluid_pressure_layout(data) if kind == _PRESSURE
                 else joint_state_layout(data, self.options.joint_name))
        if entry is None or entry[0] is unless:
            return None
        pieces, offsets = entry
        ints = self._ni
        if kind == _PRESSURE:
            ints[nominal.P_SIZE], ints[nominal.P_AT] = len(data), offsets
        elif kind == _VELOCITY_TOPIC:
            if offsets[1] < 0:           # no velocity: NaN, the Python path's case
                return None
            ints[nominal.V_SIZE], ints[nominal.V_AT] = len(data), offsets[1]
        else:
            both = ints[nominal.J_BITS] == nominal.JOINT_BITS
            if offsets[0] < 0 or (both and offsets[1] < 0):   # the same
                return None
            ints[nominal.J_SIZE], ints[nominal.J_POS_AT], ints[nominal.J_VEL_AT] = (
                len(data), offsets[0], offsets[1])
        layout = (pieces, *nominal.layout_arrays(pieces))
        self._layouts[kind] = layout
        return layout

    def _answer_nominal(self, now_s: float, wall_ns: int | None) -> bool:
        control = self.controller
        if nominal.answer_newest(self._ni, self._nf, self._ntable, control._kind,
                                 control._kernel, control.state, control.internals,
                                 self.state, now_s,
                                 -1 if wall_ns is None else wall_ns) != nominal.DONE:
            return False
        floats = self._nf
        self.command_v = floats.item(nominal.COMMAND)
        self.valve_value = floats.item(nominal.VALVE_VALUE)
        self.stamp_ns = self._ni.item(nominal.STAMP_NS)
        self._nominal_held = False
        return True

    def _nominal_reference(self) -> tuple | None:
        """(mode, table, (y_d, ẏ_d, ÿ_d), (move start, move duration)); None: Python only."""
        table, trajectory = self._table, self._trajectory
        if table is not None:
            if table.whole is None:
                return None
            return nominal.REF_TABLE, table.whole, (0.0, 0.0, 0.0), (0.0, 0.0)
        if type(trajectory) is Hold:
            return nominal.REF_HOLD, self._no_table, trajectory.sample(0.0), (0.0, 0.0)
        if type(trajectory) is PointToPoint:
            end = trajectory.sample(trajectory.t_start + trajectory.duration_s + 1.0)
            return (nominal.REF_AFTER_MOVE, self._no_table, end,
                    (trajectory.t_start, trajectory.duration_s))
        return None

    def _enter_nominal(self) -> bool:
        """Hand the state to the compiled path where it holds this state; False: it does not."""
        sup = self.supervisor
        if (self._skew_ns or not self.active or sup.latched or sup.active
                or not self.nominal_configured or self._last_ns is None
                or self._start_ns is None or self._scenario_pending
                or self._excitation is not None or self.reference_started or self._behind
                or len(self._pending) > 1 or sup._last_sample_s is None or sup._above
                or sup._last_sample_stale or not sup._last_sample_plausible
                or None in self.latest_stamps[:3]):
            return False
        reference = self._nominal_reference()
        if reference is None:
            return False
        held = self._held
        if held is not None and not (held[0] is True and held[5] is None and not held[6]):
            return False
        pend_stamp, mask, pend = 0, 0, [0.0, 0.0, 0.0]
        for stamp, entry in self._pending.items():
            if entry[3] is not None or entry[4] is not None:
                return False
            for c in (ANGLE, VELOCITY, PRESSURE):
                if entry[c] is not None:
                    if entry[c][1] or entry[c][0] is None:
                        return False
                    mask |= 1 << c
                    pend[c] = entry[c][0]
            pend_stamp = stamp
        mode, table, (y, y1, y2), (move_start, move_s) = reference
        params, control, anchor = sup.params, self.control, self._anchor
        received, latest = self.received, self.latest_stamps
        ints = self._ni
        ints[:nominal.WINDOW_NS] = [
            received[0], received[1], received[2], latest[0], latest[1], latest[2],
            pend_stamp, mask, self._last_ns, self._n_diffs, held is not None,
            held[1] if held else 0, self.skipped, self._skipping, self.last_skipped,
            self._cycling, self.last_overrun, self.overruns, self.longest_overrun,
            self.samples, self.stamp_ns, self.k, self.steps, anchor[0], self._start_ns,
            self.measured_period_s is not None, sup._error_t_s is not None,
            self.nominal_answers]
        ints[nominal.WINDOW_NS], ints[nominal.PERIOD_NS] = self._window_ns, self.period_ns
        ints[nominal.REF_MODE] = mode
        self._nf[:] = [
            pend[0], pend[1], pend[2], self._last_now_s, anchor[1], self.axis_time_s,
            self.measured_period_s or 0.0, *(held[2:5] if held else (0.0, 0.0, 0.0)),
            sup._last_sample_s, sup._error_t_s or 0.0, self.valve.last_v, self.command_v,
            self.valve_value, control.sample_period_s, params.sample_period_tolerance,
            params.max_overrun_s, params.max_sample_age_s, params.angle_min_rad,
            params.angle_max_rad, params.velocity_limit_rad_s, sup.supply_pressure_pa,
            params.following_error_limit_rad, params.command_ramp_s, self._ramp_from_s,
            control.command_limit_v, sup.command_limit_v, params.soft_angle_min_rad,
            params.soft_angle_max_rad, self.valve.slew_v_per_s, self.valve.offset,
            self.valve.gain, y, y1, y2, move_start, move_s]
        self._ndiffs[:] = self._diffs
        self._ntable = table
        self._nominal_held = held is not None
        self._nominal = True
        return True

    def sync(self) -> None:
        """Write the compiled path's state back into the attributes (it stops running).

        Every method that reads or changes the state calls this first; the compiled path
        takes the state again at the next message that it can answer.
        """
        if not self._nominal:
            return
        self._nominal = False
        i, f = self._ni.tolist(), self._nf.tolist()
        received, latest = self.received, self.latest_stamps
        received[0], received[1], received[2] = i[:3]
        latest[0], latest[1], latest[2] = i[3:6]
        mask = i[nominal.PEND_MASK]
        self._pending = {} if not mask else {i[nominal.PEND_STAMP]: [
            (f[nominal.PEND_THETA], '') if mask & 1 else None,
            (f[nominal.PEND_OMEGA], '') if mask & 2 else None,
            (f[nominal.PEND_P], '') if mask & 4 else None, None, None, bin(mask).count('1')]}
        self._last_ns, self._last_now_s = i[nominal.LAST_NS], f[nominal.LAST_NOW]
        self._diffs = self._ndiffs.tolist()
        self._n_diffs = i[nominal.N_DIFFS]
        if i[nominal.HAS_MEASURED]:
            self.measured_period_s = f[nominal.MEASURED]
        self.axis_time_s = f[nominal.AXIS_TIME]
        self._held = ((True, i[nominal.HELD_STAMP], f[nominal.HELD_THETA],
                       f[nominal.HELD_OMEGA], f[nominal.HELD_P], None, '')
                      if i[nominal.HELD] else None)
        self.skipped, self._skipping = i[nominal.SKIPPED], i[nominal.SKIPPING]
        self.last_skipped = i[nominal.LAST_SKIPPED]
        self._cycling = bool(i[nominal.CYCLING])
        self.last_overrun = bool(i[nominal.LAST_OVERRUN])
        self.overruns, self.longest_overrun = i[nominal.OVERRUNS], i[nominal.LONGEST]
        self.samples, self.k, self.steps = i[nominal.SAMPLES], i[nominal.K], i[nominal.STEPS]
        self.nominal_answers = i[nominal.ANSWERED]
        sup = self.supervisor
        sup._last_sample_s = f[nominal.LAST_SAMPLE_S]
        if i[nominal.HAS_ERROR_T]:
            sup._error_t_s = f[nominal.ERROR_T]
        self.valve.last_v = f[nominal.VALVE_LAST]
        self._ntable = self._no_table


def _number(entry: tuple | None) -> float:
    if entry is None or entry[0] is None:
        return math.nan
    return entry[0]


def _ns_text(ns: int) -> str:
    return f'{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} s'


__all__ = ['Axis', 'ControllerNodeOptions', 'LoopStats', 'Hold', 'ValveAdapter', 'STATE_NAMES',
           'I_FAULT', 'ANGLE', 'VELOCITY', 'PRESSURE', 'PRESSURE_A', 'PRESSURE_B',
           'CHANNEL_TOPICS']
