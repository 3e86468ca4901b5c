"""The safety supervisor of the controller node: plain Python, no ROS, unit-testable.

The supervisor sits between the sensors, the control law and the valve. It decides whether
a sample may be used, whether the axis is in a fault, and what command may leave the node:

- every command is finite and within ±``command_limit_v`` (NaN becomes 0 V);
- a sample with a non-finite or implausible value (angle outside
  [``angle_min_rad``, ``angle_max_rad``], |θ̇| > ``velocity_limit_rad_s``, |P_L| > P_s) is not
  used: 0 V and the latched fault ``SENSOR_IMPLAUSIBLE``;
- no complete sample for ``sensor_timeout_s`` (once the first sample has come) gives 0 V and
  the latched fault ``SENSOR_TIMEOUT``;
- |e| > ``following_error_limit_rad`` for a total of ``following_error_delay_s`` within the
  last ``following_error_window_s`` gives 0 V and the latched fault ``FOLLOWING_ERROR``: a
  time-above-limit count over a sliding window, as industrial drives monitor a following
  error, so that an axis oscillating around its reference trips too (a timer that restarted
  on every dip below the limit never would). Time is the axis time of
  :class:`hydraulic_arc.core.axis.Axis`, max(stamp time, steady time) since the stream was
  synchronised, which neither a stalled stamp clock nor a stalled steady clock can stop;
- measured chamber pressures outside [0, P_s + ``pressure_margin_pa``] are implausible;
- the supervisor can latch faults the axis core detects (stamps, the sample period, a second
  commander, a missing joint): :meth:`SafetySupervisor.latch` with the cause, and
  :meth:`SafetySupervisor.hold_cause` to refuse a reset while such a cause lasts;
- past a soft angle limit, a command that would drive further out is cut to 0 V (not
  latched: the axis may always be driven back; ``SOFT_LIMIT`` is set while it acts);
- a sample older than ``max_sample_age_s`` when it is answered (:meth:`check_age`, wall
  stamps only) gives 0 V and the latched fault ``SAMPLE_STALE``: never a command computed
  from old data; the axis core latches ``OVERRUN`` when it had to skip samples for longer
  than ``max_overrun_s`` (it answers only the newest complete sample);
- a plausible sample with |θ̇| > ``overspeed_rad_s`` gives 0 V and the latched fault
  ``OVERSPEED`` (a speed the axis must not reach; ``velocity_limit_rad_s`` above it is the
  speed no sensor reading can be believed at, ``SENSOR_IMPLAUSIBLE``);
- near ``pressure_limit_pos_pa`` (``pressure_limit_neg_pa`` for a negative P_L) the part of
  the command that would raise |P_L| further ramps down to 0 V over
  ``pressure_limit_band_pa`` (not latched, never a jump: :meth:`limit_command`); |P_L|
  above ``pressure_fault_pa`` for ``pressure_fault_delay_s`` (axis time) gives 0 V and the
  latched fault ``PRESSURE_LIMIT``.

Latched faults clear only through :meth:`SafetySupervisor.reset` (the node's
``~/reset_fault`` service, or a lifecycle deactivate/activate), and only once their cause is
gone: the latest sample is fresh, plausible, below the overspeed and below
``pressure_fault_pa``. A following error has no lasting cause of its own: the node restarts
the reference from the measured state on a reset.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import math
from typing import NamedTuple

from hydraulic_arc.core.params import ConfigError, Params, spec


class Fault(enum.IntFlag):
    """Fault bits, published as the ``fault`` entry of ``controller_state``."""

    NONE = 0
    SENSOR_TIMEOUT = 1       #: latched: no complete sample within sensor_timeout_s
    SENSOR_IMPLAUSIBLE = 2   #: latched: a non-finite or out-of-range measurement
    FOLLOWING_ERROR = 4      #: latched: |e| above its limit for longer than the delay
    SOFT_LIMIT = 8           #: not latched: a command towards a soft limit was cut
    STAMP_IMPLAUSIBLE = 16   #: latched: a stamp far from the expected next sample, or invalid
    SAMPLE_PERIOD_MISMATCH = 32  #: latched: the stamps' spacing is not the sample period
    FOREIGN_COMMANDER = 64   #: latched: another publisher on the valve command topic
    JOINT_MISSING = 128      #: latched: the configured joint is not in the JointState
    SAMPLE_STALE = 256       #: latched: the sample to answer was older than max_sample_age_s
    OVERRUN = 512            #: latched: the controller skipped samples for max_overrun_s
    OVERSPEED = 1024         #: latched: |θ̇| above safety.overspeed_rad_s
    PRESSURE_LIMIT = 2048    #: latched: |P_L| above its hard limit for the set delay
    HARDWARE_ERROR = 4096    #: latched: the hardware interface raised (in-process loop)


_NONE = Fault.NONE

LATCHING = (Fault.SENSOR_TIMEOUT | Fault.SENSOR_IMPLAUSIBLE | Fault.FOLLOWING_ERROR
            | Fault.STAMP_IMPLAUSIBLE | Fault.SAMPLE_PERIOD_MISMATCH | Fault.FOREIGN_COMMANDER
            | Fault.JOINT_MISSING | Fault.SAMPLE_STALE | Fault.OVERRUN | Fault.OVERSPEED
            | Fault.PRESSURE_LIMIT | Fault.HARDWARE_ERROR)

class FaultHelp(NamedTuple):
    """What a fault bit means at the rig: the fault reference of the manual is built from it."""

    cause: str        #: what latches it on a rig
    check: str        #: what to look at
    clears: str       #: how it clears
    parameters: str   #: the parameters that set it, comma-separated


#: Cause, check, clearing and parameters of every fault bit (docs/faults.md is generated from
#: this table; test/test_docs.py checks that every bit of :class:`Fault` has its entry).
FAULT_HELP: dict[Fault, FaultHelp] = {
    Fault.SENSOR_TIMEOUT: FaultHelp(
        'No complete sample (every input topic with one stamp) reached the controller for '
        '`safety.sensor_timeout_s` on the steady clock while active: the driver stopped or '
        'stalled, a cable or network link dropped, or one input topic went silent.',
        '`ros2 topic hz` on every input topic; `/diagnostics` names the topics that have not '
        'delivered and the stamp skew seen; the driver\'s own log.',
        '`~/reset_fault` once a fresh, plausible sample has arrived (refused while the latest '
        'sample is older than the timeout); or deactivate/activate.',
        'safety.sensor_timeout_s'),
    Fault.SENSOR_IMPLAUSIBLE: FaultHelp(
        'A measurement that cannot be believed: not finite, the angle outside '
        '[`safety.angle_min_rad`, `safety.angle_max_rad`], |θ̇| above '
        '`safety.velocity_limit_rad_s`, |P_L| above the supply pressure, or a chamber pressure '
        'outside [0, P_s + `safety.pressure_margin_pa`]. On a rig: a sensor fault, a wrong '
        'unit (bar for Pa, degrees for rad) or scaling in the driver, an encoder that wrapped.',
        'The fault reason on `/diagnostics` names the value and its range; compare with '
        '`ros2 topic echo` of the input; check the driver\'s units (SI: rad, rad/s, Pa).',
        '`~/reset_fault` once the latest sample is plausible; or deactivate/activate.',
        'safety.angle_min_rad, safety.angle_max_rad, safety.velocity_limit_rad_s, '
        'safety.pressure_margin_pa, control.supply_pressure_pa'),
    Fault.FOLLOWING_ERROR: FaultHelp(
        '|e| = |θ − y_d| stayed above `safety.following_error_limit_rad` for a total of '
        '`safety.following_error_delay_s` within `safety.following_error_window_s`: the axis '
        'cannot follow (blocked, at a stop, supply pressure low, valve not enabled), the sign '
        'is wrong, the gains do not suit the plant, or a trajectory asks for more than the '
        'axis can do.',
        'The sign check of the bring-up; supply pressure; the driver gates the amplifier on '
        '`valve_enable`; `controller_state` (e, u, u_unsaturated) in the bag: a saturated u '
        'means the move is too fast for the axis.',
        '`~/reset_fault` (it has no lasting cause: the reference then holds the measured '
        'angle); or deactivate/activate.',
        'safety.following_error_limit_rad, safety.following_error_delay_s, '
        'safety.following_error_window_s'),
    Fault.SOFT_LIMIT: FaultHelp(
        'The angle is past a soft limit and the command would drive it further out: that '
        'command is cut to 0 V. Not latched: a command back into the range passes.',
        'The target or scenario amplitude against the soft limits; `/diagnostics` shows WARN '
        'while it acts.',
        'By itself, as soon as the command points back into the range or the angle is '
        'inside the limits again.',
        'safety.soft_angle_min_rad, safety.soft_angle_max_rad'),
    Fault.STAMP_IMPLAUSIBLE: FaultHelp(
        'A sample stamped further ahead of the expected next stamp than '
        '`safety.stamp_window_s`, further back than that window, invalid (`nanosec` ≥ 10⁹), '
        'or `safety.max_stamps_behind` samples in a row stamped before the last one: a clock '
        'step on the driver\'s host (NTP slewing, a reboot), a driver that stamps with '
        'receive time from several threads, or a replayed stream.',
        '`/diagnostics` gives both stamps; `ros2 topic echo --field header.stamp` on the '
        'inputs; the driver\'s clock source (PTP, not NTP, across hosts).',
        '`~/reset_fault` (re-synchronises to the stream); or deactivate/activate.',
        'safety.stamp_window_s, safety.max_stamps_behind'),
    Fault.SAMPLE_PERIOD_MISMATCH: FaultHelp(
        'The median of 64 stamp differences differs from `control.sample_period_s` by more '
        'than `safety.sample_period_tolerance`: the driver runs at another rate than the '
        'launch file\'s `sample_period_s`, its stamps do not advance, or it falls behind and '
        'publishes fewer samples than its period (an overloaded driver).',
        '`ros2 topic hz` on the joint state against 1/`sample_period_s`; '
        '`ros2 param get /axis/controller_node control.sample_period_s`; the fault reason '
        'names both periods.',
        '`~/reset_fault` after the rate is fixed (the next 64 samples are judged again); a '
        'wrong `sample_period_s` needs a restart of the launch with the right one.',
        'control.sample_period_s, safety.sample_period_tolerance'),
    Fault.FOREIGN_COMMANDER: FaultHelp(
        'Another publisher on the controller\'s valve command topic (checked every 0.5 s): a '
        'second controller, a `ros2 topic pub` left running, a driver\'s own test tool, or a '
        'second controller of the same name on the domain.',
        '`ros2 topic info -v` on the command topic lists the publishers; `/diagnostics` '
        'names the node.',
        '`~/reset_fault` once the other publisher is gone (refused while it is there).',
        ''),
    Fault.JOINT_MISSING: FaultHelp(
        'The JointState has no entry named `joint_name`: a typo, the driver publishes '
        'another joint set, or a different message arrives on the topic.',
        '`ros2 topic echo --once` of the joint state: the `name` array against '
        '`joint_name`.',
        '`~/reset_fault` once a message with the joint has arrived (refused while it is '
        'absent); a wrong `joint_name` (read-only) needs a restart.',
        'joint_name'),
    Fault.SAMPLE_STALE: FaultHelp(
        'The sample about to be answered (or its command about to be published) is older '
        'than `safety.max_sample_age_s`: system time now minus the header stamp. The '
        'controller process was starved or stopped, DDS delivered late, or the driver\'s '
        'clock is not this host\'s (an age of seconds: an unsynchronised driver on another '
        'host).',
        '`~/loop_stats` (latency, skipped samples); the real-time settings; with a driver on '
        'another host, its clock synchronisation (PTP); the reason names the age.',
        '`~/reset_fault` once the latest sample is fresh again (refused while it is stale); '
        'or deactivate/activate. With unsynchronised clocks set '
        '`safety.max_sample_age_s: 0`.',
        'safety.max_sample_age_s'),
    Fault.OVERRUN: FaultHelp(
        'The controller answers only the newest complete sample; it skipped samples in a row '
        'worth more than `safety.max_overrun_s`, or its process did not run for that long '
        '(a stall: SIGSTOP, a debugger, swapping, a higher-priority task, a middleware '
        'lock). The valve held the last command meanwhile.',
        '`~/loop_stats` (`skipped_samples`, `overruns`) and `/diagnostics` '
        '(`longest_overrun_samples`); the real-time settings (priority, memory lock, a core '
        'of its own); `python -m hydraulic_arc rigcheck` at the rig\'s rate on this '
        'computer; the reason names the samples or the milliseconds.',
        '`~/reset_fault` once a fresh, plausible sample has arrived; or deactivate/activate.',
        'safety.max_overrun_s'),
    Fault.OVERSPEED: FaultHelp(
        'A plausible sample with |θ̇| above `safety.overspeed_rad_s` (off by default): the '
        'axis runs away (a wrong sign, a burst hose, a load that drives it) or the limit is '
        'below the speeds the trajectory asks for.',
        'The sign check; the trajectory limits (`target_max_velocity_rad_s`) against '
        '`safety.overspeed_rad_s`; the bag\'s θ̇.',
        '`~/reset_fault` once the latest sample is below the speed (refused above it); or '
        'deactivate/activate.',
        'safety.overspeed_rad_s, safety.velocity_limit_rad_s'),
    Fault.PRESSURE_LIMIT: FaultHelp(
        '|P_L| held above `safety.pressure_fault_pa` for `safety.pressure_fault_delay_s` '
        '(off by default): the axis pushes against a stop or a blocked load, the load is '
        'beyond the design, or the pressure sensor reads wrong.',
        'The mechanical stops and the load; the pressure sensors and their sign '
        '(`pressure_a`/`pressure_b` swapped?); the soft pressure limits '
        '`safety.pressure_limit_pos_pa`/`_neg_pa` that ramp the command down before it.',
        '`~/reset_fault` once the latest |P_L| is below `safety.pressure_fault_pa` (refused '
        'above it); or deactivate/activate.',
        'safety.pressure_fault_pa, safety.pressure_fault_delay_s, '
        'safety.pressure_limit_pos_pa, safety.pressure_limit_neg_pa'),
    Fault.HARDWARE_ERROR: FaultHelp(
        'In the in-process loop (`hardware` set), the hardware interface raised in read(), '
        'write() or its own thread, or read() returned a malformed sample: a bus error, a '
        'drive that refused a frame, a bug in the rig\'s interface class.',
        'The controller\'s log names the method and the exception (the first ten); '
        '`~/fault_history` keeps it; the drive\'s and the bus\'s own diagnostics.',
        '`~/reset_fault` once the interface works again (the next read and write must '
        'succeed, or it latches again); or deactivate/activate, which re-activates the '
        'interface.',
        'hardware, hardware_params.*'),
}

#: diagnostic_msgs/DiagnosticStatus levels (the numbers of the message definition).
OK, WARN, ERROR = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class SafetyParams(Params):
    """Limits and delays of the safety supervisor (ROS parameters ``safety.*``)."""

    sensor_timeout_s: float = spec(
        0.25, 's', 'No complete sensor sample for this long (steady clock) latches a fault.',
        1e-3, 60.0)
    angle_min_rad: float = spec(-6.5, 'rad', 'Lowest plausible measured angle.', -1e3, 1e3)
    angle_max_rad: float = spec(6.5, 'rad', 'Highest plausible measured angle.', -1e3, 1e3)
    velocity_limit_rad_s: float = spec(20.0, 'rad/s', 'Largest plausible |θ̇|.', 1e-3, 1e4)
    following_error_limit_rad: float = spec(
        0.1, 'rad', 'Largest tolerated tracking error |e| = |θ − y_d|.', 1e-6, 1e3)
    following_error_delay_s: float = spec(
        0.05, 's', '|e| may exceed its limit this long in total within the window (axis '
        'time) before the fault.', 0.0, 60.0)
    following_error_window_s: float = spec(
        0.2, 's', 'Sliding window of the time-above-limit count of the following error; '
        '>= the delay.', 1e-4, 600.0)
    stamp_window_s: float = spec(
        0.1, 's', 'A sample stamp more than this beyond the expected next stamp (last stamp '
        '+ max(steady time elapsed, sample period)), or this far back, latches a stamp '
        'fault.', 1e-4, 3600.0)
    sample_period_tolerance: float = spec(
        0.2, '', 'Relative tolerance of the measured sample spacing (median of 64 stamp '
        'differences) against control.sample_period_s; beyond it a fault latches.',
        0.01, 10.0)
    command_ramp_s: float = spec(
        0.5, 's', 'After activation and after a fault reset the command limit ramps from '
        '0 to control.command_limit_v over this time (axis time); 0: no ramp.', 0.0, 60.0)
    pressure_margin_pa: float = spec(
        1e6, 'Pa', 'A chamber pressure outside [0, P_s + margin] is implausible.',
        0.0, 1e9)
    soft_angle_min_rad: float = spec(
        -3.0, 'rad', 'Soft limit: below it, no command that drives further down.', -1e3, 1e3)
    soft_angle_max_rad: float = spec(
        3.0, 'rad', 'Soft limit: above it, no command that drives further up.', -1e3, 1e3)
    max_sample_age_s: float = spec(
        0.02, 's', 'A sample older than this when it is answered (system time now minus its '
        'stamp; only with wall stamps, i.e. not use_sim_time) latches sample_stale: 0 V, '
        'never a command from an older sample. 0: off.', 0.0, 60.0)
    max_overrun_s: float = spec(
        0.05, 's', 'The controller answers only the newest complete sample; skipping '
        'consecutive samples worth more than this (skipped count x sample period) latches '
        'overrun. 0: off.', 0.0, 60.0)
    max_stamps_behind: int = spec(
        3, '', 'This many consecutive samples stamped before the last one (out of order, '
        'within stamp_window_s) latch stamp_implausible; fewer are dropped and counted.',
        1, 1000)
    overspeed_rad_s: float = spec(
        0.0, 'rad/s', 'A plausible sample with |θ̇| above this latches overspeed (0 V); '
        'below velocity_limit_rad_s to act (above it the sample is implausible). 0: off.',
        0.0, 1e4)
    pressure_limit_pos_pa: float = spec(
        0.0, 'Pa', 'Limit of a positive P_L: within pressure_limit_band_pa below it a positive '
        'command (which raises P_L) ramps down linearly to 0 V at the limit. 0: off.',
        0.0, 1e9)
    pressure_limit_neg_pa: float = spec(
        0.0, 'Pa', 'Limit of a negative P_L, as a magnitude: within the band above −limit a '
        'negative command ramps down to 0 V at −limit. 0: off.', 0.0, 1e9)
    pressure_limit_band_pa: float = spec(
        1e6, 'Pa', 'Width of the ramp below each pressure limit; a command changes by at '
        'most command_limit_v·|ΔP_L|/band per sample through it.', 1.0, 1e9)
    pressure_fault_pa: float = spec(
        0.0, 'Pa', '|P_L| held above this for pressure_fault_delay_s (axis time) latches '
        'pressure_limit. 0: off.', 0.0, 1e9)
    pressure_fault_delay_s: float = spec(
        0.05, 's', 'How long |P_L| may stay above pressure_fault_pa before the fault; 0: at '
        'once.', 0.0, 60.0)
    reset_estimates_on_fault_reset: bool = spec(
        False, '', 'A fault reset also returns the estimates to their initial values.')

    def validate(self) -> None:
        name = type(self).__name__
        if self.following_error_window_s < self.following_error_delay_s:
            raise ConfigError(f"key 'following_error_window_s' of {name} "
                              f'({self.following_error_window_s:g}) must not be less than '
                              f"'following_error_delay_s' ({self.following_error_delay_s:g})")
        if 0.0 < self.velocity_limit_rad_s <= self.overspeed_rad_s:
            raise ConfigError(f"key 'overspeed_rad_s' of {name} ({self.overspeed_rad_s:g}) "
                              f"must be below 'velocity_limit_rad_s' "
                              f'({self.velocity_limit_rad_s:g}), or 0 (off)')
        for key in ('pressure_limit_pos_pa', 'pressure_limit_neg_pa'):
            value = getattr(self, key)
            if 0.0 < value < self.pressure_limit_band_pa:
                raise ConfigError(f"key '{key}' of {name} ({value:g}) must not be less than "
                                  f"'pressure_limit_band_pa' ({self.pressure_limit_band_pa:g}), "
                                  f'or 0 (off)')
        for low, high in (('angle_min_rad', 'soft_angle_min_rad'),
                          ('soft_angle_min_rad', 'soft_angle_max_rad'),
                          ('soft_angle_max_rad', 'angle_max_rad')):
            if not getattr(self, low) < getattr(self, high):
                raise ConfigError(f"key '{low}' of {name} ({getattr(self, low):g}) must be "
                                  f"less than '{high}' ({getattr(self, high):g})")


def fault_names(fault: int) -> str:
    """Return the set bits of a fault code as 'A+B', or 'none'."""
    names = [f.name.lower() for f in Fault if f and (fault & f)]
    return '+'.join(names) if names else 'none'


class SafetySupervisor:
    """Check samples, latch faults and limit the command of one axis.

    Times: ``now_s`` is a steady (monotonic) clock for the sensor timeout, ``t_s`` is the
    axis time for the following error (:class:`hydraulic_arc.core.axis.Axis` passes
    max(stamp time, steady time) since synchronisation, so neither clock can stall it).

    :param params: the limits.
    :param supply_pressure_pa: P_s; a measured |P_L| above it is implausible.
    :param command_limit_v: the valve command limit.
    """

    def __init__(self, params: SafetyParams, supply_pressure_pa: float,
                 command_limit_v: float) -> None:
        self.params = params
        self.supply_pressure_pa = supply_pressure_pa
        self.command_limit_v = command_limit_v
        self.latched = Fault.NONE
        self.active = Fault.NONE          # non-latching bits of the last command
        self.reason = ''
        self._last_sample_s: float | None = None
        self._last_sample_plausible = True
        self._last_sample_stale = ''
        self._error_reset()
        self._causes: dict[Fault, str] = {}
        #: Called with (new bits, reason) whenever bits latch that were not latched before
        #: (the axis keeps its fault history with it); None: nobody listens.
        self.on_latch = None
        self._last_overspeed = ''         # why the latest sample was too fast, '' when not
        self._pressure_above_s: float | None = None   # since when |P_L| > pressure_fault_pa
        self._limits_changed()

    def _limits_changed(self) -> None:
        """Cache the thresholds the per-sample checks compare with (inf: check off)."""
        p = self.params
        self._overspeed_rad_s = p.overspeed_rad_s if p.overspeed_rad_s > 0.0 else math.inf
        self._pressure_fault_pa = p.pressure_fault_pa if p.pressure_fault_pa > 0.0 else math.inf
        # Where the ramps start: a positive command above pos_start, a negative one below
        # neg_start is scaled down (±inf: that limit is off).
        band = p.pressure_limit_band_pa
        self._pos_start_pa = (p.pressure_limit_pos_pa - band if p.pressure_limit_pos_pa > 0.0
                              else math.inf)
        self._neg_start_pa = (band - p.pressure_limit_neg_pa if p.pressure_limit_neg_pa > 0.0
                              else -math.inf)

    def _error_reset(self) -> None:
        self._above = collections.deque()     # (axis time, seconds above the limit)
        self._above_s = 0.0
        self._error_t_s: float | None = None

    # -- configuration ---------------------------------------------------------------
    def set_limits(self, params: SafetyParams | None = None,
                   supply_pressure_pa: float | None = None,
                   command_limit_v: float | None = None) -> None:
        """Use new limits from the next sample on; latched faults stay latched."""
        if params is not None:
            self.params = params
            self._limits_changed()
        if supply_pressure_pa is not None:
            self.supply_pressure_pa = supply_pressure_pa
        if command_limit_v is not None:
            self.command_limit_v = command_limit_v

    @property
    def faulted(self) -> bool:
        """Return True while a latched fault holds the valve at 0 V."""
        return bool(self.latched)

    @property
    def fault_code(self) -> int:
        """Return latched and active fault bits as one integer."""
        return int(self.latched) | int(self.active)   # ints: no Flag object per sample

    def _latch(self, fault: Fault, reason: str) -> None:
        new = fault & ~self.latched
        if not self.latched:
            self.reason = reason
        self.latched |= fault
        if new and self.on_latch is not None:
            self.on_latch(int(new), reason)

    def latch(self, fault: Fault, reason: str) -> None:
        """Latch a fault the caller detected (the first fault's reason is kept)."""
        self._latch(fault, reason)

    def hold_cause(self, fault: Fault, cause: str) -> None:
        """Latch ``fault`` and refuse resets while ``cause`` is not empty; '' releases it."""
        if cause:
            before = self._causes.get(fault)
            self._causes[fault] = cause
            if before is not None and self.reason == before:
                self.reason = cause   # the same cause, now better named (discovery is late)
            self._latch(fault, cause)
        else:
            self._causes.pop(fault, None)

    # -- checks ----------------------------------------------------------------------
    def implausibility(self, theta: float, omega: float, load_pressure_pa: float) -> str:
        """Return why a sample cannot be used, or '' when it is plausible."""
        p = self.params
        for name, value in (('angle', theta), ('velocity', omega),
                            ('load pressure', load_pressure_pa)):
            if not math.isfinite(value):
                return f'{name} is not finite ({value})'
        if not p.angle_min_rad <= theta <= p.angle_max_rad:
            return (f'angle {theta:.4g} rad outside the plausible range '
                    f'[{p.angle_min_rad:g}, {p.angle_max_rad:g}]')
        if abs(omega) > p.velocity_limit_rad_s:
            return f'|velocity| {abs(omega):.4g} rad/s above {p.velocity_limit_rad_s:g}'
        if abs(load_pressure_pa) > self.supply_pressure_pa:
            return (f'|load pressure| {abs(load_pressure_pa):.4g} Pa above the supply '
                    f'pressure {self.supply_pressure_pa:g}')
        return ''

    def chamber_implausibility(self, pressure_a_pa: float, pressure_b_pa: float) -> str:
        """Return why measured chamber pressures cannot be used, or ''."""
        top = self.supply_pressure_pa + self.params.pressure_margin_pa
        for name, value in (('pressure_a', pressure_a_pa), ('pressure_b', pressure_b_pa)):
            if not 0.0 <= value <= top:   # also False for NaN
                return f'{name} {value:.4g} Pa outside [0, {top:g}]'
        return ''

    def check_sample(self, theta: float, omega: float, load_pressure_pa: float,
                     now_s: float, chambers: tuple[float, float] | None = None,
                     missing: str = '', t_s: float | None = None) -> bool:
        """Record a complete sample's arrival; return True when it may be used.

        An implausible sample latches ``SENSOR_IMPLAUSIBLE``; ``missing`` (why the configured
        joint is absent) latches ``JOINT_MISSING``. A plausible sample faster than
        ``overspeed_rad_s`` latches ``OVERSPEED``. A sample may be used only while no
        fault is latched.

        :param chambers: (P_A, P_B) where the load pressure was formed from them.
        :param t_s: axis time of the sample (non-decreasing) for the pressure fault's
            delay; None: ``now_s``.
        """
        self._last_sample_s = now_s
        if missing:
            self._last_sample_plausible = False
            self._latch(Fault.JOINT_MISSING, missing)
            return False
        p = self.params
        speed, pressure = abs(omega), abs(load_pressure_pa)
        if chambers is None and p.angle_min_rad <= theta <= p.angle_max_rad \
                and speed <= p.velocity_limit_rad_s and pressure <= self.supply_pressure_pa:
            # The per-sample case: every comparison is False for NaN, so a plausible sample
            # is also a finite one; anything else is told by implausibility() below.
            self._last_sample_plausible = True
            if speed > self._overspeed_rad_s or self._last_overspeed:
                self._check_speed(speed)
            if pressure > self._pressure_fault_pa or self._pressure_above_s is not None:
                self._check_pressure(pressure, now_s if t_s is None else t_s)
            return not self.latched
        why = self.implausibility(theta, omega, load_pressure_pa)
        if not why and chambers is not None:
            why = self.chamber_implausibility(*chambers)
        self._last_sample_plausible = not why
        if why:
            self._latch(Fault.SENSOR_IMPLAUSIBLE, f'sensor implausible: {why}')
        else:
            self._check_speed(speed)
            self._check_pressure(pressure, now_s if t_s is None else t_s)
        return not self.latched

    def _check_pressure(self, pressure: float, t_s: float) -> None:
        """Latch ``PRESSURE_LIMIT`` once |P_L| stayed above the hard limit for the delay."""
        limit = self._pressure_fault_pa
        if not pressure > limit:
            self._pressure_above_s = None
            return
        if self._pressure_above_s is None:
            self._pressure_above_s = t_s
        held = t_s - self._pressure_above_s
        delay = self.params.pressure_fault_delay_s
        if held >= delay - 1e-12:
            self._latch(Fault.PRESSURE_LIMIT,
                        f'pressure limit: |P_L| {pressure:.4g} Pa above {limit:g} Pa for '
                        f'{held:.3g} s (pressure_fault_delay_s {delay:g} s)')

    def _check_speed(self, speed: float) -> None:
        """Latch ``OVERSPEED`` for a plausible |θ̇| above the set speed; note it for reset."""
        if speed > self._overspeed_rad_s:
            self._last_overspeed = (f'overspeed: |velocity| {speed:.4g} rad/s above '
                                    f'{self.params.overspeed_rad_s:g} rad/s')
            self._latch(Fault.OVERSPEED, self._last_overspeed)
        else:
            self._last_overspeed = ''

    def check_age(self, age_s: float) -> bool:
        """Latch ``SAMPLE_STALE`` when a sample about to be answered is too old.

        :param age_s: system time now minus the sample's stamp (same clock: wall stamps
            from this host, or from a host synchronised to it, e.g. by PTP).
        :return: True when the sample is fresh enough to be answered (or the check is off).
        """
        limit = self.params.max_sample_age_s
        if limit <= 0.0 or age_s <= limit:
            self._last_sample_stale = ''
            return True
        hint = ('; are the stamps on this host\'s clock? synchronise the driver (PTP) or '
                'set safety.max_sample_age_s to 0' if age_s > 1.0 else '')
        self._last_sample_stale = (f'sample stale: {age_s * 1e3:.4g} ms old when answered '
                                   f'(max_sample_age_s {limit * 1e3:g} ms){hint}')
        self._latch(Fault.SAMPLE_STALE, self._last_sample_stale)
        return False

    def check_timeout(self, now_s: float) -> bool:
        """Latch ``SENSOR_TIMEOUT`` when the last sample is too old; return True if timed out.

        Not armed before the first sample (:meth:`arm` forgets it).
        """
        if self._last_sample_s is None:
            return False
        age = now_s - self._last_sample_s
        if age > self.params.sensor_timeout_s:
            self._latch(Fault.SENSOR_TIMEOUT,
                        f'sensor timeout: no complete sample for {age:.3g} s '
                        f'(limit {self.params.sensor_timeout_s:g} s)')
            return True
        return False

    def check_following_error(self, error_rad: float, t_s: float) -> None:
        """Latch ``FOLLOWING_ERROR`` when |e| exceeded its limit too long within the window.

        The time from the previous call to this one counts as "above" when this sample's
        |e| (or a NaN) is above the limit; the counts older than
        ``following_error_window_s`` drop out. The fault latches once the time above
        within the window reaches ``following_error_delay_s`` (at once for a delay of 0).

        :param t_s: axis time of the sample (non-decreasing).
        """
        p = self.params
        dt = 0.0 if self._error_t_s is None else min(max(t_s - self._error_t_s, 0.0),
                                                      p.following_error_window_s)
        self._error_t_s = t_s
        above = self._above
        while above and above[0][0] < t_s - p.following_error_window_s:
            self._above_s -= above.popleft()[1]
        if math.isfinite(error_rad) and abs(error_rad) <= p.following_error_limit_rad:
            return
        above.append((t_s, dt))
        self._above_s += dt
        if self._above_s >= p.following_error_delay_s - 1e-12:
            self._latch(Fault.FOLLOWING_ERROR,
                        f'following error: |e| = {abs(error_rad):.4g} rad, above '
                        f'{p.following_error_limit_rad:g} rad for {self._above_s:.3g} s of '
                        f'the last {p.following_error_window_s:g} s')

    def limit_command(self, command_v: float, theta: float,
                      limit_v: float | None = None, load_pressure_pa: float = 0.0) -> float:
        """Return the command that may go to the valve: finite, limited, 0 V on a fault.

        Past a soft limit, a command that drives further out becomes 0 V (positive volts
        drive θ up). Sets or clears the ``SOFT_LIMIT`` bit.

        Near a pressure limit the part of the command that raises |P_L| further is scaled by
        f = clip((P_lim − P_L)/band, 0, 1) for a positive command and P_lim =
        ``pressure_limit_pos_pa`` (f = clip((P_L + P_lim,neg)/band, 0, 1) for a negative one):
        full command below the band, 0 V at the limit and beyond, a command that lowers |P_L|
        untouched. f is continuous and |f·u| ≤ |u|, so the result never jumps and never
        leaves ±limit: between two samples it changes by at most |Δu| +
        ``command_limit_v``·|ΔP_L|/``pressure_limit_band_pa``.

        :param limit_v: a lower limit than ``command_limit_v`` (the ramp after activation).
        :param load_pressure_pa: the measured P_L of the sample.
        """
        self.active = _NONE
        if self.latched or not math.isfinite(command_v):
            return 0.0
        p = self.params
        if math.isfinite(theta) and ((theta >= p.soft_angle_max_rad and command_v > 0.0)
                                     or (theta <= p.soft_angle_min_rad and command_v < 0.0)):
            self.active = Fault.SOFT_LIMIT
            return 0.0
        limit = self.command_limit_v if limit_v is None else min(limit_v,
                                                                     self.command_limit_v)
        command_v = min(max(command_v, -limit), limit)
        if command_v > 0.0:
            if load_pressure_pa > self._pos_start_pa:
                command_v *= max(p.pressure_limit_pos_pa - load_pressure_pa, 0.0) \
                    / p.pressure_limit_band_pa
        elif command_v < 0.0 and load_pressure_pa < self._neg_start_pa:
            command_v *= max(load_pressure_pa + p.pressure_limit_neg_pa, 0.0) \
                / p.pressure_limit_band_pa
        return command_v

    # -- lifecycle -------------------------------------------------------------------
    def arm(self) -> None:
        """Start supervising afresh (lifecycle activation): clear faults and the timers."""
        self.latched = Fault.NONE
        self.active = Fault.NONE
        self.reason = ''
        self._last_sample_s = None
        self._last_sample_plausible = True
        self._last_sample_stale = ''
        self._last_overspeed = ''
        self._pressure_above_s = None
        self._error_reset()
        for fault, cause in self._causes.items():    # a lasting cause outlives the re-arm
            self._latch(fault, cause)

    def reset(self, now_s: float) -> tuple[bool, str]:
        """Clear the latched faults if their cause is gone.

        :return: (success, message). Refused while the latest sample is older than the
            timeout or implausible.
        """
        if not self.latched:
            return True, 'no fault latched'
        if self._last_sample_s is None or \
                now_s - self._last_sample_s > self.params.sensor_timeout_s:
            return False, 'cause persists: no fresh complete sensor sample'
        if not self._last_sample_plausible:
            return False, 'cause persists: the latest sensor sample is implausible'
        if self._last_sample_stale:
            return False, f'cause persists: {self._last_sample_stale}'
        if self._last_overspeed:
            return False, f'cause persists: {self._last_overspeed}'
        if self._pressure_above_s is not None:
            return False, (f'cause persists: |P_L| above pressure_fault_pa '
                           f'({self.params.pressure_fault_pa:g} Pa)')
        for cause in self._causes.values():
            return False, f'cause persists: {cause}'
        cleared = fault_names(self.latched)
        self.latched = Fault.NONE
        self.reason = ''
        self._error_reset()
        return True, f'cleared {cleared}'

    def status(self) -> tuple[int, str]:
        """Return the diagnostic level and message of the supervisor."""
        if self.latched:
            return ERROR, f'fault {fault_names(self.latched)}: {self.reason}'
        if self.active & Fault.SOFT_LIMIT:
            return WARN, 'soft angle limit: command towards the limit cut to 0 V'
        return OK, 'ok'


def parameter_table(cls: type, prefix: str = '') -> list[tuple[str, str, str, str, str]]:
    """Return rows (name, unit, default, range, description) of a parameter dataclass.

    The parameter tables of docs/parameters.md are generated from these rows.
    """
    rows = []
    for f in dataclasses.fields(cls):
        meta = f.metadata
        low, high = meta.get('low'), meta.get('high')
        if meta.get('choices'):
            allowed = ', '.join(meta['choices'])
        elif low is not None or high is not None:
            allowed = f"[{'−∞' if low is None else f'{low:g}'}, " \
                      f"{'∞' if high is None else f'{high:g}'}]"
        elif f.type == 'bool':
            allowed = 'true, false'
        else:
            allowed = ''
        default = f.default
        shown = (str(default).lower() if isinstance(default, bool)
                 else f'{default:g}' if isinstance(default, float) else str(default))
        desc = meta.get('description', '')
        if meta.get('read_only'):
            desc += ' Read-only.'
        rows.append((prefix + f.name, meta.get('unit', ''), shown, allowed, desc))
    return rows


def markdown_table(rows: list[tuple[str, str, str, str, str]]) -> str:
    """Return parameter rows as a Markdown table."""
    lines = ['| parameter | unit | default | range | description |',
             '|---|---|---|---|---|']

    def cell(text: str) -> str:
        return text.replace('|', '\\|') or ' '
    lines += [f"| `{n}` | {cell(u)} | {cell(d) if d else '(empty)'} | {cell(r)} | {cell(t)} |"
              for n, u, d, r, t in rows]
    return '\n'.join(lines)
