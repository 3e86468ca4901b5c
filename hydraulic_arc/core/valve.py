"""The valve adapter: what goes on the wire for a command in volts.

Besides sign, scale and offset the adapter can characterise the valve: a flow-linearising
table and a dead-band compensation, both inside the command limit. Off by default (no table,
a dead band of 0), the value sent is offset + s·scale·u exactly as without them.
"""

from __future__ import annotations

import bisect
import json
import math

from hydraulic_arc.core.errors import ConfigError


def parse_flow_table(text: str, key: str = 'valve_flow_table') -> tuple[tuple[float, ...],
                                                                       tuple[float, ...]]:
    """Return the (commands, outputs) of a flow table given as JSON ``[[u, v], ...]``.

    The table is piecewise linear through its points and extends beyond its end points
    along its end segments. It must be monotone (commands and outputs strictly increasing,
    so that the sign of a command is kept and no command range is flattened) and map 0 V to
    0 V (a null bias belongs in ``valve_offset``). An empty text is no table: ((), ()).

    :raises ConfigError: one line naming ``key`` for anything else.
    """
    if not text.strip():
        return (), ()
    try:
        points = json.loads(text)
    except ValueError as exc:
        raise ConfigError(f"key '{key}': not a JSON list of [command, output] pairs "
                          f'({exc})') from None
    if (not isinstance(points, list) or len(points) < 2
            or not all(isinstance(p, list) and len(p) == 2
                       and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                               and math.isfinite(x) for x in p) for p in points)):
        raise ConfigError(f"key '{key}': must be a list of at least two [command, output] "
                          f'pairs of finite numbers, got {text!r}')
    commands = tuple(float(p[0]) for p in points)
    outputs = tuple(float(p[1]) for p in points)
    for i in range(1, len(points)):
        if not (commands[i] > commands[i - 1] and outputs[i] > outputs[i - 1]):
            raise ConfigError(f"key '{key}': not monotone at point {i} "
                              f'{list(points[i])} after {list(points[i - 1])} (commands and '
                              'outputs must both increase)')
    at_zero = _interpolate(commands, outputs, 0.0)
    if abs(at_zero) > 1e-9:
        raise ConfigError(f"key '{key}': maps 0 V to {at_zero:g} V, must map 0 to 0 (a null "
                          'bias belongs in valve_offset)')
    return commands, outputs


def _interpolate(commands: tuple[float, ...], outputs: tuple[float, ...], u: float) -> float:
    """The table's output at ``u``: linear between its points, along its ends beyond them."""
    i = min(max(bisect.bisect_right(commands, u), 1), len(commands) - 1)
    u0, u1, v0, v1 = commands[i - 1], commands[i], outputs[i - 1], outputs[i]
    return v0 + (v1 - v0) * (u - u0) / (u1 - u0)


class ValveAdapter:
    """The value sent for a command in volts: slew limit, characterisation, sign, scale, offset.

    value = offset + s·scale·c(u_slewed), s = −1 when inverted. The slew limit bounds
    |Δu| ≤ slew·Δt between answered samples; a stop (:meth:`stop`) is never slewed, it sends
    the offset at once. The characterisation c is, in this order:

    1. the flow table (``valve_flow_table``), w = table(u), or w = u without one;
    2. the dead-band compensation: c = w + A for w > T, c = w − B for w < −T, c = 0 for
       |w| ≤ T (A = ``valve_deadband_pos_v``, B = ``valve_deadband_neg_v``, T =
       ``valve_deadband_threshold_v``): the step that crosses the spool's overlap;
    3. the clamp to ±``command_limit_v``.

    So |value − offset| ≤ scale·command_limit_v always holds, a zero command within the
    threshold sends the offset, and a stop sends the offset, never a compensated step.
    Without table and dead band, c(u) = u (u is within ±command_limit_v already).

    :param options: any object with ``valve_offset``, ``valve_scale``, ``valve_invert``,
        ``valve_slew_v_per_s`` (the axis options) and optionally the characterisation
        (``valve_deadband_pos_v``, ``valve_deadband_neg_v``, ``valve_deadband_threshold_v``,
        ``valve_flow_table``).
    :param command_limit_v: the clamp after the characterisation.
    """

    def __init__(self, options, command_limit_v: float = math.inf) -> None:
        self.command_limit_v = command_limit_v
        self.configure(options)
        self.last_v = 0.0

    def configure(self, options, command_limit_v: float | None = None) -> None:
        """Use new adapter settings (and command limit) from the next command on."""
        if command_limit_v is not None:
            self.command_limit_v = command_limit_v
        self.offset = options.valve_offset
        self.gain = -options.valve_scale if options.valve_invert else options.valve_scale
        self.slew_v_per_s = options.valve_slew_v_per_s
        self.deadband_pos_v = getattr(options, 'valve_deadband_pos_v', 0.0)
        self.deadband_neg_v = getattr(options, 'valve_deadband_neg_v', 0.0)
        self.threshold_v = getattr(options, 'valve_deadband_threshold_v', 0.0)
        self.table = parse_flow_table(getattr(options, 'valve_flow_table', ''))
        self.characterised = bool(self.table[0] or self.deadband_pos_v or self.deadband_neg_v
                                  or self.threshold_v)

    def value(self, command_v: float, dt_s: float) -> float:
        """Return the value to send for ``command_v`` (limited), ``dt_s`` after the last."""
        if self.slew_v_per_s > 0.0:
            step = self.slew_v_per_s * max(dt_s, 0.0)
            command_v = min(max(command_v, self.last_v - step), self.last_v + step)
        self.last_v = command_v
        if self.characterised:
            command_v = self.characterise(command_v)
        return self.offset + self.gain * command_v

    def characterise(self, command_v: float) -> float:
        """Return c(u): the flow table, the dead-band compensation, the clamp (volts)."""
        commands, outputs = self.table
        w = _interpolate(commands, outputs, command_v) if commands else command_v
        if w > self.threshold_v:
            w += self.deadband_pos_v
        elif w < -self.threshold_v:
            w -= self.deadband_neg_v
        else:
            return 0.0
        limit = self.command_limit_v
        return min(max(w, -limit), limit)

    def stop(self) -> float:
        """Return the value of 0 V (the offset) and forget the slew state."""
        self.last_v = 0.0
        return self.offset
