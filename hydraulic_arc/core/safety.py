"""The safety supervisor of the controller node: plain Python, no ROS, unit-testable.

The supervisor sits between the sensors, the control law and the valve. It decides whether
a sample may be used, whether the axis is in a fault, and what command may leave the node:

- every command is finite and within ±``command_limit_v`` (NaN becomes 0 V);
- a sample with a non-finite or implausible value (angle outside
  [``angle_min_rad``, ``angle_max_rad``], |θ̇| > ``velocity_limit_rad_s``, |P_L| > P_s) is not
  used: 0 V and the latched fault ``SENSOR_IMPLAUSIBLE``;
- no complete sample for ``sensor_timeout_s`` (once the first sample has come) gives 0 V and
  the latched fault ``SENSOR_TIMEOUT``;
- |e| > ``following_error_limit_rad`` for longer than ``following_error_delay_s`` (sample
  time) gives 0 V and the latched fault ``FOLLOWING_ERROR``;
- past a soft angle limit, a command that would drive further out is cut to 0 V (not
  latched: the axis may always be driven back; ``SOFT_LIMIT`` is set while it acts).

Latched faults clear only through :meth:`SafetySupervisor.reset` (the node's
``~/reset_fault`` service, or a lifecycle deactivate/activate), and only once their cause is
gone: the latest sample is fresh and plausible. A following error has no lasting cause of
its own: the node restarts the reference from the measured state on a reset.
"""

from __future__ import annotations

import dataclasses
import enum
import math

from hydraulic_arc.core.params import ConfigError, Params, spec


class Fault(enum.IntFlag):
    """Fault bits, published as the ``fault`` entry of ``controller_state``."""

    NONE = 0
    SENSOR_TIMEOUT = 1       #: latched: no complete sample within sensor_timeout_s
    SENSOR_IMPLAUSIBLE = 2   #: latched: a non-finite or out-of-range measurement
    FOLLOWING_ERROR = 4      #: latched: |e| above its limit for longer than the delay
    SOFT_LIMIT = 8           #: not latched: a command towards a soft limit was cut


LATCHING = Fault.SENSOR_TIMEOUT | Fault.SENSOR_IMPLAUSIBLE | Fault.FOLLOWING_ERROR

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
        0.05, 's', '|e| may exceed its limit this long (sample time) before the fault.',
        0.0, 60.0)
    soft_angle_min_rad: float = spec(
        -3.0, 'rad', 'Soft limit: below it, no command that drives further down.', -1e3, 1e3)
    soft_angle_max_rad: float = spec(
        3.0, 'rad', 'Soft limit: above it, no command that drives further up.', -1e3, 1e3)
    reset_estimates_on_fault_reset: bool = spec(
        False, '', 'A fault reset also returns the estimates to their initial values.')

    def validate(self) -> None:
        name = type(self).__name__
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
    sample time (header stamp) for the following-error delay, so that a lock-step run
    behaves the same however fast it runs.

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
        self._error_since_s: float | None = None

    # -- configuration ---------------------------------------------------------------
    def set_limits(self, params: SafetyParams | None = None,
                   supply_pressure_pa: float | None = None,
                   command_limit_v: float | None = None) -> None:
        """Use new limits from the next sample on; latched faults stay latched."""
        if params is not None:
            self.params = params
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
        return int(self.latched | self.active)

    def _latch(self, fault: Fault, reason: str) -> None:
        if not self.latched:
            self.reason = reason
        self.latched |= fault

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

    def check_sample(self, theta: float, omega: float, load_pressure_pa: float,
                     now_s: float) -> bool:
        """Record a complete sample's arrival; return True when it may be used.

        An implausible sample latches ``SENSOR_IMPLAUSIBLE``. A sample may be used only
        while no fault is latched.
        """
        self._last_sample_s = now_s
        why = self.implausibility(theta, omega, load_pressure_pa)
        self._last_sample_plausible = not why
        if why:
            self._latch(Fault.SENSOR_IMPLAUSIBLE, f'sensor implausible: {why}')
        return not self.latched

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
        """Latch ``FOLLOWING_ERROR`` when |e| has exceeded its limit for too long."""
        p = self.params
        if math.isfinite(error_rad) and abs(error_rad) <= p.following_error_limit_rad:
            self._error_since_s = None
            return
        if self._error_since_s is None:
            self._error_since_s = t_s
        if t_s - self._error_since_s >= p.following_error_delay_s:
            self._latch(Fault.FOLLOWING_ERROR,
                        f'following error: |e| = {abs(error_rad):.4g} rad above '
                        f'{p.following_error_limit_rad:g} rad for '
                        f'{t_s - self._error_since_s:.3g} s')

    def limit_command(self, command_v: float, theta: float) -> float:
        """Return the command that may go to the valve: finite, limited, 0 V on a fault.

        Past a soft limit, a command that drives further out becomes 0 V (positive volts
        drive θ up). Sets or clears the ``SOFT_LIMIT`` bit.
        """
        self.active = Fault.NONE
        if self.latched or not math.isfinite(command_v):
            return 0.0
        p = self.params
        if math.isfinite(theta) and ((theta >= p.soft_angle_max_rad and command_v > 0.0)
                                     or (theta <= p.soft_angle_min_rad and command_v < 0.0)):
            self.active = Fault.SOFT_LIMIT
            return 0.0
        limit = self.command_limit_v
        return min(max(command_v, -limit), limit)

    # -- lifecycle -------------------------------------------------------------------
    def arm(self) -> None:
        """Start supervising afresh (lifecycle activation): clear faults and the timers."""
        self.latched = Fault.NONE
        self.active = Fault.NONE
        self.reason = ''
        self._last_sample_s = None
        self._last_sample_plausible = True
        self._error_since_s = None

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
        cleared = fault_names(self.latched)
        self.latched = Fault.NONE
        self.reason = ''
        self._error_since_s = None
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

    The README parameter tables are generated from these rows.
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
