"""The open-loop valve excitation: a PRBS in volts around an operating point, guarded.

The closed-loop excitation (scenario ``excite``) is a reference, :class:`Multisine` in
:mod:`hydraulic_arc.core.trajectories`, tracked by any controller. This module holds the
other one, scenario ``excite_valve``: no controller, the valve driven by a pseudo-random
binary sequence (PRBS) of ±``valve_amplitude_v`` with a bit time of π/``max_frequency_rad_s``
(its power is flat to about 0.44/bit time Hz), after ``move_start_s`` of 0 V at rest.

What keeps the axis where it should be, in this order:

1. an excursion window of ±``amplitude_rad`` around the angle θ_0 where the run started: a
   bit that would drive further out of the window is sent inverted (back in), so the axis
   bounces inside it instead of drifting (a valve PRBS on an integrating axis is a random
   walk);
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


class ValveExcitation:
    """The guarded open-loop valve command of scenario ``excite_valve``, sample by sample.

    :param scenario: a ``valve_prbs`` scenario.
    :param sample_period_s: the sample period T_s.
    :param safety: the limits of the supervisor (the soft angle limits act).
    :param supply_pressure_pa: P_s, for the supervisor's plausibility check.
    :param command_limit_v: the valve command limit.
    """

    def __init__(self, scenario: ScenarioParams, sample_period_s: float,
                 safety: SafetyParams | None = None, supply_pressure_pa: float = 21e6,
                 command_limit_v: float = 10.0) -> None:
        if scenario.reference != 'valve_prbs':
            raise ValueError(f"scenario reference is {scenario.reference!r}, not 'valve_prbs'")
        self.scenario = scenario
        self.sample_period_s = sample_period_s
        self.bit_s = math.pi / scenario.max_frequency_rad_s
        bits = int(math.ceil(scenario.duration_s / self.bit_s)) + 1
        self.sequence = prbs(bits) * scenario.valve_amplitude_v
        self.supervisor = SafetySupervisor(safety or SafetyParams(), supply_pressure_pa,
                                           command_limit_v)
        self.operating_point_rad: float | None = None

    def command(self, t_s: float, theta: float) -> float:
        """Return the valve command (V) at run time ``t_s`` for the measured angle θ."""
        return self.supervisor.limit_command(self.bounced(t_s, theta), theta)

    def bounced(self, t_s: float, theta: float) -> float:
        """Return the PRBS bit (V) at ``t_s``, sent inverted where it drives out of the window.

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
        u = float(self.sequence[min(int(tau / self.bit_s), self.sequence.size - 1)])
        excursion = theta - self.operating_point_rad
        window = self.scenario.amplitude_rad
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


__all__ = ['prbs', 'ValveExcitation']
