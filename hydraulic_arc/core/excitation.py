"""The open-loop valve excitations: a PRBS or a slow sweep across null, in volts, guarded.

The closed-loop excitation (scenario ``excite``) is a reference, :class:`Multisine` in
:mod:`hydraulic_arc.core.trajectories`, tracked by any controller. This module holds the
open-loop ones, where no controller acts and the valve is driven after ``move_start_s`` of
0 V at rest by

- scenario ``excite_valve`` (reference ``valve_prbs``): a pseudo-random binary sequence
  (PRBS) of ±``valve_amplitude_v`` with a bit time of π/``max_frequency_rad_s`` (its power
  is flat to about 0.44/bit time Hz), for the valve and pressure dynamics;
- scenario ``excite_null`` (reference ``valve_null``): a triangle of ±``valve_amplitude_v``
  and period 2π/``frequency_rad_s``, starting upwards from 0 V, slow enough that the valve
  opening follows the command through the dead band: for the valve's null (offset and dead
  band, :func:`hydraulic_arc.core.identification.valve_null`).

What keeps the axis where it should be, in this order:

1. an excursion window of ±``amplitude_rad`` around the angle θ_0 where the run started: a
   PRBS bit that would drive further out of the window is sent inverted (back in), and the
   sweep, once its command drives out past the window's edge, continues mirrored (−u) until
   it drives out past the other edge; so the axis bounces inside the window instead of
   drifting (a valve command on an integrating axis, open loop, walks away);
2. the soft angle limits of :class:`hydraulic_arc.core.safety.SafetySupervisor`
   (``safety.soft_angle_min_rad`` / ``max``): past one, a command that drives further out is
   0 V, as for every controller;
3. the command limit, and 0 V for a non-finite measurement.
"""

from __future__ import annotations

import math

import numpy as np

from hydraulic_arc.core.controllers import INTERNALS
from hydraulic_arc.core.params import ScenarioParams
from hydraulic_arc.core.safety import SafetyParams, SafetySupervisor

_I_YD, _I_E, _I_P = INTERNALS.index('yd'), INTERNALS.index('e'), INTERNALS.index('p')
_I_UU, _I_U = INTERNALS.index('u_unsaturated'), INTERNALS.index('u')

#: The scenario references that run open loop, the valve driven by :class:`ValveExcitation`.
OPEN_LOOP_REFERENCES = ('valve_prbs', 'valve_null')

#: Taps of the maximal-length 11-bit Fibonacci LFSR x¹¹ + x⁹ + 1 (period 2047 bits).
_LFSR_BITS, _LFSR_TAP = 11, 9


def prbs(bits: int) -> np.ndarray:
    """Return ``bits`` values ±1 of the maximal-length 11-bit PRBS (period 2047).

    Deterministic (seed 1 in every register), so a rig run and its simulation see the same
    sequence; over a whole period its mean is 1/2047, so the drift it asks for is small.
    """
    register = [1] * _LFSR_BITS
    out = np.empty(bits)
    for i in range(bits):
        bit = register[_LFSR_BITS - 1] ^ register[_LFSR_TAP - 1]
        out[i] = 1.0 if register[_LFSR_BITS - 1] else -1.0
        register = [bit] + register[:-1]
    return out


def triangle(phase: float) -> float:
    """Return the unit triangle wave at ``phase`` (periods): 0 rising to 1 at ¼, −1 at ¾."""
    f = phase - math.floor(phase)
    if f < 0.25:
        return 4.0 * f
    if f < 0.75:
        return 2.0 - 4.0 * f
    return 4.0 * f - 4.0


class ValveExcitation:
    """The guarded open-loop valve command of ``excite_valve`` or ``excite_null``, by sample.

    :param scenario: a ``valve_prbs`` or ``valve_null`` scenario.
    :param sample_period_s: the sample period T_s.
    :param safety: the limits of the supervisor (the soft angle limits act).
    :param supply_pressure_pa: P_s, for the supervisor's plausibility check.
    :param command_limit_v: the valve command limit.
    """

    def __init__(self, scenario: ScenarioParams, sample_period_s: float,
                 safety: SafetyParams | None = None, supply_pressure_pa: float = 21e6,
                 command_limit_v: float = 10.0) -> None:
        if scenario.reference not in OPEN_LOOP_REFERENCES:
            raise ValueError(f'scenario reference is {scenario.reference!r}, not one of '
                             f"{', '.join(OPEN_LOOP_REFERENCES)} (valve_prbs, valve_null)")
        self.scenario = scenario
        self.sample_period_s = sample_period_s
        self.sweep = scenario.reference == 'valve_null'
        self.bit_s = math.pi / scenario.max_frequency_rad_s
        bits = 1 if self.sweep else int(math.ceil(scenario.duration_s / self.bit_s)) + 1
        self.sequence = prbs(bits) * scenario.valve_amplitude_v
        #: The sweep's period (s), and its sign: −1 while it runs mirrored (guard 1).
        self.period_s = (2.0 * math.pi / scenario.frequency_rad_s
                         if scenario.frequency_rad_s > 0.0 else math.inf)
        self._mirror = 1.0
        self.supervisor = SafetySupervisor(safety or SafetyParams(), supply_pressure_pa,
                                           command_limit_v)
        self.operating_point_rad: float | None = None

    def command(self, t_s: float, theta: float) -> float:
        """Return the valve command (V) at run time ``t_s`` for the measured angle θ."""
        return self.supervisor.limit_command(self.bounced(t_s, theta), theta)

    def bounced(self, t_s: float, theta: float) -> float:
        """Return the PRBS bit or the sweep (V) at ``t_s``, turned back in at the window.

        Guard 1 only: the caller applies the supervisor (the axis core applies its own, with
        the command ramp). The first finite θ becomes the operating point θ_0.
        """
        if not math.isfinite(theta):
            return 0.0
        if self.operating_point_rad is None:
            self.operating_point_rad = theta
        tau = t_s - self.scenario.move_start_s
        if tau < 0.0:
            return 0.0
        excursion = theta - self.operating_point_rad
        window = self.scenario.amplitude_rad
        if self.sweep:
            u = self._mirror * self.scenario.valve_amplitude_v * triangle(tau / self.period_s)
            if (excursion >= window and u > 0.0) or (excursion <= -window and u < 0.0):
                self._mirror = -self._mirror  # mirrored from here on, until the other edge
                u = -u
            return u
        u = float(self.sequence[min(int(tau / self.bit_s), self.sequence.size - 1)])
        if (excursion >= window and u > 0.0) or (excursion <= -window and u < 0.0):
            u = -u  # back into the window
        return u

    @property
    def samples(self) -> int:
        """Return the number of samples of the run (``duration_s``/T_s, as the simulator)."""
        return int(round(self.scenario.duration_s / self.sample_period_s))

    def internals(self, row: np.ndarray, theta: float, omega: float, u_unsaturated: float,
                  u: float) -> None:
        """Write this sample's :data:`INTERNALS` into ``row``; the law's stay as they are.

        y_d = θ_0, ẏ_d = ÿ_d = 0, e = θ − θ_0, p = θ̇ + e, ``u_unsaturated`` the bit
        before the supervisor, ``u`` the command sent.
        """
        op = self.operating_point_rad
        row[_I_YD:_I_YD + 3] = (op, 0.0, 0.0)
        row[_I_E] = theta - op
        row[_I_P] = omega + (theta - op)
        row[_I_UU] = u_unsaturated
        row[_I_U] = u


__all__ = ['prbs', 'triangle', 'ValveExcitation', 'OPEN_LOOP_REFERENCES']
