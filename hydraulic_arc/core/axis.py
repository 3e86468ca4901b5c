"""The axis core: what the controller does with each sample, without ROS.

One :class:`Axis` is one hydraulic rotary axis under control. The node (and ``replay``, and
the tests) feed it sensor values with their stamps and a steady-clock time; per complete
sample it answers with one command and one ``controller_state`` row. The parts, each with
one job:

1. :class:`~hydraulic_arc.core.sample_join.SampleJoin` joins the sensor values into a
   sample (equal stamps, or the newest within ``max_stamp_skew_s``);
2. :class:`~hydraulic_arc.core.stamp_monitor.StampMonitor` judges the sample's stamp
   (plausibility, spacing against T_s) and keeps the axis time;
3. :class:`~hydraulic_arc.core.cycle.Backlog` holds only the newest sample of a backlog
   (the node feeds it with ``defer=True``; :meth:`Axis.answer_newest` answers it);
4. :class:`~hydraulic_arc.core.safety.SafetySupervisor` decides whether the sample may be
   used (plausibility, age, following error, soft limits) and latches faults;
5. :class:`~hydraulic_arc.core.reference.ReferenceSchedule` gives (y_d, ẏ_d, ÿ_d);
6. :class:`~hydraulic_arc.core.controllers.Controller` runs the control law;
7. :class:`~hydraulic_arc.core.valve.ValveAdapter` makes the value sent;
8. :class:`~hydraulic_arc.core.loop_stats.LoopStats` counts the answers;
9. :class:`~hydraulic_arc.core.fault_history.FaultHistory` keeps the last faults, each with
   the latest sample answered and the command in effect when it latched.

The whole decision for a sample is :meth:`Axis._answer`. During the open-loop
``excite_valve`` the row is :meth:`ValveExcitation.internals`' (y_d = θ_0, ẏ_d = ÿ_d = 0,
e = θ − θ_0, p = θ̇ + e, ``u_unsaturated`` the PRBS bit, u the command sent) and every
internal of the law (estimates, filters, robust and adaptive terms) is NaN.

Times: ``now_s`` is a steady (monotonic) clock in seconds; the following-error window and
the command ramp run on the stamp monitor's axis time.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from hydraulic_arc.core.controllers import I_E, I_U, I_YD, I_YD1, I_YD2, INTERNALS, Controller
from hydraulic_arc.core.cycle import Backlog
from hydraulic_arc.core.fault_history import FaultHistory
from hydraulic_arc.core.loop_stats import LoopStats
from hydraulic_arc.core.params import ControllerParams, Params, ScenarioParams, spec
from hydraulic_arc.core.reference import REFERENCE_CHUNK, Hold, ReferenceSchedule
from hydraulic_arc.core.safety import OK, WARN, Fault, SafetyParams, SafetySupervisor, \
    fault_names
from hydraulic_arc.core.sample_join import ANGLE, CHANNEL_TOPICS, PRESSURE, PRESSURE_A, \
    PRESSURE_B, VELOCITY, Sample, SampleJoin, channels_of
from hydraulic_arc.core.stamp_monitor import StampMonitor
from hydraulic_arc.core.valve import ValveAdapter, parse_flow_table
from hydraulic_arc.core.velocity import VelocityEstimator

#: Names of controller_state: the internals, then the fault bits (hydraulic_arc.core.safety.Fault).
STATE_NAMES = (*INTERNALS, 'fault')
I_FAULT = len(INTERNALS)

_NAN_ROW = np.full(len(STATE_NAMES), math.nan)


@dataclasses.dataclass(frozen=True)
class AxisOptions(Params):
    """What the axis core needs besides ``control.*`` and ``safety.*``."""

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
    valve_offset: float = spec(0.0, '', 'Added to the value sent (null bias, in the output '
                               'unit): the valve\'s zero offset, also of the dead-band '
                               'compensation; sent on every stop.', -1e3, 1e3)
    valve_scale: float = spec(1.0, '', 'Output units per volt of command (1: volts; e.g. '
                              '1.0 mA/V for a ±10 mA valve).', 1e-6, 1e3)
    valve_invert: bool = spec(False, '', 'Send −u: a valve wired the other way round.')
    valve_slew_v_per_s: float = spec(0.0, 'V/s', 'Slew limit of the command; 0: none (a '
                                     'stop is never slewed).', 0.0, 1e9)
    valve_deadband_pos_v: float = spec(
        0.0, 'V', 'Dead-band compensation: volts added to a command above '
        'valve_deadband_threshold_v (after the flow table); 0: none.', 0.0, 100.0)
    valve_deadband_neg_v: float = spec(
        0.0, 'V', 'Dead-band compensation: volts subtracted from a command below '
        '−valve_deadband_threshold_v; 0: none.', 0.0, 100.0)
    valve_deadband_threshold_v: float = spec(
        0.0, 'V', 'Dead-band compensation: a command within ± this sends the offset (0 V); '
        'beyond it the steps apply.', 0.0, 100.0)
    valve_flow_table: str = spec(
        '', '', 'Flow-linearising table, JSON [[command, output], ...] in volts: piecewise '
        'linear, both columns increasing, 0 mapped to 0; empty: none. The compensated '
        'command is clamped to ±control.command_limit_v.')

    def validate(self) -> None:
        parse_flow_table(self.valve_flow_table)


class Axis:
    """One axis: join samples, check stamps, schedule the reference, control, supervise.

    :param control: gains and design model.
    :param safety: limits of the supervisor.
    :param options: the axis options (reference mode, sources, adapter, target limits).
    :param scenario: the scenario of :meth:`start_scenario`; None: none available.

    After :meth:`feed`, :meth:`answer_newest` or :meth:`step` returned True, the answer is
    :attr:`command_v` (volts, limited), :attr:`valve_value` (what goes on the wire),
    :attr:`state` (the row of :data:`STATE_NAMES`) and :attr:`stamp_ns`; :attr:`k` is the
    sample index since the reference started (-1 before).
    """

    def __init__(self, control: ControllerParams, safety: SafetyParams,
                 options: AxisOptions | None = None,
                 scenario: ScenarioParams | None = None) -> None:
        options = options or AxisOptions()
        self.options = options
        self.control = control
        self.state = np.full(len(STATE_NAMES), math.nan)
        # The law writes its internals straight into the state row: no copy per sample.
        self.controller = Controller(control, internals=self.state[:I_FAULT])
        self.supervisor = SafetySupervisor(safety, control.supply_pressure_pa,
                                           control.command_limit_v)
        self.join = SampleJoin(channels_of(options.velocity_source, options.pressure_source),
                               options.max_stamp_skew_s)
        self.stamps = StampMonitor(self.supervisor, control.sample_period_s)
        self.backlog = Backlog()
        self.reference = ReferenceSchedule(control, safety, options, scenario)
        self.velocity = (VelocityEstimator(options.velocity_filter, options.velocity_filter_hz)
                         if options.velocity_source == 'estimate' else None)
        self.valve = ValveAdapter(options, control.command_limit_v)
        self.stats = LoopStats()
        self.history = FaultHistory()
        self.supervisor.on_latch = self._on_latch
        self._sample: Sample | None = None     # the latest sample answered
        self.active = False
        self.command_v = 0.0
        self.valve_value = self.valve.offset
        self.stamp_ns = 0
        self.samples = 0          # complete samples with a stamp judged
        self.steps = 0            # control-law steps
        self._dropped = 0         # samples with a stamp already taken or out of order
        #: A scenario's table was built in the latest answer (the cycle spent time on it).
        self.reference_started = False
        self._resync()

    # -- parts and parameters ----------------------------------------------------------
    @property
    def scenario(self) -> ScenarioParams | None:
        """The scenario of :meth:`start_scenario`."""
        return self.reference.scenario

    @scenario.setter
    def scenario(self, scenario: ScenarioParams | None) -> None:
        self.reference.scenario = scenario

    @property
    def channels(self) -> tuple[int, ...]:
        """The channels a sample needs (:data:`ANGLE`, :data:`VELOCITY`, ...)."""
        return self.join.channels

    @property
    def topics_needed(self) -> list[str]:
        """Return the topic names (relative) of the channels a sample needs."""
        return [CHANNEL_TOPICS[c] for c in self.channels]

    @property
    def period_ns(self) -> int:
        """T_s in ns."""
        return self.stamps.period_ns

    def set_params(self, control: ControllerParams | None = None,
                   safety: SafetyParams | None = None,
                   options: AxisOptions | None = None) -> None:
        """Use new parameters from the next sample on (validated by the caller).

        :raises ValueError: for a control law change (not possible at run time).
        """
        if control is not None and control is not self.control:
            self.controller.set_params(control)
            self.control = control
        if options is not None:
            self.options = options
            self.join.set_skew(options.max_stamp_skew_s)
        self.valve.configure(self.options, self.control.command_limit_v)
        self.supervisor.set_limits(safety, self.control.supply_pressure_pa,
                                   self.control.command_limit_v)
        self.stamps.configure(self.control.sample_period_s, self.supervisor.params)
        self.reference.configure(self.control, self.supervisor.params, self.options)

    # -- lifecycle ---------------------------------------------------------------------
    def activate(self) -> None:
        """Start a fresh run: initial estimates, faults cleared, reference on next sample."""
        self.controller.reset()
        if self.supervisor.latched:
            self.history.cleared('activate')
        self.supervisor.arm()
        self.stats.reset()
        self._resync()
        self.reference.restart(hold=self.options.reference_mode == 'hold')
        self.active = True

    def deactivate(self) -> float:
        """Stop controlling; return the value of 0 V to send."""
        self.active = False
        return self.stop()

    def stop(self) -> float:
        """Set the answer to 0 V and return the value to send."""
        self.command_v = 0.0
        self.valve_value = self.valve.stop()
        return self.valve_value

    @property
    def enabled(self) -> bool:
        """Return True while active and unfaulted (the ``valve_enable`` output)."""
        return self.active and not self.supervisor.latched

    def _resync(self) -> None:
        """Forget the stream: the next sample's stamp is taken as it comes."""
        self.stamps.resync()
        self.join.clear()
        self.backlog.resync()
        if self.velocity is not None:
            self.velocity.reset()
        self.reference_started = False

    def _restart_reference(self, hold: bool = True) -> None:
        self.reference.restart(hold)
        self.stats.restart_index()

    # -- input ---------------------------------------------------------------------------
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
        return self.feed_message(stamp_ns, ((channel, value),), now_s, missing, defer)

    def feed_message(self, stamp_ns: int | None, values: tuple, now_s: float,
                     missing: str = '', defer: bool = False) -> bool:
        """Take the values of one message, ``((channel, value), ...)``, as :meth:`feed` does
        one by one (a JointState with the angle and the velocity: two channels)."""
        join = self.join
        if stamp_ns is None or join.skew_ns:
            return self._feed_unjoined(stamp_ns, values, now_s, missing, defer)
        stamps = self.stamps
        last = stamps.last_ns
        if last is not None and last - stamp_ns > stamps.window_ns:
            for channel, _ in values:
                if channel in join.channels:
                    stamps.check_arrival(CHANNEL_TOPICS[channel], stamp_ns)
                    break
        sample = join.by_stamp(stamp_ns, values, missing, last)
        if sample is None:
            return False
        return self._take(sample, now_s, defer)

    def _feed_unjoined(self, stamp_ns: int | None, values: tuple, now_s: float,
                       missing: str, defer: bool) -> bool:
        """The values of a message with an invalid stamp, or joined by the stamp skew."""
        join = self.join
        answered = False
        for channel, value in values:
            if not join.arrived(channel, stamp_ns):
                continue
            sample = (join.with_invalid_stamp(channel, value, missing) if stamp_ns is None
                      else join.by_skew(channel, stamp_ns, value, missing))
            if sample is not None and self._take(sample, now_s, defer):
                answered = True
        return answered

    def _take(self, sample: tuple, now_s: float, defer: bool) -> bool:
        """Hold a completed sample (``defer``) or answer it now."""
        if self.velocity is not None:
            stamp_ns, theta, _, p_l, chambers, missing = sample
            sample = (stamp_ns, theta, self.velocity.estimate(stamp_ns, theta), p_l, chambers,
                      missing)
        if defer:
            self._hold(sample, now_s)
            return False
        return self._step(sample, now_s, None, None)

    def _hold(self, sample: Sample, now_s: float) -> None:
        """Judge a completed sample's stamp and hold it as the newest."""
        verdict = self.stamps.check(sample[0], now_s, self.backlog.cycling)
        if verdict is None:
            self._dropped += 1
            return
        self.backlog.hold((verdict, sample))

    @property
    def holds_sample(self) -> bool:
        """A sample completed by ``feed(..., defer=True)`` waits for :meth:`answer_newest`."""
        return self.backlog.held is not None

    # -- answers -------------------------------------------------------------------------
    def answer_newest(self, now_s: float, wall_ns: int | None = None) -> bool:
        """Answer the newest sample held by ``feed(..., defer=True)``; False when none.

        The samples skipped since the last answer make this answer an overrun (counted);
        skipping for more than ``safety.max_overrun_s`` (samples × T_s) latches ``OVERRUN``.

        :param wall_ns: the system time now (ns) where the stamps are wall stamps of this
            host's clock (or a synchronised one): the sample's age is checked against
            ``safety.max_sample_age_s``; None: no age check (simulated time).
        """
        held = self.backlog.take()
        if held is None:
            return False
        if self.backlog.last_overrun:
            self._judge_overrun(self.backlog.last_skipped, 'samples', 'skipped in a row '
                                'before this answer')
        verdict, sample = held
        return self._answer(verdict, sample, now_s, None, wall_ns)

    def _judge_overrun(self, skipped: int, what: str, how: str) -> bool:
        """Latch ``OVERRUN`` when ``skipped`` periods exceed ``safety.max_overrun_s``."""
        limit_s = self.supervisor.params.max_overrun_s
        period_s = self.control.sample_period_s
        if limit_s <= 0.0 or skipped * period_s <= limit_s:
            return False
        self.supervisor.latch(
            Fault.OVERRUN, f'overrun: {skipped} {what} ({skipped * period_s * 1e3:.4g} ms) '
            f'{how} (max_overrun_s {limit_s * 1e3:g} ms)')
        return True

    def cycle_overrun(self, missed: int) -> bool:
        """Count a cycle of the in-process loop whose work passed ``missed`` deadlines.

        The same policy as a backlog's skipped samples: counted as an overrun, and more
        than ``safety.max_overrun_s`` of missed periods in one go latch ``OVERRUN``.

        :return: True when the answer became 0 V (send it now).
        """
        backlog = self.backlog
        backlog.overruns += 1
        backlog.skipped += missed
        backlog.longest_overrun = max(backlog.longest_overrun, missed)
        if not self.active or self.supervisor.fault_code & Fault.OVERRUN:
            return False
        if self._judge_overrun(missed, 'cycles', 'missed by one cycle of the control loop'):
            self.stop()
            self.state[I_U] = 0.0
            self.state[I_FAULT] = self.supervisor.fault_code
            return True
        return False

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
        return self._step(Sample(stamp_ns, theta, omega, p_l, chambers, missing), now_s,
                          reference, wall_ns)

    def _step(self, sample: Sample, now_s: float,
              reference: tuple[float, float, float] | None, wall_ns: int | None) -> bool:
        verdict = self.stamps.check(sample[0], now_s, self.backlog.cycling)
        if verdict is None:
            self._dropped += 1
            return False
        self.backlog.answered_now()
        return self._answer(verdict, sample, now_s, reference, wall_ns)

    def _answer(self, stamp_ok: bool, sample: Sample, now_s: float,
                reference: tuple[float, float, float] | None, wall_ns: int | None) -> bool:
        """The decision for one sample whose stamp was judged: the command and the row."""
        sup = self.supervisor
        self._sample = sample
        stamp_ns, theta, omega, p_l, chambers, missing = sample
        self.samples += 1
        self.stamp_ns = stamp_ns if stamp_ns is not None and stamp_ns >= 0 else 0
        if wall_ns is not None and stamp_ok:
            sup.check_age((wall_ns - stamp_ns) * 1e-9)
        usable = sup.check_sample(theta, omega, p_l, now_s, chambers, missing,
                                  self.stamps.axis_time_s) and stamp_ok
        if not self.active or not stamp_ok:
            return self._answer_zero(math.nan, math.nan, math.nan)
        schedule = self.reference
        if schedule.waiting:
            if not usable:
                return self._answer_zero(math.nan, math.nan, math.nan)
            self._start_reference(stamp_ns, theta, omega)
        k, dt_s = schedule.advance(stamp_ns, theta)
        yd, yd1, yd2 = schedule.at(k) if reference is None else reference
        if not usable:
            return self._answer_zero(yd, yd1, yd2)
        state = self.state
        excitation = schedule.excitation
        if excitation is None:
            # Writes the internals into state[:I_FAULT] (the controller's view of the row).
            u_law = self.controller.step(theta, omega, p_l, yd, yd1, yd2)
            error = state.item(I_E)
        else:
            u_law = excitation.bounced(k * self.control.sample_period_s, theta)
            state[:I_FAULT] = math.nan
            # No reference is tracked: the guard is the excursion beyond the window.
            error = max(abs(theta - excitation.operating_point_rad)
                        - schedule.scenario.amplitude_rad, 0.0)
        axis_time_s = self.stamps.axis_time_s
        sup.check_following_error(error, axis_time_s)
        u = sup.limit_command(u_law, theta, self._ramp_limit(axis_time_s), p_l)
        self.steps += 1
        if excitation is not None:
            excitation.internals(state, theta, omega, u_law, u)
        state[I_U] = u
        state[I_FAULT] = sup.fault_code
        self.command_v = u
        self.valve_value = self.valve.stop() if sup.latched else self.valve.value(u, dt_s)
        return True

    def _ramp_limit(self, axis_time_s: float) -> float | None:
        """The command limit of the ramp after activation and reset; None: ramped up."""
        ramp_s = self.supervisor.params.command_ramp_s
        elapsed = axis_time_s - self.reference.ramp_from_s
        if ramp_s <= 0.0 or elapsed >= ramp_s:
            return None
        return self.control.command_limit_v * max(elapsed, 0.0) / ramp_s

    def _answer_zero(self, yd: float, yd1: float, yd2: float) -> bool:
        state = self.state
        state[:] = _NAN_ROW
        state[I_YD], state[I_YD1], state[I_YD2] = yd, yd1, yd2
        state[I_U] = 0.0
        state[I_FAULT] = self.supervisor.fault_code
        self.stop()
        return True

    def _start_reference(self, stamp_ns: int, theta: float, omega: float) -> None:
        self.stats.restart_index()
        if self.reference.start(stamp_ns, theta, omega, self.stamps.axis_time_s):
            # The scenario's table was built in this answer: the samples skipped meanwhile
            # and the watchdog's late tick are that start, not a lost cycle.
            self.backlog.cycling = False
            self.reference_started = True

    def confirm_fresh(self, wall_ns: int) -> bool:
        """Check the answered sample's age once more just before its command goes out.

        The age check of :meth:`answer_newest` runs before the control law; a stall of
        this process between it and the publish call would send a command from a sample
        that is stale by then. Here, past ``safety.max_sample_age_s``, ``SAMPLE_STALE``
        latches and the answer becomes 0 V (command, valve value and state row).

        :return: True when the answer may go out as it is.
        """
        if self.stamp_ns <= 0 or self.supervisor.check_age((wall_ns - self.stamp_ns) * 1e-9):
            return True
        self.stop()
        self.state[I_U] = 0.0
        self.state[I_FAULT] = self.supervisor.fault_code
        return False

    def count_answer(self, latency_ns: int, compute_ns: int, late: bool) -> None:
        """Count the latest answer in :attr:`stats` (skipped: what it superseded)."""
        backlog = self.backlog
        self.stats.count(self.reference.k, latency_ns, compute_ns, late,
                         backlog.last_skipped, backlog.last_overrun)

    # -- commands ------------------------------------------------------------------------
    def set_target(self, target_rad: float) -> tuple[bool, str]:
        """Plan a jerk-limited move from the current reference state to ``target_rad``."""
        if not self.active or self.supervisor.latched:
            return False, 'target_angle ignored: not active and unfaulted with a sample yet'
        return self.reference.set_target(target_rad)

    def start_scenario(self) -> tuple[bool, str]:
        """Start the scenario at the next usable sample from the measured state (23)."""
        if self.scenario is not None and (not self.active or self.supervisor.latched):
            return False, 'not active and unfaulted'
        return self.reference.start_scenario()

    # -- watchdog, faults, graph ---------------------------------------------------------
    def tick(self, now_s: float) -> bool:
        """Check the sensor timeout; return True when the valve must be sent 0 V now."""
        if self.active and self.supervisor.check_timeout(now_s):
            self.stop()
            return True
        return False

    def process_stalled(self, stall_s: float) -> bool:
        """Latch ``OVERRUN`` when this process did not run for more than ``max_overrun_s``.

        The controller's own cycle stopped (SIGSTOP, a starved or swapped-out process) while
        the driver kept publishing: the valve held the last command meanwhile. The newest
        sample after the stall may be fresh, so neither the age check nor the skipped count
        sees it (DDS keeps only the writer's history of what came meanwhile).

        :param stall_s: how long the process did not run.
        :return: True when 0 V must be sent now.
        """
        limit_s = self.supervisor.params.max_overrun_s
        if (not self.active or not self.backlog.cycling or limit_s <= 0.0
                or stall_s <= limit_s or self.supervisor.latched):
            # Before the first answer since (re)synchronisation there is no cycle to overrun
            # (configure and activate block the thread before the node spins).
            return False
        self.backlog.overruns += 1
        self.supervisor.latch(Fault.OVERRUN,
                              f'overrun: the controller process did not run for '
                              f'{stall_s * 1e3:.0f} ms (max_overrun_s {limit_s * 1e3:g} ms)')
        self.stop()
        return True

    def reset_fault(self, now_s: float) -> tuple[bool, str]:
        """Clear latched faults once their cause is gone; hold, re-synchronise, ramp again."""
        sup = self.supervisor
        had_fault = sup.faulted
        ok, message = sup.reset(now_s)
        if ok and had_fault:
            self.history.cleared('reset_fault')
            self._resync()
            self._restart_reference()     # hold the measured angle at the next sample
            if sup.params.reset_estimates_on_fault_reset:
                self.controller.reset()
                message += '; estimates reset'
            else:
                message += '; estimates kept'
        return ok, message

    def foreign_commanders(self, names: list[str]) -> None:
        """Latch ``FOREIGN_COMMANDER`` while other publishers on the command topic exist."""
        cause = (f"another publisher on the valve command topic: {', '.join(names)}"
                 if names else '')
        was = self.supervisor.faulted
        self.supervisor.hold_cause(Fault.FOREIGN_COMMANDER, cause)
        if cause and not was:
            self.stop()

    def _on_latch(self, bits: int, reason: str) -> None:
        """Record newly latched bits with the latest sample and the command before the 0 V."""
        self.history.record(bits, reason, self._sample, self.command_v)

    # -- status ----------------------------------------------------------------------------
    def status(self, lifecycle: str) -> tuple[int, str]:
        """Return the diagnostic level and message for this lifecycle state."""
        level, message = self.supervisor.status()
        if lifecycle != 'active':
            return ((OK, f'{lifecycle}: valve held at 0 V') if level == OK else (level, message))
        if self.reference.start_ns is None and level == OK:
            return WARN, f'active, waiting for a complete sensor sample: {self.waiting_for()}'
        return level, message

    def waiting_for(self) -> str:
        """Say which needed topics have not delivered, and the stamp skew seen."""
        return self.join.waiting_for(self.options.max_stamp_skew_s)

    def values(self) -> dict:
        """Return the key values of /diagnostics."""
        sup, backlog, stamps = self.supervisor, self.backlog, self.stamps
        return {'controller': self.control.controller, 'fault': fault_names(sup.fault_code),
                'fault_code': sup.fault_code, 'command_v': self.command_v,
                'valve_value': self.valve_value, 'valve_enable': self.enabled,
                'samples': self.samples, 'steps': self.steps,
                'dropped_samples': self.dropped,
                'skipped_samples': backlog.skipped, 'overruns': backlog.overruns,
                'longest_overrun_samples': backlog.longest_overrun,
                'reference': 'hold' if self.reference.hold else 'moving',
                'measured_sample_period_s': (math.nan if stamps.measured_period_s is None
                                             else stamps.measured_period_s),
                'last_stamp_ns': stamps.last_ns if stamps.last_ns is not None else -1,
                'faults_total': self.history.total,
                'fault_history': self.history.compact()}

    @property
    def last_sample(self) -> Sample | None:
        """The latest sample answered: (stamp_ns, θ, θ̇, P_L, (P_A, P_B) or None, missing)."""
        return self._sample

    # -- counts of the parts, by their old names ------------------------------------------
    @property
    def dropped(self) -> int:
        """Values and samples not answered: re-sends of a sample taken, and samples stamped
        at or before the last one."""
        return self._dropped + self.join.duplicates

    k = property(lambda self: self.reference.k, doc='Sample index of the last answer.')
    skipped = property(lambda self: self.backlog.skipped, doc='Samples superseded.')
    overruns = property(lambda self: self.backlog.overruns, doc='Answers after skips.')
    longest_overrun = property(lambda self: self.backlog.longest_overrun,
                               doc='Most samples skipped in a row.')
    last_skipped = property(lambda self: self.backlog.last_skipped,
                            doc='Samples skipped before the latest answer.')
    last_overrun = property(lambda self: self.backlog.last_overrun,
                            doc='The latest answer came after skipped samples.')
    received = property(lambda self: self.join.received, doc='Messages per channel.')
    latest_stamps = property(lambda self: self.join.latest_stamps,
                             doc='The latest stamp per channel.')
    measured_period_s = property(lambda self: self.stamps.measured_period_s,
                                 doc='The measured stamp spacing (s); None before.')
    axis_time_s = property(lambda self: self.stamps.axis_time_s, doc='The axis time (s).')


__all__ = ['Axis', 'AxisOptions', 'LoopStats', 'Hold', 'ValveAdapter', 'STATE_NAMES',
           'I_FAULT', 'ANGLE', 'VELOCITY', 'PRESSURE', 'PRESSURE_A', 'PRESSURE_B',
           'CHANNEL_TOPICS', 'REFERENCE_CHUNK']
